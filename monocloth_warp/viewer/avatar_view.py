"""The avatar viewer: a fitted avatar as Gaussian splats in the browser, on a timeline.

Scene: one splat node per part (body, face, hands, cloth; each toggled), the posed skeleton and,
with a subject, its training cameras as frustums (a click jumps to the frame). GUI: the timeline
(the subject's frames or any motion ``monocloth animate`` takes, play/pause, frame rate), colour or
the cloth probability as a colour map, viser's splats or the project's rasteriser (its image from
the browser's camera as the background), and with a subject the video frame beside our render from
that frame's camera. A live fit (:mod:`.live`) swaps in each new snapshot with :meth:`set_avatar`.

Threads: viser calls the GUI callbacks on its own threads; frames are posed on the cache's worker,
renders on :class:`~._viser.LatestJobs`; one lock keeps the heavy computations one at a time.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from monocloth_warp.avatar.model import GaussianAvatar
from monocloth_warp.avatar.render import render

from ._viser import LatestJobs
from .cameras import intrinsics, pose_of_viewmat, quat_to_matrix, vertical_fov, viewmat_of_pose
from .frames import FrameCache, FramePoser, Sequence, subject_sequence
from .splats import GROUPS, SplatFrame, cloth_colormap, part_groups, rgba_words

SUBJECT_FRAMES = "the subject's frames"
SPLATS, RASTERISER = "viser splats", "monocloth rasteriser"
COLOUR, CLOTH_PROB = "colour", "cloth probability"
MAX_FRUSTUMS = 60
BACK_OFF = 0.8  # metres behind the first training camera that a browser starts


@dataclass(frozen=True)
class _Timeline:
    """What a render of frame ``t`` reads of the viewer, taken together: a job queued for later renders
    the timeline it was asked for, not one that another avatar or motion has put there since."""

    generation: int
    poser: FramePoser
    sequence: Sequence
    cloth_prob: np.ndarray
    groups: dict[str, np.ndarray]


class AvatarViewer:
    """Serve ``avatar`` (on ``body``, ``info`` from :func:`~monocloth_warp.avatar.io.load_avatar`) on ``server``.

    Args:
        motions: ``name → Sequence`` factories the timeline offers (the CLI's built-in motions and
            ``--motion``); the first is shown, after the subject's frames when there is a subject.
        subject: the video it was fitted to, for its frames, cameras and the side-by-side view.
        transfer: a function ``path → (avatar, info)`` for the clothing-transfer preview (a second
            avatar's garment on this one), or None to leave that panel out.
        log: progress lines.
    """

    def __init__(
        self,
        server,
        avatar: GaussianAvatar,
        body,
        info: dict,
        *,
        motions: dict[str, Callable[[], Sequence]],
        subject=None,
        transfer: Callable[[str], tuple[GaussianAvatar, dict]] | None = None,
        log: Callable[[str], None] = lambda line: None,
        max_frames: int | None = None,
    ) -> None:
        self.server, self.body, self.subject, self.log = server, body, subject, log
        self.lock = threading.Lock()  # one heavy computation (posing, rendering) at a time
        self._staging = threading.Lock()  # one thread at a time hands frames to viser
        self.max_frames = max_frames
        self.motions = dict(motions)
        if subject is not None:
            self.motions = {SUBJECT_FRAMES: lambda: subject_sequence(subject, body, info["pose_smoothing"]), **motions}
        self.errors: list[BaseException] = []
        self.renders = LatestJobs(self._report)
        self.handles: dict[str, object] = {}
        self._shown: tuple[int, int] | None = None  # (generation, frame) on screen
        self._posed_cache: tuple[tuple[int, int], object] | None = None
        self._generation = 0
        self._transfer, self._own = transfer, None
        self._build_gui(transfer)
        self.avatar, self.info = avatar, info
        self.sequence = self._load_sequence(next(iter(self.motions)))
        self.gui_frame.max = max(1, self.sequence.num_frames - 1)
        self.poser = self._poser()
        self.cache = FrameCache(self.poser, self.sequence.num_frames, self._on_ready, self._report)
        self.cloth_prob, self.groups, self.prob_words = self._style(avatar)
        self._add_cameras()
        self.cache.start()
        self.show(0)
        server.on_client_connect(self._on_connect)
        self._playing = threading.Event()
        self._closed = threading.Event()
        threading.Thread(target=self._play, name="monocloth-viewer-play", daemon=True).start()

    # ----- state ------------------------------------------------------------------------------------

    def _report(self, err: BaseException) -> None:
        self.errors.append(err)
        self.log(f"viewer: {type(err).__name__}: {err}")
        self.gui_status.content = f"**error:** {type(err).__name__}: {err}"

    def _load_sequence(self, name: str) -> Sequence:
        sequence = self.motions[name]()
        if self.max_frames is not None and sequence.num_frames > self.max_frames:
            n = self.max_frames
            views = None if sequence.views is None else sequence.views[:n]
            sequence = Sequence(sequence.name, sequence.poses[:n], sequence.transl[:n], sequence.fps, views)
        return sequence

    def _poser(self) -> FramePoser:
        closim = self.info["closim"]
        return FramePoser(self.avatar, self.body, self.sequence, self.info["window_seconds"], closim, self.lock)

    def set_avatar(self, avatar: GaussianAvatar, info: dict) -> None:
        """Show another avatar (a live fit's newer snapshot, a transfer's result) on the same timeline."""
        style = self._style(avatar)
        with self.lock:  # the avatar, its style and its poser change together (see _Timeline)
            self.avatar, self.info = avatar, info
            self.cloth_prob, self.groups, self.prob_words = style
            self._generation += 1
            self.poser = self._poser()
        self.cache.reset(self.poser, self.sequence.num_frames)
        self.cache.focus(self.frame)
        self.cache.start()
        self._refresh_images()

    def set_motion(self, name: str) -> None:
        """Put motion ``name`` (a key of the viewer's motions) on the timeline."""
        sequence = self._load_sequence(name)
        with self.lock:
            self.sequence = sequence
            self._generation += 1
            self.poser = self._poser()
        frame = min(self.frame, sequence.num_frames - 1)
        self.cache.reset(self.poser, sequence.num_frames)
        self.cache.focus(frame)
        self.cache.start()
        self.gui_frame.max = max(1, sequence.num_frames - 1)
        self.gui_frame.value = frame
        if self.gui_video is not None:
            self.gui_video.visible = sequence.views is not None

    def _style(self, avatar: GaussianAvatar) -> tuple[np.ndarray, dict[str, np.ndarray], dict[str, np.ndarray]]:
        """What depends on the avatar but not the frame: its cloth probabilities, the parts' groups and
        their cloth-probability colour words."""
        with self.lock, torch.no_grad():
            groups = part_groups(avatar.t_parts, avatar.cloth)
            prob = torch.sigmoid(avatar.cloth_logits()).float().cpu().numpy()
            opacity = avatar.opacities().float().cpu().numpy()
        words = rgba_words(torch.from_numpy(cloth_colormap(prob)), torch.from_numpy(opacity)).numpy().view(np.uint32)
        return prob, groups, {name: words[index] for name, index in groups.items()}

    def _timeline(self) -> _Timeline:
        with self.lock:
            return _Timeline(self._generation, self.poser, self.sequence, self.cloth_prob, self.groups)

    @property
    def frame(self) -> int:
        return int(self.gui_frame.value)

    # ----- GUI --------------------------------------------------------------------------------------

    def _build_gui(self, transfer) -> None:
        gui = self.server.gui
        gui.configure_theme(control_width="large")
        self.gui_status = gui.add_markdown("posing …")
        with gui.add_folder("Timeline"):
            self.gui_motion = gui.add_dropdown("motion", tuple(self.motions), initial_value=next(iter(self.motions)))
            self.gui_frame = gui.add_slider("frame", min=0, max=1, step=1, initial_value=0)
            self.gui_play = gui.add_checkbox("play", initial_value=False)
            self.gui_fps = gui.add_slider("fps", min=1, max=60, step=1, initial_value=30)
        with gui.add_folder("Show"):
            self.gui_groups = {name: gui.add_checkbox(name, initial_value=True) for name in GROUPS}
            self.gui_skeleton = gui.add_checkbox("skeleton", initial_value=True)
            self.gui_cameras = gui.add_checkbox("training cameras", initial_value=True)
            self.gui_colour = gui.add_dropdown("colour", (COLOUR, CLOTH_PROB), initial_value=COLOUR)
            self.gui_renderer = gui.add_dropdown("renderer", (SPLATS, RASTERISER), initial_value=SPLATS)
            self.gui_raster_height = gui.add_slider("raster height", min=128, max=1024, step=32, initial_value=384)
        self.gui_video = None
        if self.subject is not None:
            with gui.add_folder("Video"):
                views = self.subject.frames
                blank = np.zeros((views.height, 2 * views.width, 3), dtype=np.uint8)
                self.gui_video = gui.add_image(blank, label="the video frame | ours from its camera")
        if transfer is not None:
            with gui.add_folder("Clothing transfer"):
                self.gui_cloth_from = gui.add_text("garment from", initial_value="")
                button = gui.add_button("wear it")
                reset = gui.add_button("own garment")
            button.on_click(lambda _: self.renders.submit("transfer", lambda: self.wear(self.gui_cloth_from.value)))
            reset.on_click(lambda _: self.renders.submit("transfer", self.own_garment))
        self.gui_motion.on_update(lambda _: self.set_motion(self.gui_motion.value))
        self.gui_frame.on_update(lambda _: self.show(self.frame))
        self.gui_play.on_update(lambda _: self._playing.set() if self.gui_play.value else self._playing.clear())
        for box in (*self.gui_groups.values(), self.gui_colour, self.gui_renderer):
            box.on_update(lambda _: self._restage())
        self.gui_skeleton.on_update(lambda _: self._set_visible("skeleton", self.gui_skeleton.value))
        self.gui_cameras.on_update(lambda _: self._set_cameras_visible(self.gui_cameras.value))
        self.gui_raster_height.on_update(lambda _: self._refresh_images())

    def wear(self, path: str) -> None:
        """Preview this avatar wearing the garment of the avatar file ``path`` (the transfer panel)."""
        path = path.strip()
        self.gui_status.content = f"transferring the garment of {path} …"
        if self._own is None:
            self._own = (self.avatar, self.info)
        self.set_avatar(*self._transfer(path))

    def own_garment(self) -> None:
        """Back to the avatar's own garment after :meth:`wear`."""
        if self._own is not None:
            self.set_avatar(*self._own)
            self._own = None

    # ----- scene ------------------------------------------------------------------------------------

    def _add_cameras(self) -> None:
        self.frustums = []
        if self.subject is None:
            return
        views = self.subject.split("train") if "train" in self.subject.splits else self.subject.frames
        picks = np.unique(np.linspace(0, len(views) - 1, min(MAX_FRUSTUMS, len(views))).round().astype(int))
        fov = vertical_fov(views.Ks[0].numpy(), views.height)
        for i in picks:
            wxyz, position = pose_of_viewmat(views.viewmats[i].numpy())
            handle = self.server.scene.add_camera_frustum(
                f"/cameras/{views.names[i]}", fov=fov, aspect=views.width / views.height, scale=0.08,
                thickness=0.002, color=(60, 60, 200), wxyz=wxyz, position=position,
            )  # fmt: skip
            frame = int(views.frame_index[i])
            handle.on_click(lambda _, frame=frame: self._jump(frame))
            self.frustums.append(handle)

    def _jump(self, frame: int) -> None:
        if self.motions and self.gui_motion.value != SUBJECT_FRAMES and SUBJECT_FRAMES in self.motions:
            self.gui_motion.value = SUBJECT_FRAMES
        self.gui_frame.value = min(frame, int(self.gui_frame.max))

    def _set_cameras_visible(self, visible: bool) -> None:
        for handle in self.frustums:
            handle.visible = visible

    def _set_visible(self, name: str, visible: bool) -> None:
        if name in self.handles:
            self.handles[name].visible = visible

    def _on_ready(self, t: int) -> None:
        ready, count = self.cache.ready, self.cache.count
        self.gui_status.content = f"posed {ready}/{count} frames of *{self.sequence.name}*"
        if t == self.frame and self._shown != (self._generation, t):
            self.show(t)

    def show(self, t: int) -> None:
        """Put frame ``t`` on screen (once it is posed: the cache is asked for it first)."""
        t = min(t, self.cache.count - 1)
        frame = self.cache.get(t)
        if frame is None:
            self.cache.focus(t)
            return
        with self._staging:  # the GUI's threads and the cache's worker both put frames on screen
            self._stage(frame)
            self._shown = (self._generation, t)
        self._refresh_images()

    def _restage(self) -> None:
        with self._staging:
            frame = None if self._shown is None else self.cache.get(self._shown[1])
            if frame is not None:
                self._stage(frame)
        self._refresh_images()

    def _stage(self, frame: SplatFrame) -> None:
        """Hand viser the frame's buffers (the splat nodes' only per-frame work) and skeleton."""
        splats = self.gui_renderer.value == SPLATS
        prob = self.gui_colour.value == CLOTH_PROB
        scene = self.server.scene
        for name, buffer in frame.buffers.items():
            if not len(buffer):  # a part this avatar lacks (no cloth set yet in a live fit's first steps)
                if name in self.handles:
                    self.handles[name].visible = False
                continue
            if prob and len(self.prob_words[name]) == len(buffer):  # (a frame of the previous snapshot: as it is)
                buffer = buffer.copy()
                buffer[:, 7] = self.prob_words[name]
            visible = splats and self.gui_groups[name].value
            handle = self.handles.get(name)
            if handle is None:  # an empty node of the right size; the packed buffer goes in below
                n = len(buffer)
                handle = scene.add_gaussian_splats(
                    f"/avatar/{name}", centers=np.zeros((n, 3)), covariances=np.zeros((n, 3, 3)), rgbs=np.zeros((n, 3)),
                    opacities=np.zeros((n, 1)),
                )  # fmt: skip
                self.handles[name] = handle
            handle.buffer = buffer
            handle.visible = visible
        self._stage_skeleton(frame.joints)

    def _stage_skeleton(self, joints: np.ndarray) -> None:
        parents = np.asarray(self.body.parents)
        child = np.flatnonzero(parents >= 0)
        segments = np.stack([joints[parents[child]], joints[child]], axis=1)
        handle = self.handles.get("skeleton")
        if handle is None:
            self.handles["skeleton"] = self.server.scene.add_line_segments(
                "/skeleton", points=segments, colors=(255, 140, 0), thickness=0.006,
                visible=self.gui_skeleton.value,
            )  # fmt: skip
        else:
            handle.points = segments

    # ----- our rasteriser ---------------------------------------------------------------------------

    def posed(self, t: int, timeline: _Timeline | None = None):
        """Frame ``t``'s posed Gaussians with the GUI's parts and colouring (the last one kept), of the
        viewer's timeline now or of ``timeline``."""
        timeline = self._timeline() if timeline is None else timeline
        key = (timeline.generation, t)
        cached = self._posed_cache
        if cached is None or cached[0] != key:
            cached = self._posed_cache = (key, timeline.poser.gaussians(t))
        gaussians = cached[1]
        if self.gui_colour.value == CLOTH_PROB:
            colors = torch.from_numpy(cloth_colormap(timeline.cloth_prob)).to(gaussians.colors)
            gaussians = type(gaussians)(**{**gaussians.__dict__, "colors": colors})
        keep = [timeline.groups[name] for name in GROUPS if self.gui_groups[name].value]
        index = torch.from_numpy(np.concatenate(keep) if keep else np.zeros(0, dtype=np.int64))
        return gaussians.subset(index.to(gaussians.means.device))

    def rasterise(
        self, t: int, viewmat: np.ndarray, K: np.ndarray, width: int, height: int, timeline: _Timeline | None = None
    ) -> np.ndarray:
        """Our render of frame ``t`` from one camera, ``uint8 [H, W, 3]`` on white (of ``timeline``, if given)."""
        gaussians = self.posed(t, timeline)
        device = gaussians.means.device
        vm = torch.as_tensor(viewmat, dtype=torch.float32, device=device)[None]
        Ks = torch.as_tensor(K, dtype=torch.float32, device=device)[None]
        white = torch.ones(3, device=device)
        with self.lock, torch.no_grad():
            out = render(gaussians, vm, Ks, width, height, white, channels="rgb")
        return (out.rgb[0].clamp(0, 1) * 255).round().byte().cpu().numpy()

    def _refresh_images(self) -> None:
        """Re-render what shows our rasteriser: each client's background, the video panel."""
        if self._shown is None:
            return
        t, timeline = self._shown[1], self._timeline()  # the jobs run later, on the renders' thread
        for client in self.server.get_clients().values():
            if self.gui_renderer.value == RASTERISER:
                self.renders.submit(("client", client.client_id), lambda c=client: self._render_client(c, t, timeline))
            else:
                client.scene.set_background_image(None)
        if self.gui_video is not None and timeline.sequence.views is not None:
            self.renders.submit("video", lambda: self._render_video(t, timeline))

    def _render_client(self, client, t: int, timeline: _Timeline) -> None:
        if timeline.generation != self._generation:
            return  # asked for a timeline that another avatar or motion has replaced: a newer job follows
        camera = client.camera
        height = int(self.gui_raster_height.value)
        width = max(1, round(height * camera.aspect))
        viewmat = viewmat_of_pose(camera.wxyz, camera.position)
        image = self.rasterise(t, viewmat, intrinsics(camera.fov, width, height), width, height, timeline)
        if self.gui_renderer.value == RASTERISER:
            client.scene.set_background_image(image, format="jpeg")

    def _render_video(self, t: int, timeline: _Timeline) -> None:
        if timeline.generation != self._generation:
            return
        view = int(timeline.sequence.views[t])
        views = self.subject.frames
        if view < 0:
            return
        ours = self.rasterise(
            t, views.viewmats[view].numpy(), views.Ks[view].numpy(), views.width, views.height, timeline
        )
        self.gui_video.image = np.concatenate([views.images[view].numpy(), ours], axis=1)

    def _on_connect(self, client) -> None:
        """Start a new browser looking at the avatar: from above and behind the subject's first camera
        (its frustum then stays out of the way), else from the front."""
        shown = self.cache.get(self.frame)
        target = shown.joints[0] if shown is not None else self.sequence.transl[0].cpu().numpy()
        target = np.asarray(target, dtype=np.float64)
        if self.subject is not None:
            views = self.subject.frames
            wxyz, position = pose_of_viewmat(views.viewmats[0].numpy())
            client.camera.fov = vertical_fov(views.Ks[0].numpy(), views.height)
            eye = position - quat_to_matrix(wxyz)[:, 2] * BACK_OFF + np.array([0.0, 0.5 * BACK_OFF, 0.0])
        else:
            eye = target + np.array([0.0, 0.3, 3.0])
        client.camera.position = eye
        client.camera.look_at = target
        client.camera.on_update(lambda _: self._refresh_images() if self.gui_renderer.value == RASTERISER else None)

    # ----- playback ---------------------------------------------------------------------------------

    def _play(self) -> None:
        while not self._closed.is_set():
            if not self._playing.wait(timeout=0.5):
                continue
            start = time.perf_counter()
            count = self.cache.count
            nxt = (self.frame + 1) % max(1, count)
            if self.cache.get(nxt) is not None:
                self.gui_frame.value = nxt
            time.sleep(max(0.0, 1.0 / float(self.gui_fps.value) - (time.perf_counter() - start)))

    def close(self) -> None:
        self._closed.set()
        self.cache.stop()
        self.renders.stop()

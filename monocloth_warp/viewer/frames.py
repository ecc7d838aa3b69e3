"""The viewer's timeline: a pose sequence, the avatar posed at each of its frames, and a cache.

Every frame is posed as :func:`~monocloth_warp.avatar.drive.drive_frame` poses it, the forward pass
training and evaluation use (LBS + CloSim on the window ``[t−Δ, t, t+Δ]``, offsets at the frame's
place in it, CloSim's state from zero), so any frame can be posed first: the one on screen, then
the rest. The offsets come from a :class:`~monocloth_warp.avatar.drive_frames.SequenceDriver`,
which does the work that frames share once (CloSim's canonical terms, each pose's GRU inputs for
the windows that hold it), and the splats skip what the browser does not draw (quaternions,
normals): their covariances come straight from the skinning. An avatar with a garment mesh has its
garment simulated along the whole sequence once, before the first frame. :class:`FrameCache` poses
and packs frames on a background thread and keeps them, so that stepping or playing the timeline
only hands over packed buffers.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass

import torch

from monocloth_warp.avatar.drive import window_half_width
from monocloth_warp.avatar.drive_frames import FrameOffsets, SequenceDriver
from monocloth_warp.avatar.garment import garment_means, simulate_garment
from monocloth_warp.avatar.model import GaussianAvatar
from monocloth_warp.avatar.render import PosedGaussians
from monocloth_warp.kernels import skin_points

from .splats import (
    SplatFrame,
    packed_frame,
    part_groups,
    quat_rotations,
    rotated_covariances,
    skinned_covariances,
    triangles,
)


@dataclass(frozen=True)
class Sequence:
    """Poses of a timeline: ``poses [T, J, 3, 3]`` and ``transl [T, 3]`` on the body's joints and
    device, at ``fps``; ``views [T]`` the subject's view index of each frame (int64, −1 where the
    subject has none), or None for a motion that is not the subject's."""

    name: str
    poses: torch.Tensor
    transl: torch.Tensor
    fps: float
    views: torch.Tensor | None = None

    @property
    def num_frames(self) -> int:
        return self.poses.shape[0]


def subject_sequence(subject, body, smoothing: float = 0.0) -> Sequence:
    """The subject's own frames as a timeline: its stored poses as evaluation reads them (low-passed
    by ``smoothing`` seconds, the fit's ``pose_smoothing``), each frame with its first view."""
    from monocloth_warp.evaluation.protocol import evaluation_poses

    poses, transl = evaluation_poses(subject, body, body.device, smoothing=smoothing)
    views = torch.full((len(subject),), -1, dtype=torch.int64)
    index = subject.frames.frame_index
    for view in range(len(index) - 1, -1, -1):  # backwards: the first view of a frame wins
        views[int(index[view])] = view
    return Sequence(subject.name, poses, transl, float(subject.fps), views)


class FramePoser:
    """The avatar posed at any frame of a sequence (one :class:`SplatFrame`), and its posed skeleton.

    ``window_seconds`` is CloSim's half-width Δt (the avatar file's), ``use_closim`` False poses the
    garment by skinning only. Calls hold ``lock`` (shared with the viewer's renders: one heavy
    computation at a time) and run under ``torch.no_grad``. Frames asked for in order (playing the
    timeline, the cache going forward) share the most work.
    """

    def __init__(
        self,
        avatar: GaussianAvatar,
        body,
        sequence: Sequence,
        window_seconds: float,
        use_closim: bool = True,
        lock: threading.Lock | None = None,
    ) -> None:
        self.avatar, self.body, self.sequence = avatar, body, sequence
        self.half_width = window_half_width(window_seconds, sequence.fps)
        self.use_closim = use_closim
        self.lock = lock or threading.Lock()
        self.groups = part_groups(avatar.t_parts, avatar.cloth)
        self._driver: SequenceDriver | None = None
        self._track: torch.Tensor | None = None
        self._canonical: torch.Tensor | None = None  # the canonical rotations of anisotropic Gaussians

    @property
    def driver(self) -> SequenceDriver:
        """The sequence's :class:`~monocloth_warp.avatar.drive_frames.SequenceDriver` (made on first use,
        after the garment's simulation for an avatar with one)."""
        if self._driver is None:
            seq = self.sequence
            with torch.no_grad():
                if self.avatar.has_garment:
                    self._track = simulate_garment(self.avatar, self.body, seq.poses, seq.transl, seq.fps)
                self._driver = SequenceDriver(
                    self.avatar, self.body, seq.poses, seq.transl, self.half_width, use_closim=self.use_closim
                )
        return self._driver

    def garment(self, t: int) -> torch.Tensor | None:
        """``[Vg, 3]`` the simulated garment in frame ``t`` (once :attr:`driver` is made), or None."""
        return None if self._track is None else self._track[t]

    def gaussians(self, t: int) -> PosedGaussians:
        """Frame ``t``'s :class:`~monocloth_warp.avatar.render.PosedGaussians`, as ``drive_frame`` gives them."""
        with self.lock, torch.no_grad():
            driver = self.driver
            return driver.gaussians(t, self.garment(t))

    def __call__(self, t: int) -> SplatFrame:
        with self.lock, torch.no_grad():
            (offsets,) = self.driver.offsets([t])
            if self._canonical is None and self.avatar.log_scale.shape[1] > 1:
                self._canonical = canonical_rotations(self.avatar)
            means, covs, colors = posed_splats(self.avatar, offsets, self.garment(t), self._canonical)
            return packed_frame(means, covs, colors, self.avatar.opacities(), self.groups, self.driver.joints[t])


def posed_splats(
    avatar: GaussianAvatar,
    frame: FrameOffsets,
    garment: torch.Tensor | None = None,
    canonical: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """What the browser draws of one frame: ``means [N, 3]``, world covariance triangles ``[N, 6]``
    (:func:`~.splats.triangles`) and colours ``[N, 3]``, equal to those of
    :meth:`GaussianAvatar.posed <monocloth_warp.avatar.model.GaussianAvatar.posed>` with the same offsets
    (and simulated ``garment [Vg, 3]``), whose steps this follows, without the quaternions and normals it
    makes for the rasteriser: a covariance is ``R_b R_q S² R_qᵀ R_bᵀ`` with ``R_b`` the skinning's rotation
    and ``R_q`` the canonical one (:func:`~.splats.skinned_covariances`), and ``S² = s² I`` for isotropic
    Gaussians, whom no rotation changes. ``canonical [N, 3, 3]``: :func:`canonical_rotations`, if the
    caller keeps them."""
    means_c, colors, scales = avatar.canonical_frame(frame.cloth, frame.body)
    posed, blended = skin_points(
        means_c, frame.bone_transforms, avatar.t_skin_weights, avatar.t_skin_indices, check_values=False
    )
    means = posed[0]
    anisotropic = avatar.log_scale.shape[1] > 1
    if anisotropic:
        canonical = canonical_rotations(avatar) if canonical is None else canonical
        covs = skinned_covariances(blended[0], canonical, scales)
    else:
        covs = torch.zeros((scales.shape[0], 6), dtype=torch.float32, device=scales.device)
        for i, diagonal in enumerate((0, 3, 5)):  # (an index list would be an index_put, several times slower)
            covs[:, diagonal] = scales[:, i].square()
    if garment is not None and avatar.has_garment:
        rows = avatar.garment_index
        surface = avatar.garment_rotations(garment)
        means = means.index_copy(0, rows, garment_means(garment, surface, means_c[rows] - avatar.t_verts[rows]))
        if anisotropic:
            on_garment = triangles(rotated_covariances(surface @ canonical[rows], scales[rows]))
            covs = covs.index_copy(0, rows, on_garment.float())
    if avatar.shading is not None:
        colors = avatar.shading(colors, means, frame.bone_transforms, avatar.template, avatar.cloth)
    return means, covs, colors


def canonical_rotations(avatar: GaussianAvatar) -> torch.Tensor:
    """``[N, 3, 3]`` the rotations of the avatar's canonical Gaussians (its wxyz ``rotation``, normalised)."""
    return quat_rotations(avatar.rotation)


class FrameCache:
    """Frames of a timeline, posed on a background thread in the order the viewer asks for them.

    ``make(t)`` poses frame ``t`` (a :class:`FramePoser`); ``on_ready(t)`` is called (on the worker
    thread) once frame ``t`` is cached, ``on_error(err)`` when posing fails (the worker then stops).
    :meth:`focus` moves the frame the worker poses next (then it goes on forward, wrapping round,
    until every frame is cached). :meth:`reset` swaps in a new ``make`` (another motion, a newer
    snapshot of a live fit) and drops what was cached.
    """

    def __init__(
        self,
        make: Callable[[int], SplatFrame],
        count: int,
        on_ready: Callable[[int], None] | None = None,
        on_error: Callable[[BaseException], None] | None = None,
    ):
        self._cond = threading.Condition()
        self._on_ready, self._on_error = on_ready, on_error
        self._stopped = False
        self._thread: threading.Thread | None = None
        self.reset(make, count)

    def reset(self, make: Callable[[int], SplatFrame], count: int) -> None:
        """Pose frames with ``make`` from now on (``count`` of them); :meth:`start` again after a failure."""
        with self._cond:
            self._make, self.count = make, count
            self._frames: dict[int, SplatFrame] = {}
            self._next = 0
            self.error = None
            self._generation = getattr(self, "_generation", 0) + 1
            self._cond.notify_all()

    def start(self) -> FrameCache:
        if self._thread is None or not self._thread.is_alive():  # a failed frame ended the last one
            self._thread = threading.Thread(target=self._work, name="monocloth-viewer-frames", daemon=True)
            self._thread.start()
        return self

    def stop(self) -> None:
        with self._cond:
            self._stopped = True
            self._cond.notify_all()
        if self._thread is not None:
            self._thread.join(timeout=30)

    def get(self, t: int) -> SplatFrame | None:
        with self._cond:
            return self._frames.get(t)

    def focus(self, t: int) -> None:
        with self._cond:
            self._next = t % max(1, self.count)
            self._cond.notify_all()

    @property
    def ready(self) -> int:
        with self._cond:
            return len(self._frames)

    def wait(self, t: int, timeout: float | None = None) -> SplatFrame | None:
        """Frame ``t`` once it is cached (asking for it first), or None after ``timeout`` seconds."""
        self.focus(t)
        with self._cond:
            self._cond.wait_for(lambda: t in self._frames or self.error is not None, timeout)
            return self._frames.get(t)

    def _pending(self) -> tuple[int, int, Callable[[int], SplatFrame]] | None:
        """The next frame to pose, from the focus on (call with the condition held)."""
        for k in range(self.count):
            t = (self._next + k) % self.count
            if t not in self._frames:
                return t, self._generation, self._make
        return None

    def _work(self) -> None:
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._stopped or self._pending() is not None)
                if self._stopped:
                    return
                t, generation, make = self._pending()
            try:
                frame = make(t)
            except BaseException as err:  # reported by the viewer; the thread must not die silently
                with self._cond:
                    self.error = err
                    self._cond.notify_all()
                if self._on_error is not None:
                    self._on_error(err)
                return
            with self._cond:
                if generation != self._generation:
                    continue  # posed for a timeline that has been replaced meanwhile
                self._frames[t] = frame
                if self._next == t:
                    self._next = (t + 1) % self.count
                self._cond.notify_all()
            if self._on_ready is not None:
                self._on_ready(t)

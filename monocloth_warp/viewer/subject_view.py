"""The subject viewer (``monocloth view SUBJECT_DIR``): a subject checked before it is fitted.

On a timeline of the subject's frames: the frame with its person mask (outside darkened) and its
cloth-label map beside it, the frame's camera as a frustum carrying the image (the other cameras
small and grey; a click jumps to the frame), the body posed with the frame's stored poses (the
mesh the fit's skinning starts from), and a synthetic subject's ground-truth meshes (its garment
in red). A misplaced camera, a pose that leaves the silhouette or a mask that cuts off a limb
shows at a glance.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import numpy as np
import torch

from .cameras import pose_of_viewmat, quat_to_matrix, vertical_fov

MAX_FRUSTUMS = 60
LABEL_COLOURS = np.array(
    [[255, 255, 255], [230, 190, 160], [220, 60, 50], [60, 90, 220], [150, 50, 200], [40, 160, 80], [240, 200, 40]],
    dtype=np.uint8,
)


class SubjectViewer:
    """Serve ``subject`` (a :class:`~monocloth_warp.data.Subject`) on ``server``; its body is posed on ``device``."""

    def __init__(self, server, subject, *, device: str = "cpu", log: Callable[[str], None] = lambda line: None):
        self.server, self.subject, self.log = server, subject, log
        self.body, self.poses = self._body(device)
        views = subject.frames
        self.first_view = torch.full((len(subject),), -1, dtype=torch.int64)
        for view in range(len(views) - 1, -1, -1):
            self.first_view[int(views.frame_index[view])] = view
        gui = server.gui
        self.gui_status = gui.add_markdown(f"**{subject.name}**: {subject}")
        with gui.add_folder("Timeline"):
            self.gui_frame = gui.add_slider("frame", min=0, max=max(1, len(subject) - 1), step=1, initial_value=0)
            self.gui_play = gui.add_checkbox("play", initial_value=False)
        with gui.add_folder("Show"):
            self.gui_body = gui.add_checkbox("posed body", initial_value=self.body is not None)
            self.gui_meshes = gui.add_checkbox("ground-truth meshes", initial_value=True)
        width = views.width * (2 if views.labels is not None else 1)
        self.gui_image = gui.add_image(np.zeros((views.height, width, 3), np.uint8), label="frame, mask | labels")
        self._add_cameras()
        self.handles: dict[str, object] = {}
        self.gui_frame.on_update(lambda _: self.show(int(self.gui_frame.value)))
        self.gui_body.on_update(lambda _: self._set_visible("body", self.gui_body.value))
        self.gui_meshes.on_update(lambda _: self._set_meshes_visible(self.gui_meshes.value))
        server.on_client_connect(self._on_connect)
        self._closed = threading.Event()
        self.show(0)
        threading.Thread(target=self._play, name="monocloth-viewer-play", daemon=True).start()

    def _body(self, device: str):
        """The subject's body model and its poses ``(pose [T, J, 3, 3], transl [T, 3])``, or ``(None, None)``
        when its body model cannot be loaded here (SMPL files absent): the rest still shows."""
        from monocloth_warp.data.poses import body_poses
        from monocloth_warp.training.run import body_for_subject

        try:
            body, _ = body_for_subject(self.subject, device)
            pose, transl = body_poses(self.subject, body)
        except (FileNotFoundError, ValueError) as err:
            self.log(f"no posed body: {err}")
            return None, None
        return body, (pose.to(body.device), transl.to(body.device))

    def _add_cameras(self) -> None:
        views = self.subject.frames
        self.fov = vertical_fov(views.Ks[0].numpy(), views.height)
        picks = np.unique(np.linspace(0, len(views) - 1, min(MAX_FRUSTUMS, len(views))).round().astype(int))
        for i in picks:
            wxyz, position = pose_of_viewmat(views.viewmats[i].numpy())
            handle = self.server.scene.add_camera_frustum(
                f"/cameras/{views.names[i]}", fov=self.fov, aspect=views.width / views.height, scale=0.06,
                thickness=0.002, color=(150, 150, 150), wxyz=wxyz, position=position,
            )  # fmt: skip
            frame = int(views.frame_index[i])
            handle.on_click(lambda _, frame=frame: setattr(self.gui_frame, "value", frame))

    def frame_image(self, view: int) -> np.ndarray:
        """The view's image with the outside of its mask darkened, and its label map beside it, ``uint8 [H, W', 3]``."""
        views = self.subject.frames
        image = views.images[view].numpy()
        mask = views.masks[view].numpy()[..., None]
        shown = np.where(mask, image, (image * 0.35).astype(np.uint8))
        if views.labels is None:
            return shown
        labels = LABEL_COLOURS[np.clip(views.labels[view].numpy(), 0, len(LABEL_COLOURS) - 1)]
        return np.concatenate([shown, labels], axis=1)

    def show(self, t: int) -> None:
        """Frame ``t``: its image, its camera, the posed body and the ground-truth meshes."""
        views, scene = self.subject.frames, self.server.scene
        view = int(self.first_view[t])
        if view >= 0:
            image = self.frame_image(view)
            self.gui_image.image = image
            wxyz, position = pose_of_viewmat(views.viewmats[view].numpy())
            self.handles["camera"] = scene.add_camera_frustum(
                "/frame_camera", fov=self.fov, aspect=views.width / views.height, scale=0.25, thickness=0.004,
                color=(40, 40, 220), image=views.images[view].numpy(), wxyz=wxyz, position=position,
            )  # fmt: skip
        if self.body is not None:
            with torch.no_grad():
                pose, transl = self.poses
                _, verts = self.body.forward(pose[t : t + 1], transl=transl[t : t + 1])
            self._mesh("body", verts[0], self.body.template.faces, (200, 200, 200), self.gui_body.value)
        for name, mesh in self.subject.meshes.items():
            colour = (90, 170, 90) if mesh.label == "body" else (220, 60, 50)
            self._mesh(f"gt/{name}", mesh.verts[t], mesh.faces, colour, self.gui_meshes.value, opacity=0.6)

    def _mesh(self, name: str, verts: torch.Tensor, faces: torch.Tensor, colour, visible: bool, opacity=None):
        verts = verts.detach().float().cpu().numpy()
        handle = self.handles.get(name)
        if handle is None:
            self.handles[name] = self.server.scene.add_mesh_simple(
                f"/{name}", vertices=verts, faces=faces.cpu().numpy().astype(np.uint32), color=colour,
                opacity=opacity, visible=visible,
            )  # fmt: skip
        else:
            handle.vertices = verts

    def _set_visible(self, name: str, visible: bool) -> None:
        if name in self.handles:
            self.handles[name].visible = visible

    def _set_meshes_visible(self, visible: bool) -> None:
        for name in self.subject.meshes:
            self._set_visible(f"gt/{name}", visible)

    def _on_connect(self, client) -> None:
        views = self.subject.frames
        wxyz, position = pose_of_viewmat(views.viewmats[0].numpy())
        client.camera.fov = self.fov
        client.camera.wxyz, client.camera.position = wxyz, position - quat_to_matrix(wxyz)[:, 2] * 0.8

    def _play(self) -> None:
        while not self._closed.is_set():
            if self.gui_play.value:
                self.gui_frame.value = (int(self.gui_frame.value) + 1) % len(self.subject)
                time.sleep(1.0 / self.subject.fps)
            else:
                time.sleep(0.2)

    def close(self) -> None:
        self._closed.set()

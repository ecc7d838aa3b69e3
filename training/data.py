"""Training tensors of a subject: images and priors as floats on the device, poses in the body's form
(:func:`~monocloth_warp.data.poses.body_poses`).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from monocloth_warp.avatar.cloth_skinning import LegGapEvidence, leg_gap_evidence
from monocloth_warp.data import Subject
from monocloth_warp.data.poses import body_poses


@dataclass
class FitData:
    """Everything a training step reads, on one device (``F`` frames of ``H×W``)."""

    images: torch.Tensor  # [F, H, W, 3] float in [0, 1]
    masks: torch.Tensor  # [F, H, W, 1] person
    cloth_masks: torch.Tensor  # [F, H, W, 1] cloth classes of the label map
    normals: torch.Tensor | None  # [F, H, W, 3] camera frame, 0 where unknown
    depths: torch.Tensor | None  # [F, H, W, 1] metres, 0 where unknown
    Ks: torch.Tensor  # [F, 3, 3]
    viewmats: torch.Tensor  # [F, 4, 4]
    pose: torch.Tensor  # [F, J, 3, 3] as loaded (possibly noisy; low-passed by data.pose_smoothing)
    transl: torch.Tensor  # [F, 3]
    train: torch.Tensor  # [T] int64 frame indices
    test: torch.Tensor  # [S] int64
    fps: float

    @property
    def width(self) -> int:
        return int(self.images.shape[2])

    @property
    def height(self) -> int:
        return int(self.images.shape[1])

    @classmethod
    def from_subject(cls, subject: Subject, body, device: torch.device, *, pose_smoothing: float = 0.0) -> FitData:
        views = subject.frames
        labels = views.labels
        if labels is None:
            raise ValueError(f"subject {subject.name!r}: the fit needs cloth label maps (labels/ or a parsing prior)")
        cloth_values = torch.tensor([subject.label_map[c] for c in subject.cloth_classes], dtype=labels.dtype)
        cloth = torch.isin(labels, cloth_values)
        pose, transl = body_poses(subject, body, smoothing=pose_smoothing)
        train = subject.splits.get("train", torch.arange(len(subject)))
        test = subject.splits.get("test", torch.zeros(0, dtype=torch.int64))

        def dev(t: torch.Tensor | None) -> torch.Tensor | None:
            return None if t is None else t.to(device)

        return cls(
            images=dev(views.images.float() / 255.0),
            masks=dev(views.masks[..., None].float()),
            cloth_masks=dev(cloth[..., None].float()),
            normals=dev(views.normals),
            depths=dev(None if views.depths is None else views.depths[..., None]),
            Ks=dev(views.Ks.float()),
            viewmats=dev(views.viewmats.float()),
            pose=dev(pose),
            transl=dev(transl),
            train=train,
            test=test,
            fps=float(subject.fps),
        )

    def target(self, index: int, background: torch.Tensor) -> torch.Tensor:
        """Frame ``index``'s image composited on ``background [3]``: ``[1, H, W, 3]``."""
        m = self.masks[index]
        return (self.images[index] * m + background * (1 - m))[None]


def build_geometry_priors(data: FitData, body) -> int:
    """Give ``data`` normal priors (and depth priors where it has none) on its training frames, from
    ``body`` posed by the stored poses and the person and cloth masks
    (:func:`~monocloth_warp.data.geometry_priors.geometry_priors`); other frames stay unknown (zero).
    Returns how many frames got them."""
    from monocloth_warp.data.geometry_priors import frame_priors

    frames = data.train.tolist()
    n, h, w = data.images.shape[:3]
    normals = torch.zeros(n, h, w, 3)
    depths = torch.zeros(n, h, w, 1)

    def posed(i: int) -> torch.Tensor:
        with torch.no_grad():
            return body(data.pose[i : i + 1], transl=data.transl[i : i + 1], check_values=False).verts[0]

    masks = (data.masks[frames, ..., 0] > 0.5).cpu().numpy()
    cloth = (data.cloth_masks[frames, ..., 0] > 0.5).cpu().numpy()
    priors = frame_priors(body.template.faces, map(posed, frames), data.Ks[frames], data.viewmats[frames], masks, cloth)
    for i, (normal, depth) in zip(frames, priors, strict=True):
        normals[i], depths[i, ..., 0] = torch.from_numpy(normal), torch.from_numpy(depth)
    data.normals = normals.to(data.images.device)
    if data.depths is None:
        data.depths = depths.to(data.images.device)
    return len(frames)


def video_leg_gap(data: FitData, body) -> LegGapEvidence:
    """:func:`~monocloth_warp.avatar.cloth_skinning.leg_gap_evidence` over a fit's training frames: the stored
    poses, the cameras and the cloth labels (what a real video gives; nothing of a synthetic
    subject's record of its garment)."""
    frames = data.train
    if len(frames) == 0:
        return LegGapEvidence(points=0, covered=0, frames=0)
    with torch.no_grad():
        pose, transl = data.pose[frames], data.transl[frames]
        verts = torch.cat([body(pose[i : i + 32], transl=transl[i : i + 32], check_values=False).verts
                           for i in range(0, len(frames), 32)])  # fmt: skip
        bones = [body.data.bone(n) for n in ("left_hip", "right_hip", "left_knee", "right_knee")]
        legs = body.joints(pose, transl=transl)[:, bones]
        view = data.viewmats[frames].to(verts.dtype)

        def camera(x: torch.Tensor) -> torch.Tensor:
            return x @ view[:, :3, :3].transpose(1, 2) + view[:, None, :3, 3]

        return leg_gap_evidence(camera(verts), camera(legs), data.Ks[frames].to(verts.dtype),
                                data.cloth_masks[frames, ..., 0] > 0.5)  # fmt: skip

"""Training tensors of a subject: images and priors as floats on the device, poses in the body's form.

The subject's pose arrays are mapped to the body model's one parameterisation
(:mod:`monocloth_warp.body.kinematics`: ``pose [N, J, 3, 3]`` rest-relative rotations + ``transl [N, 3]``)
by :func:`body_poses`.
"""

from __future__ import annotations

from dataclasses import dataclass

import roma
import torch

from monocloth_warp.data import Subject


def body_poses(subject: Subject, body, *, ground_truth: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """``(pose [N, J, 3, 3], transl [N, 3])`` of every frame for ``body`` (float32, CPU).

    Accepts the project layout (``pose`` rotations or ``pose_rotvec`` axis-angle for the body's own
    joints, and ``transl``) and SMPL-X parameters (``global_orient``, ``body_pose``, optional hands,
    ``transl``) when ``body`` is SMPL-X. ``ground_truth`` reads ``pose_gt``/``transl_gt`` where a
    synthetic subject stores the clean poses next to noisy ones.
    """
    suffix = "_gt" if ground_truth else ""
    poses = subject.poses
    n = len(subject)
    if f"pose{suffix}" in poses:
        pose = poses[f"pose{suffix}"].float()
    elif f"pose_rotvec{suffix}" in poses:
        pose = roma.rotvec_to_rotmat(poses[f"pose_rotvec{suffix}"].float())
    elif "global_orient" in poses and "body_pose" in poses:
        if body.name != "smplx":
            raise ValueError(
                f"subject {subject.name!r} has SMPL-X pose parameters (global_orient, body_pose), but the body "
                f"model is {body.name!r}; fit it with the SMPL-X body model (your SMPL-X files)"
            )
        parts = [poses["global_orient"].reshape(n, 1, 3), poses["body_pose"].reshape(n, -1, 3)]
        for key in ("jaw_pose", "leye_pose", "reye_pose", "left_hand_pose", "right_hand_pose"):
            if key in poses:
                parts.append(poses[key].reshape(n, -1, 3))
        rotvec = torch.cat(parts, dim=1).float()
        if rotvec.shape[1] > body.num_joints:
            raise ValueError(f"subject poses: {rotvec.shape[1]} joints, the body model has {body.num_joints}")
        pose = body.identity_pose(n).cpu()
        pose[:, : rotvec.shape[1]] = roma.rotvec_to_rotmat(rotvec)
    else:
        raise ValueError(
            f"subject {subject.name!r}: no body pose found; expected 'pose' [N, J, 3, 3], 'pose_rotvec' [N, J, 3] "
            f"or SMPL-X 'global_orient' + 'body_pose'; found keys {sorted(poses)}"
        )
    if pose.shape[1:] != (body.num_joints, 3, 3):
        raise ValueError(
            f"subject poses: expected [N, {body.num_joints}, 3, 3] for {body.name!r}, got {list(pose.shape)}"
        )
    transl = poses.get(f"transl{suffix}", torch.zeros(n, 3)).float().reshape(n, 3)
    return pose, transl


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
    pose: torch.Tensor  # [F, J, 3, 3] as loaded (possibly noisy)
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
    def from_subject(cls, subject: Subject, body, device: torch.device) -> FitData:
        views = subject.frames
        labels = views.labels
        if labels is None:
            raise ValueError(f"subject {subject.name!r}: the fit needs cloth label maps (labels/ or a parsing prior)")
        cloth_values = torch.tensor([subject.label_map[c] for c in subject.cloth_classes], dtype=labels.dtype)
        cloth = torch.isin(labels, cloth_values)
        pose, transl = body_poses(subject, body)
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

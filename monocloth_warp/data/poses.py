"""A subject's poses in a body model's form: ``pose [N, J, 3, 3]`` rest-relative rotations and
``transl [N, 3]`` (:mod:`monocloth_warp.body.kinematics`), whichever layout the subject stores them in.

:func:`body_poses` reads the project layout (rotations or axis-angle for the body's own joints) and
SMPL / SMPL-X parameters, places them by a subject's ``body_to_world`` alignment
(:func:`apply_body_to_world`) and optionally low-passes them in time. The fit, the evaluation protocol
and the viewer read a subject's poses through it.
"""

from __future__ import annotations

import roma
import torch

from monocloth_warp.body.motion import smooth_poses
from monocloth_warp.errors import UserError

from .subject import Subject

# Joints of ``body_pose`` and the optional extra keys, per body model that takes SMPL-style parameters.
_SMPL_STYLE = {
    "smpl": (23, ()),
    "smplx": (21, ("jaw_pose", "leye_pose", "reye_pose", "left_hand_pose", "right_hand_pose")),
}
# Largest relative departure of body_to_world from a rotation (after its scale) and from scale 1.
_SIMILARITY_TOLERANCE = 1e-4


def body_poses(
    subject: Subject, body, *, ground_truth: bool = False, smoothing: float = 0.0
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(pose [N, J, 3, 3], transl [N, 3])`` of every frame for ``body`` (float32, CPU).

    Accepts the project layout (``pose`` rotations or ``pose_rotvec`` axis-angle for the body's own
    joints, and ``transl``) and SMPL / SMPL-X parameters (``global_orient [N, 3]``, ``body_pose``
    ``[N, 69]`` for SMPL or ``[N, 63]`` for SMPL-X with optional jaw/eye/hand poses, ``transl``) when
    ``body`` is that model. ``ground_truth`` reads ``pose_gt``/``transl_gt`` where a synthetic subject
    stores the clean poses next to noisy ones. A ``body_to_world [N, 4, 4]`` (NeuMan's alignment of
    its SMPL fits to the scene) is applied on top: see :func:`apply_body_to_world`. ``smoothing > 0``
    low-passes the sequence in time with a Gaussian of that many seconds (``data.pose_smoothing``;
    :func:`~monocloth_warp.body.motion.smooth_poses` at the subject's frame rate).
    """
    suffix = "_gt" if ground_truth else ""
    poses = subject.poses
    n = len(subject)
    if f"pose{suffix}" in poses:
        pose = poses[f"pose{suffix}"].float()
    elif f"pose_rotvec{suffix}" in poses:
        pose = roma.rotvec_to_rotmat(poses[f"pose_rotvec{suffix}"].float())
    elif "global_orient" in poses and "body_pose" in poses:
        pose = _smpl_style_pose(subject, body)
    else:
        raise ValueError(
            f"subject {subject.name!r}: no body pose found; expected 'pose' [N, J, 3, 3], 'pose_rotvec' [N, J, 3] "
            f"or SMPL/SMPL-X 'global_orient' + 'body_pose'; found keys {sorted(poses)}"
        )
    if pose.shape[1:] != (body.num_joints, 3, 3):
        raise ValueError(
            f"subject poses: expected [N, {body.num_joints}, 3, 3] for {body.name!r}, got {list(pose.shape)}"
        )
    transl = poses.get(f"transl{suffix}", torch.zeros(n, 3)).float().reshape(n, 3)
    if "body_to_world" in poses:
        pose, transl = apply_body_to_world(subject, body, pose, transl)
    if smoothing > 0:
        pose, transl = smooth_poses(pose.double(), transl.double(), smoothing * float(subject.fps))
        pose, transl = pose.float(), transl.float()
    return pose, transl


def _smpl_style_pose(subject: Subject, body) -> torch.Tensor:
    poses, n = subject.poses, len(subject)
    if body.name not in _SMPL_STYLE:
        raise ValueError(
            f"subject {subject.name!r} has SMPL-style pose parameters (global_orient, body_pose), but the body "
            f"model is {body.name!r}; fit it with the SMPL or SMPL-X body model (your model files)"
        )
    body_joints, extra = _SMPL_STYLE[body.name]
    body_pose = poses["body_pose"].reshape(n, -1, 3)
    if body_pose.shape[1] != body_joints:
        raise ValueError(
            f"subject {subject.name!r}: body_pose has {body_pose.shape[1]} joints ({body_pose.shape[1] * 3} values), "
            f"the {body.name!r} body model expects {body_joints} ({body_joints * 3} values)"
        )
    foreign = sorted(k for keys in (v[1] for v in _SMPL_STYLE.values()) for k in keys if k in poses and k not in extra)
    if foreign:
        raise ValueError(f"subject {subject.name!r}: {foreign} are not parameters of the {body.name!r} body model")
    parts = [poses["global_orient"].reshape(n, 1, 3), body_pose]
    parts += [poses[key].reshape(n, -1, 3) for key in extra if key in poses]
    rotvec = torch.cat(parts, dim=1).float()
    if rotvec.shape[1] > body.num_joints:
        raise ValueError(f"subject poses: {rotvec.shape[1]} joints, the body model has {body.num_joints}")
    pose = body.identity_pose(n).cpu().float()
    pose[:, : rotvec.shape[1]] = roma.rotvec_to_rotmat(rotvec)
    return pose


def apply_body_to_world(
    subject: Subject, body, pose: torch.Tensor, transl: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """The body moved by ``subject.poses["body_to_world"] [N, 4, 4]`` (column vectors: world =
    ``A @ [x, 1]``): its rotation turns the root, and the root translation becomes
    ``R (j0 + transl) + t - j0`` (``j0`` the body's rest root joint), so every posed point ``x`` lands
    at ``R x + t``.

    Only rigid alignments are handled here: a fit first moves a scaled scene (NeuMan's COLMAP scenes
    have no metric scale) into metres (:func:`~monocloth_warp.training.retarget.metric_subject`, which
    rescales the cameras and depths along with it), so a scale that still differs from 1 is refused
    with the frames and scales named.
    """
    align = subject.poses["body_to_world"].double().reshape(-1, 4, 4)
    name = f"subject {subject.name!r}: poses.body_to_world"
    if len(align) != len(pose):
        raise ValueError(f"{name} has {len(align)} frames, the poses {len(pose)}")
    linear = align[:, :3, :3]
    det = torch.linalg.det(linear)
    scale = det.sign() * det.abs().pow(1.0 / 3.0)
    rot = linear / scale.clamp_min(1e-12)[:, None, None]
    eye = torch.eye(3, dtype=rot.dtype)
    off = (rot.transpose(-1, -2) @ rot - eye).abs().amax(dim=(-1, -2))
    bad = torch.nonzero((det <= 0) | (off > _SIMILARITY_TOLERANCE)).reshape(-1).tolist()
    if bad:
        raise UserError(f"{name}: frames {bad[:10]} are not a rotation, scale and translation (a similarity)")
    scaled = torch.nonzero((scale - 1.0).abs() > _SIMILARITY_TOLERANCE).reshape(-1).tolist()
    if scaled:
        raise UserError(
            f"{name}: frames {scaled[:10]} scale the body by {[round(float(scale[i]), 4) for i in scaled[:3]]}; "
            "only rigid alignments (scale 1) are supported yet (the cameras would need the same rescaling)"
        )
    root = body.rest_joints[0].detach().cpu().double()
    pose = pose.clone()
    pose[:, 0] = (rot @ pose[:, 0].double()).float()
    transl = rot @ (root + transl.double())[..., None] + align[:, :3, 3:] - root[:, None]
    return pose, transl[..., 0].float()

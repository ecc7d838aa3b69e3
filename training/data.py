"""Training tensors of a subject: images and priors as floats on the device, poses in the body's form.

The subject's pose arrays are mapped to the body model's one parameterisation
(:mod:`monocloth_warp.body.kinematics`: ``pose [N, J, 3, 3]`` rest-relative rotations + ``transl [N, 3]``)
by :func:`body_poses`.
"""

from __future__ import annotations

from dataclasses import dataclass

import roma
import torch

from monocloth_warp.avatar.cloth_skinning import LegGapEvidence, leg_gap_evidence
from monocloth_warp.body.motion import smooth_poses
from monocloth_warp.data import Subject
from monocloth_warp.errors import UserError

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

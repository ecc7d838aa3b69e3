"""SMPL / SMPL-X axis-angle poses → poses of another body model (Anny), without SMPL's model file.

SMPL (24 joints) and SMPL-X (55) share their first 22 joints with the semantic joints of
:mod:`~monocloth_warp.body.rig` (same names, same tree), which every backend maps to a
``(drive, segment)`` bone pair. The two models differ in their rest poses: SMPL's is a T-pose (arms
along ±x, legs and spine along ∓y), Anny's an A-pose. A SMPL world rotation ``G_j`` (the product of
the local rotations down SMPL's tree) acts on T-pose bone directions, so the retargeted body's
drive bone of joint ``j`` gets the world rotation

    W_drive(j) = G_j · C_j

with ``C_j`` the smallest rotation taking the body's rest segment direction (drive joint → the next
joint down the limb, from the body's own rest joints) to the T-pose direction of
:data:`TPOSE_DIRECTIONS`. Joints whose two rest poses agree (pelvis, neck, head, ankles, feet:
upright, facing +z, the neck leaning forward, feet forward) have ``C_j = I``. Every other bone
(Anny's twist bones, the spine and neck bones between mapped ones, fingers, toes, face) keeps an
identity local rotation, so it turns with its parent; each drive bone's local rotation is
``W_parent⁻¹ · W_drive``. The posed segment direction of joint ``j`` is then exactly SMPL's T-pose
direction turned by ``G_j``. ``C_j`` comes from the body's own rest joints at its built phenotype
and stays fixed when a fit changes the phenotype (a heavier, taller body, weight 0.93 and
proportions 0.74, turns it by under a degree).

Dropped: SMPL's hand joints 22/23 (they turn SMPL's fingers as one block; Anny's fingers keep their
rest pose relative to the wrist) and SMPL-X's jaw, eyes and fingers (joints 22 to 54).

The map is pure torch, batched, differentiable and keeps the input's dtype (float32 or float64).
"""

from __future__ import annotations

import numpy as np
import roma
import torch

from monocloth_warp.kernels import checks

from .base import BodyModel
from .rig import SEMANTIC_JOINTS, SEMANTIC_PARENTS

# T-pose direction of each semantic joint's segment (world frame: y up, facing +z, x the body's left).
TPOSE_DIRECTIONS: dict[str, tuple[float, float, float]] = {
    **{f"{side}_{part}": (0.0, -1.0, 0.0) for side in ("left", "right") for part in ("hip", "knee")},
    **{name: (0.0, 1.0, 0.0) for name in ("spine1", "spine2", "spine3")},
    **{f"left_{part}": (1.0, 0.0, 0.0) for part in ("collar", "shoulder", "elbow", "wrist")},
    **{f"right_{part}": (-1.0, 0.0, 0.0) for part in ("collar", "shoulder", "elbow", "wrist")},
}
# Where a directed segment ends: the next semantic joint down the limb, or (wrists) a hand bone of the
# body, named per backend; Anny's middle-finger root.
_SEGMENT_END = {
    "left_hip": "left_knee",
    "right_hip": "right_knee",
    "left_knee": "left_ankle",
    "right_knee": "right_ankle",
    "spine1": "spine2",
    "spine2": "spine3",
    "spine3": "neck",
    **{f"{s}_collar": f"{s}_shoulder" for s in ("left", "right")},
    **{f"{s}_shoulder": f"{s}_elbow" for s in ("left", "right")},
    **{f"{s}_elbow": f"{s}_wrist" for s in ("left", "right")},
}
HAND_ENDS: dict[str, dict[str, str]] = {"anny": {"left_wrist": "finger3-1.L", "right_wrist": "finger3-1.R"}}

# Joint counts of the accepted layouts: SMPL-X's body (root + 21), SMPL, SMPL-X.
LAYOUTS = {22: "semantic", 24: "smpl", 55: "smplx"}
SEMANTIC_PARENT_INDEX = tuple(
    -1 if j == 0 else SEMANTIC_JOINTS.index(SEMANTIC_PARENTS[n]) for j, n in enumerate(SEMANTIC_JOINTS)
)


def _smallest_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``[3, 3]`` the rotation about ``a × b`` taking the direction of ``a`` to that of ``b``."""
    a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
    axis = np.cross(a, b)
    sin, cos = np.linalg.norm(axis), float(a @ b)
    if sin < 1e-12:
        if cos > 0:
            return np.eye(3)
        raise ValueError(f"rest segment {a} points opposite its T-pose direction {b}; no unique rotation")
    angle = np.arctan2(sin, cos)
    return roma.rotvec_to_rotmat(torch.as_tensor(axis / sin * angle)).numpy()


def smpl_rotvecs(global_orient: torch.Tensor, body_pose: torch.Tensor) -> torch.Tensor:
    """``[N, K, 3]`` axis-angle vectors of SMPL / SMPL-X parameters (``global_orient [N, 3]`` and
    ``body_pose [N, 3 (K - 1)]``, or already ``[N, K - 1, 3]``), with ``K`` 22, 24 (SMPL) or 55."""
    checks.tensor("global_orient", global_orient, checks.FLOATS)
    checks.tensor("body_pose", body_pose, checks.FLOATS)
    n = global_orient.shape[0] if global_orient.dim() else 0
    if global_orient.dim() != 2 or global_orient.shape[1] != 3:
        raise ValueError(f"global_orient: expected [N, 3] axis-angle vectors, got {list(global_orient.shape)}")
    if body_pose.shape[0] != n or body_pose[0].numel() % 3 or body_pose.dim() not in (2, 3):
        raise ValueError(f"body_pose: expected [{n}, 3·K] axis-angle vectors, got {list(body_pose.shape)}")
    return torch.cat([global_orient.reshape(n, 1, 3), body_pose.reshape(n, -1, 3).to(global_orient.dtype)], 1)


class SmplRetarget:
    """The SMPL → body pose map of the module docstring, built from a body model's rest joints.

    Args:
        body: the target body model (Anny; any backend with semantic joints and, for the wrists, an
            entry in :data:`HAND_ENDS`).
        rest_joints: ``[J, 3]`` rest joints to derive ``C_j`` from; default ``body.rest_joints``.

    Attributes:
        corrections: ``[22, 3, 3]`` float64 ``C_j`` in :data:`~monocloth_warp.body.rig.SEMANTIC_JOINTS` order.
        rest_directions / tpose_directions: ``[22, 3]`` float64 unit segment directions of the body's
            rest pose and of the T-pose (equal where ``C_j = I``).
    """

    def __init__(self, body: BodyModel, rest_joints: torch.Tensor | None = None) -> None:
        data = body.data
        joints = (body.rest_joints if rest_joints is None else rest_joints).detach().cpu().double().numpy()
        if joints.shape != (body.num_joints, 3):
            raise ValueError(f"rest_joints: expected [{body.num_joints}, 3], got {list(joints.shape)}")
        hands = HAND_ENDS.get(body.name, {})
        drive = [data.bone(name) for name in SEMANTIC_JOINTS]
        rest_dirs, tpose_dirs, corrections = [], [], []
        for j, name in enumerate(SEMANTIC_JOINTS):
            end = _SEGMENT_END.get(name)
            if end is not None:
                end_index = data.bone(end)
            elif name in TPOSE_DIRECTIONS:
                if name not in hands:
                    raise ValueError(f"body model {body.name!r}: no hand bone known to aim the {name} segment at")
                end_index = body.joint_index(hands[name])
            else:
                end_index = None
            if end_index is None:
                # Both rest poses agree here; the direction is only reported.
                rest = np.array([0.0, 1.0, 0.0]) if name in ("pelvis", "neck", "head") else np.array([0.0, 0.0, 1.0])
                rest_dirs.append(rest), tpose_dirs.append(rest), corrections.append(np.eye(3))
                continue
            segment = joints[end_index] - joints[drive[j]]
            if np.linalg.norm(segment) < 1e-9:
                raise ValueError(f"body model {body.name!r}: the {name} segment has zero length in the rest pose")
            target = np.asarray(TPOSE_DIRECTIONS[name])
            rest_dirs.append(segment / np.linalg.norm(segment))
            tpose_dirs.append(target)
            corrections.append(_smallest_rotation(segment, target))
        self.body_name = body.name
        self.num_joints = body.num_joints
        self.corrections = torch.as_tensor(np.stack(corrections))
        self.rest_directions = torch.as_tensor(np.stack(rest_dirs))
        self.tpose_directions = torch.as_tensor(np.stack(tpose_dirs))
        # For every body bone: the semantic joint whose drive rotation it carries (its nearest mapped
        # ancestor or itself), its parent's, and the segment bone of every semantic joint.
        mapped = {b: j for j, b in enumerate(drive)}
        source = []
        for b, p in enumerate(data.parents):
            source.append(mapped[b] if b in mapped else source[p])
        parent_source = [source[0]] + [source[p] for p in data.parents[1:]]
        self._source = torch.tensor(source)
        self._parent_source = torch.tensor(parent_source)
        self._segments = torch.tensor([data.bone(name, "segment") for name in SEMANTIC_JOINTS])
        self._drive = torch.tensor(drive)
        self.skeleton = body.skeleton

    # ------------------------------------------------------------------ SMPL → body
    def world_rotations(self, rotvec: torch.Tensor) -> torch.Tensor:
        """SMPL's world rotations ``G [N, 22, 3, 3]`` of the semantic joints from ``rotvec [N, K, 3]``."""
        local = roma.rotvec_to_rotmat(check_rotvec(rotvec)[:, : len(SEMANTIC_JOINTS)])
        world = [local[:, 0]]
        for j in range(1, len(SEMANTIC_JOINTS)):
            world.append(world[SEMANTIC_PARENT_INDEX[j]] @ local[:, j])
        return torch.stack(world, 1)

    def to_body(self, rotvec: torch.Tensor, root: torch.Tensor | None = None) -> torch.Tensor:
        """Body pose ``[N, J, 3, 3]`` (rest-relative, :mod:`~monocloth_warp.body.kinematics`) of SMPL axis-angle.

        Args:
            rotvec: ``[N, K, 3]`` axis-angle, SMPL / SMPL-X joint order, ``K`` 22, 24 or 55 (joints from
                22 on are dropped, see the module docstring); float32 or float64, any device.
            root: ``[N, 3, 3]`` optional world rotation applied before everything (e.g. NeuMan's
                body-to-world rotation), same dtype.
        """
        world = self.world_rotations(rotvec)
        if root is not None:
            checks.tensor("root", root, checks.FLOATS)
            if root.shape != (rotvec.shape[0], 3, 3):
                raise ValueError(f"root: expected [{rotvec.shape[0]}, 3, 3] rotations, got {list(root.shape)}")
            world = root[:, None].to(world) @ world
        target = world @ self.corrections.to(world)
        bone_world = target[:, self._source.to(world.device)]
        parent_world = target[:, self._parent_source.to(world.device)]
        pose = parent_world.transpose(-1, -2) @ bone_world
        return torch.cat([bone_world[:, :1], pose[:, 1:]], 1)

    # ------------------------------------------------------------------ body → SMPL
    def from_body(self, pose: torch.Tensor) -> torch.Tensor:
        """The inverse map: SMPL-layout axis-angle ``[N, 24, 3]`` (hands zero) of a body pose ``[N, J, 3, 3]``.

        Uses the same correspondence: ``G_j = W_segment(j) · C_jᵀ``, so ``to_body(from_body(pose))``
        reproduces the segment bones' world rotations of ``pose``.
        """
        checks.tensor("pose", pose, checks.FLOATS)
        if pose.dim() != 4 or pose.shape[1:] != (self.num_joints, 3, 3):
            raise ValueError(f"pose: expected [N, {self.num_joints}, 3, 3], got {list(pose.shape)}")
        world = self.skeleton.world_rotations(pose)[:, self._segments.to(pose.device)]
        smpl_world = world @ self.corrections.to(world).transpose(-1, -2)
        parents = torch.tensor([0, *SEMANTIC_PARENT_INDEX[1:]], device=pose.device)
        local = smpl_world[:, parents].transpose(-1, -2) @ smpl_world
        local = torch.cat([smpl_world[:, :1], local[:, 1:]], 1)
        rotvec = roma.rotmat_to_rotvec(local)
        return torch.cat([rotvec, rotvec.new_zeros(rotvec.shape[0], 2, 3)], 1)


def check_rotvec(rotvec: torch.Tensor) -> torch.Tensor:
    """``rotvec`` after checking it is a finite float ``[N, K, 3]`` with ``K`` 22, 24 or 55."""
    checks.tensor("rotvec", rotvec, checks.FLOATS)
    if rotvec.dim() != 3 or rotvec.shape[-1] != 3 or rotvec.shape[1] not in LAYOUTS:
        raise ValueError(
            f"rotvec: expected [N, K, 3] axis-angle with K = 22 (body), 24 (SMPL) or 55 (SMPL-X), "
            f"got {list(rotvec.shape)}"
        )
    checks.finite("rotvec", rotvec)
    return rotvec

"""Forward kinematics in the one pose parameterisation every body model and data loader uses.

The parameterisation (SMPL's, for every backend):

* ``pose [B, J, 3, 3]`` holds one rotation per joint. ``pose[:, j]`` rotates joint ``j``'s subtree
  about the joint, in its parent's frame, whose axes are the world axes of the **rest pose** (the
  backend's own zero pose: Anny's A-pose, SMPL-X's T-pose). World rotations compose down the tree,
  ``R_w[j] = R_w[parent(j)] @ pose[:, j]``; ``pose[:, 0]`` is the root (global) orientation.
  All identities give the rest pose.
* ``transl [B, 3]`` moves the root joint, in world coordinates (metres).
* Posed joint positions: ``p[0] = J[0] + transl`` and ``p[j] = p[parent] + R_w[parent] @ (J[j] - J[parent])``
  with ``J`` the rest joints.
* The rest → posed transform of bone ``j`` is ``[R_w[j] | p[j] - R_w[j] @ J[j]]``.

World frame: y up, the rest body facing +z, x toward the body's left.
"""

from __future__ import annotations

from collections.abc import Sequence

import roma
import torch


def validate_parents(parents: Sequence[int], names: Sequence[str]) -> None:
    """Require a single root at index 0 and every parent listed before its child."""
    if len(parents) != len(names):
        raise ValueError(f"parents: expected {len(names)} entries (one per joint name), got {len(parents)}")
    if len(parents) == 0 or parents[0] != -1:
        raise ValueError("parents: expected the root joint first, with parent -1")
    for j, p in enumerate(parents[1:], start=1):
        if not 0 <= p < j:
            raise ValueError(
                f"parents: joint {j} ({names[j]!r}) has parent {p}; expected a joint listed before it (0 <= p < {j})"
            )


class Skeleton:
    """A joint tree with its depth levels on one device, for a forward pass that takes one batched
    product per level rather than one per joint.

    Args:
        parents: ``J`` parent indices (root first, parent -1, every parent before its children).
        names: ``J`` joint names.
        device: where the index tensors live (that of the poses it will be given).
    """

    def __init__(self, parents: Sequence[int], names: Sequence[str], device: torch.device | str = "cpu") -> None:
        validate_parents(parents, names)
        self.parents = tuple(int(p) for p in parents)
        self.names = tuple(names)
        self.device = torch.device(device)
        depth = [0] * len(parents)
        for j, p in enumerate(self.parents[1:], start=1):
            depth[j] = depth[p] + 1
        groups: list[list[int]] = [[] for _ in range(max(depth) + 1)]
        for j, d in enumerate(depth):
            groups[d].append(j)
        levels = []
        for d in range(1, len(groups)):
            slot = {j: i for i, j in enumerate(groups[d - 1])}
            members = torch.tensor(groups[d], device=self.device)
            levels.append((members, torch.tensor([slot[self.parents[j]] for j in groups[d]], device=self.device)))
        self._levels = tuple(levels)
        self._parent_index = torch.tensor([0, *self.parents[1:]], device=self.device)
        order = torch.tensor([j for g in groups for j in g])
        self._inverse = torch.argsort(order).to(self.device)

    def forward_kinematics(
        self, pose: torch.Tensor, rest_joints: torch.Tensor, transl: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """World rotations and positions of the joints for a pose.

        Args:
            pose: ``[B, J, 3, 3]`` local rotations (module docstring), on this skeleton's device.
            rest_joints: ``[J, 3]`` or ``[B, J, 3]`` rest joint positions.
            transl: ``[B, 3]`` root translation, or None for zero.

        Returns:
            ``rot_world [B, J, 3, 3]`` and ``joints_world [B, J, 3]``, same dtype and device as ``pose``.
        """
        batch, num_joints = pose.shape[:2]
        joints = rest_joints.expand(batch, num_joints, 3)
        offsets = joints - joints[:, self._parent_index]
        root = joints[:, :1] if transl is None else joints[:, :1] + transl[:, None]
        rots, positions = [pose[:, :1]], [root]
        for members, slot in self._levels:
            parent_rot = rots[-1][:, slot]
            rots.append(parent_rot @ pose[:, members])
            positions.append(positions[-1][:, slot] + (parent_rot @ offsets[:, members, :, None])[..., 0])
        return torch.cat(rots, 1)[:, self._inverse], torch.cat(positions, 1)[:, self._inverse]

    def world_rotations(self, pose: torch.Tensor) -> torch.Tensor:
        """``[B, J, 3, 3]`` world rotations of a pose (positions skipped)."""
        rots = [pose[:, :1]]
        for members, slot in self._levels:
            rots.append(rots[-1][:, slot] @ pose[:, members])
        return torch.cat(rots, 1)[:, self._inverse]


def rigid(rotation: torch.Tensor, translation: torch.Tensor) -> torch.Tensor:
    """``[..., 4, 4]`` homogeneous transforms from ``rotation [..., 3, 3]`` and ``translation [..., 3]``."""
    return roma.Rigid(rotation, translation).to_homogeneous()


def relative_bone_transforms(
    rot_world: torch.Tensor,
    joints_world: torch.Tensor,
    rot_from: torch.Tensor,
    joints_from: torch.Tensor,
) -> torch.Tensor:
    """Bone transforms from one posed state ("from") to another, ``[B, J, 4, 4]``.

    Bone ``j`` turns by ``R = rot_world[j] @ rot_from[j]^T`` about its joint, which moves from
    ``joints_from[j]`` to ``joints_world[j]``: ``x ↦ R (x - joints_from[j]) + joints_world[j]``.
    With the rest state as "from" (rotations I, rest joints) these are the rest → posed transforms.

    Args:
        rot_world: ``[B, J, 3, 3]``; joints_world: ``[B, J, 3]`` (the target state).
        rot_from: ``[J, 3, 3]`` or ``[B, J, 3, 3]``; joints_from: ``[J, 3]`` or ``[B, J, 3]``.
    """
    rotation = rot_world @ rot_from.transpose(-1, -2)
    translation = joints_world - (rotation @ joints_from.expand_as(joints_world)[..., None])[..., 0]
    return rigid(rotation, translation)


def slerp(r0: torch.Tensor, r1: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Geodesic interpolation ``r0 exp(t log(r0ᵀ r1))`` of rotation matrices, element-wise.

    Args:
        r0, r1: ``[..., 3, 3]`` rotations; t: ``[...]`` fractions (0 gives ``r0``, 1 gives ``r1``),
            broadcast against the batch dimensions.
    """
    delta = roma.rotmat_to_rotvec(r0.transpose(-1, -2) @ r1)
    return r0 @ roma.rotvec_to_rotmat(t[..., None] * delta)


def rotation_6d(rotations: torch.Tensor) -> torch.Tensor:
    """The continuous 6-D representation (Zhou et al. 2019): the first two columns, ``[..., 6]``.

    ``roma.special_gramschmidt(x.reshape(..., 3, 2))`` inverts it (the columns are stored row-major:
    ``[R00, R01, R10, R11, R20, R21]``).
    """
    return rotations[..., :, :2].reshape(*rotations.shape[:-2], 6)


def axis_rotation(axis: Sequence[float], angle: torch.Tensor) -> torch.Tensor:
    """Rotations by ``angle [...]`` radians about a fixed ``axis`` (unit 3-vector): ``[..., 3, 3]``."""
    direction = torch.as_tensor(axis, dtype=angle.dtype, device=angle.device)
    return roma.rotvec_to_rotmat(angle[..., None] * direction)

"""The canonical template: the rest body posed into the canonical pose, at base and upsampled resolution.

Canonical pose — a "star" (default): legs abducted 15° each and upper arms raised or lowered to 30°
below horizontal, from the backend's rest pose. Why not the rest pose itself: in a star pose the
legs stand apart (Anny's rest thighs are 3 cm apart at the crotch) and the arms clear the torso
(8 mm at Anny's armpits), so in canonical space no Gaussian of one limb sits near another limb. That
keeps learned offsets, the triplane features sampled at canonical positions, and skinning weights
carried to garment points (a skirt between the legs) from mixing limbs.

Its price: the canonical template is itself a linear-blend-skinned pose, so skinning *from* it
(what the avatar's Gaussians do) is not bit-for-bit the backend's own skinning from its rest pose.
For random poses of 0.3–0.5 rad on all of Anny's bones, 99% of the vertices agree within 3–4 mm and
the worst, at hips and shoulders, differ by 1–1.6 cm. ``canonical="rest"`` makes the canonical
template the rest mesh, and then both agree to round-off (the tests check this against Anny's own
forward pass).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import scipy.sparse as sp
import torch

from monocloth_warp.kernels import edges_from_faces, skin_points

from . import upsample
from .kinematics import Skeleton, relative_bone_transforms
from .rig import BodyData


@dataclasses.dataclass(frozen=True)
class CanonicalPose:
    """The canonical pose, relative to the backend's rest pose.

    Attributes:
        leg_abduction_deg: each hip turns the leg outward by this angle (about the facing axis).
        arm_elevation_deg: upper-arm elevation in the frontal plane after the change (degrees above
            horizontal; -30 is 30° below), or None to keep the rest arms.
    """

    leg_abduction_deg: float = 15.0
    arm_elevation_deg: float | None = -30.0

    @classmethod
    def parse(cls, value: str | CanonicalPose) -> CanonicalPose:
        """``"star"`` (the default pose), ``"rest"`` (no change) or a :class:`CanonicalPose`."""
        if isinstance(value, CanonicalPose):
            return value
        if value == "star":
            return cls()
        if value == "rest":
            return cls(leg_abduction_deg=0.0, arm_elevation_deg=None)
        raise ValueError(f"canonical: expected 'star', 'rest' or a CanonicalPose, got {value!r}")


def _about_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def arm_elevation(data: BodyData, side: str) -> float:
    """Rest elevation (radians above horizontal, frontal plane) of the ``side`` ("left"/"right") upper arm."""
    arm = data.rest_joints[data.bone(f"{side}_elbow")] - data.rest_joints[data.bone(f"{side}_shoulder")]
    return math.atan2(arm[1], abs(arm[0]))


def canonical_pose(data: BodyData, spec: CanonicalPose) -> np.ndarray:
    """``[J, 3, 3]`` pose (in the project's parameterisation) of the canonical template.

    The hip and shoulder drive bones' parents are unrotated in this pose, so their local rotations
    are world rotations about +z (the facing axis); +angle moves the left limb (+x) up and outward.
    """
    pose = np.tile(np.eye(3), (len(data.joint_names), 1, 1))
    for side, sign in (("left", 1.0), ("right", -1.0)):
        pose[data.bone(f"{side}_hip")] = _about_z(sign * math.radians(spec.leg_abduction_deg))
        if spec.arm_elevation_deg is not None:
            turn = math.radians(spec.arm_elevation_deg) - arm_elevation(data, side)
            pose[data.bone(f"{side}_shoulder")] = _about_z(sign * turn)
    return pose


def build_assets(data: BodyData, spec: CanonicalPose, upsample_vertices: int, max_influences: int) -> dict:
    """Everything derived from the rig that the model needs, as NumPy arrays for the cache.

    Keys: ``canonical_pose [J,3,3]``, ``canonical_verts [V,3]``, ``edges [E,2]``, and for the
    upsampled template ``up_faces``, ``up_edges``, ``up_part_labels``, ``up_skin_indices``,
    ``up_skin_weights``, ``up_canonical_verts``, ``up_steps`` and its base → upsampled operator as CSR
    arrays ``up_op_data/indices/indptr/shape``. Edges come from
    :func:`monocloth_warp.kernels.edges_from_faces` (stored, as that takes most of a load otherwise).
    """
    skeleton = Skeleton(data.parents, data.joint_names)
    pose = canonical_pose(data, spec)
    joints = torch.from_numpy(data.rest_joints)
    rot, pos = skeleton.forward_kinematics(torch.from_numpy(pose)[None], joints)
    to_canonical = relative_bone_transforms(rot, pos, torch.eye(3, dtype=torch.float64), joints)

    def pose_verts(rest: np.ndarray, indices: np.ndarray, weights: np.ndarray) -> np.ndarray:
        weights_t, indices_t = torch.from_numpy(weights), torch.from_numpy(indices)
        posed, _ = skin_points(torch.from_numpy(rest), to_canonical, weights_t, indices_t)
        return posed[0].numpy()

    steps = upsample.steps_for(len(data.rest_verts), data.faces, upsample_vertices)
    sub = upsample.subdivide(data.faces, len(data.rest_verts), data.part_labels, steps)
    k = min(max_influences, len(data.joint_names))
    up_indices, up_weights = upsample.carry_weights(
        sub.operator, data.skin_indices, data.skin_weights, len(data.joint_names), k
    )
    up_rest = sub.operator @ data.rest_verts
    op = sub.operator.tocsr()
    return {
        "canonical_pose": pose,
        "canonical_verts": pose_verts(data.rest_verts, data.skin_indices, data.skin_weights),
        "edges": edges_from_faces(torch.from_numpy(data.faces)).numpy(),
        "up_faces": sub.faces,
        "up_edges": edges_from_faces(torch.from_numpy(sub.faces)).numpy(),
        "up_part_labels": sub.part_labels,
        "up_skin_indices": up_indices,
        "up_skin_weights": up_weights,
        "up_canonical_verts": pose_verts(up_rest, up_indices, up_weights),
        "up_steps": np.array(steps),
        "up_op_data": op.data,
        "up_op_indices": op.indices.astype(np.int64),
        "up_op_indptr": op.indptr.astype(np.int64),
        "up_op_shape": np.array(op.shape),
    }


def operator_from_assets(assets: dict) -> sp.csr_matrix:
    """The base → upsampled vertex map stored by :func:`build_assets`."""
    shape = tuple(int(s) for s in assets["up_op_shape"])
    return sp.csr_matrix((assets["up_op_data"], assets["up_op_indices"], assets["up_op_indptr"]), shape=shape)

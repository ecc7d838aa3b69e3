"""What a backend hands to :class:`~monocloth_warp.body.base.BodyModel`: the rig in the world frame.

Backends (Anny, SMPL-X) differ in skeletons. They meet on a small set of *semantic joints*, the
SMPL-X body joints, which every backend maps onto its own bones. They serve three purposes:

* the pose feature of CloSim (:data:`BODY_JOINTS`, 21 joints × 6-D = 126 values);
* the canonical "star" pose (hips and shoulders);
* the built-in procedural motions.

Each semantic joint names a *drive* bone (where a procedural rotation is applied) and a *segment*
bone (the last bone of the limb segment that follows the joint). Its pose feature is the rotation
of its segment bone relative to its semantic parent's segment bone, so rotations spread over
several bones of one segment (Anny's twist bones) are all counted.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping

import numpy as np

from .kinematics import validate_parents

ROOT_JOINT = "pelvis"
# SMPL-X's body joints in the order of its ``body_pose`` (joint 1 to 21), with their parents.
SEMANTIC_PARENTS: dict[str, str] = {
    "left_hip": "pelvis",
    "right_hip": "pelvis",
    "spine1": "pelvis",
    "left_knee": "left_hip",
    "right_knee": "right_hip",
    "spine2": "spine1",
    "left_ankle": "left_knee",
    "right_ankle": "right_knee",
    "spine3": "spine2",
    "left_foot": "left_ankle",
    "right_foot": "right_ankle",
    "neck": "spine3",
    "left_collar": "spine3",
    "right_collar": "spine3",
    "head": "neck",
    "left_shoulder": "left_collar",
    "right_shoulder": "right_collar",
    "left_elbow": "left_shoulder",
    "right_elbow": "right_shoulder",
    "left_wrist": "left_elbow",
    "right_wrist": "right_elbow",
}
BODY_JOINTS: tuple[str, ...] = tuple(SEMANTIC_PARENTS)
SEMANTIC_JOINTS: tuple[str, ...] = (ROOT_JOINT, *BODY_JOINTS)


@dataclasses.dataclass(frozen=True)
class BodyData:
    """A backend's rig for its default shape, in the world frame (y up, facing +z, metres), rest pose.

    Arrays are NumPy, float64 / int64. ``V`` vertices, ``F`` triangles, ``J`` joints, ``K`` influences.

    Attributes:
        name: backend name ("anny", "smpl", "smplx").
        source: what the rig was built from (package version, model file and its hash).
        joint_names: ``J`` names; parents: ``J`` parent indices (root first, -1).
        rest_verts ``[V, 3]``, rest_joints ``[J, 3]``: the rest pose (all-identity pose).
        faces ``[F, 3]``; skin_indices / skin_weights ``[V, K]`` (weights sum to 1 per vertex).
        part_labels ``[V]``: :mod:`~monocloth_warp.body.parts` codes.
        semantic_joints: every name of :data:`SEMANTIC_JOINTS` → ``(drive bone, segment bone)``.
        shape_names / default_shape ``[S]``: the shape parameters and the values this rig was built at.
        shape_bounds: ``(low, high)`` every shape value must lie in, or None for unbounded.
    """

    name: str
    source: str
    joint_names: tuple[str, ...]
    parents: tuple[int, ...]
    rest_verts: np.ndarray
    rest_joints: np.ndarray
    faces: np.ndarray
    skin_indices: np.ndarray
    skin_weights: np.ndarray
    part_labels: np.ndarray
    semantic_joints: Mapping[str, tuple[str, str]]
    shape_names: tuple[str, ...]
    default_shape: np.ndarray
    shape_bounds: tuple[float, float] | None

    def __post_init__(self) -> None:
        validate_parents(self.parents, self.joint_names)
        num_verts, num_joints = len(self.rest_verts), len(self.joint_names)
        expect = {
            "rest_verts": (num_verts, 3),
            "rest_joints": (num_joints, 3),
            "skin_weights": self.skin_indices.shape,
            "part_labels": (num_verts,),
            "default_shape": (len(self.shape_names),),
        }
        for field, shape in expect.items():
            if getattr(self, field).shape != shape:
                raise ValueError(f"{self.name} rig: {field} has shape {getattr(self, field).shape}, expected {shape}")
        if self.faces.ndim != 2 or self.faces.shape[1] != 3 or self.faces.min() < 0 or self.faces.max() >= num_verts:
            raise ValueError(f"{self.name} rig: faces must be [F, 3] indices into {num_verts} vertices")
        if self.skin_indices.shape[0] != num_verts or self.skin_indices.max() >= num_joints:
            raise ValueError(f"{self.name} rig: skin_indices must be [V, K] indices into {num_joints} joints")
        if not np.allclose(self.skin_weights.sum(1), 1.0, atol=1e-6):
            raise ValueError(f"{self.name} rig: skinning weights must sum to 1 on every vertex")
        missing = set(SEMANTIC_JOINTS) - set(self.semantic_joints)
        unknown = {b for pair in self.semantic_joints.values() for b in pair} - set(self.joint_names)
        if missing or unknown:
            raise ValueError(
                f"{self.name} rig: semantic joints missing {sorted(missing)}, unknown bones {sorted(unknown)}"
            )

    def bone(self, semantic: str, which: str = "drive") -> int:
        """Index of the drive (or segment) bone of a semantic joint."""
        drive, segment = self.semantic_joints[semantic]
        return self.joint_names.index(drive if which == "drive" else segment)

    def to_arrays(self) -> tuple[dict[str, np.ndarray], dict]:
        """Arrays and JSON-able metadata for the cache (inverse of :meth:`from_arrays`)."""
        arrays = {f: getattr(self, f) for f in _ARRAY_FIELDS}
        meta = {f: getattr(self, f) for f in _META_FIELDS}
        meta["semantic_joints"] = {k: list(v) for k, v in self.semantic_joints.items()}
        return arrays, json.loads(json.dumps(meta))

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray], meta: Mapping) -> BodyData:
        return cls(
            **{f: np.asarray(arrays[f]) for f in _ARRAY_FIELDS},
            name=meta["name"],
            source=meta["source"],
            joint_names=tuple(meta["joint_names"]),
            parents=tuple(int(p) for p in meta["parents"]),
            semantic_joints={k: (v[0], v[1]) for k, v in meta["semantic_joints"].items()},
            shape_names=tuple(meta["shape_names"]),
            shape_bounds=None if meta["shape_bounds"] is None else tuple(meta["shape_bounds"]),
        )


_ARRAY_FIELDS = ("rest_verts", "rest_joints", "faces", "skin_indices", "skin_weights", "part_labels", "default_shape")
_META_FIELDS = ("name", "source", "joint_names", "parents", "shape_names", "shape_bounds")


@dataclasses.dataclass(frozen=True)
class ShapeBasis:
    """Linear shape space: ``rest(shape) = rest(0) + Σ_c coeff_c(shape) · dirs[c]`` for verts and joints.

    ``coeff`` is the identity for SMPL-X betas; Anny maps phenotypes to coefficients through its own
    (piecewise-multilinear) phenotype weights, from the ``extra`` arrays.

    Attributes:
        vert_dirs ``[C, V, 3]``, joint_dirs ``[C, J, 3]``: world-frame offsets per coefficient.
        base_verts ``[V, 3]``, base_joints ``[J, 3]``: the rest pose at all-zero coefficients.
        extra: backend arrays for the coefficient map.
    """

    vert_dirs: np.ndarray
    joint_dirs: np.ndarray
    base_verts: np.ndarray
    base_joints: np.ndarray
    extra: Mapping[str, np.ndarray] = dataclasses.field(default_factory=dict)

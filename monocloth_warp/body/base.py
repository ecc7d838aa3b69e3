"""``BodyModel``: one interface over every body backend (Anny, SMPL, SMPL-X).

A model holds a rig (joints, parents, skinning weights, part labels) and two templates in the
canonical pose — the base mesh and an upsampled one for the avatar's Gaussians — and poses them:

    bone_transforms, verts = body.forward(pose, shape, transl)

``pose`` follows the one parameterisation of :mod:`monocloth_warp.body.kinematics` (per-joint
rotations relative to the backend's rest pose, SMPL's convention). ``bone_transforms`` map the
canonical template to the posed body, so ``skin_points(template.verts, bone_transforms,
template.skin_weights, template.skin_indices)`` gives ``verts``; the same transforms skin anything
placed in canonical space (Gaussians, garments).

Frame: y up, the canonical body facing +z, x toward the body's left; metres.
"""

from __future__ import annotations

import dataclasses
import difflib
from collections.abc import Callable, Mapping, Sequence
from typing import NamedTuple

import numpy as np
import torch

from monocloth_warp.kernels import checks, skin_points

from . import parts
from .canonical import operator_from_assets
from .kinematics import Skeleton, relative_bone_transforms, rotation_6d
from .rig import BODY_JOINTS, SEMANTIC_PARENTS, BodyData, ShapeBasis

# Largest |RᵀR - I| entry accepted for a rotation matrix: loose enough for float32 round-off,
# tight enough to catch axis-angle vectors, Euler angles or scaled matrices passed by mistake.
_ROTATION_TOLERANCE = 1e-3


@dataclasses.dataclass(frozen=True)
class Template:
    """A triangle mesh in the canonical pose with its skinning and part labels.

    Attributes:
        verts: ``[V, 3]`` canonical vertex positions (default shape), the model's dtype and device.
        faces: ``[F, 3]`` int64 triangles (counter-clockwise seen from outside).
        skin_indices / skin_weights: ``[V, K]`` int64 bone indices and weights (each row sums to 1).
        part_labels: ``[V]`` int64, :data:`monocloth_warp.body.parts.PART_NAMES` codes.
        edges: ``[E, 2]`` int64 unique undirected mesh edges ``i < j``, the GCN's graph.
    """

    verts: torch.Tensor
    faces: torch.Tensor
    skin_indices: torch.Tensor
    skin_weights: torch.Tensor
    part_labels: torch.Tensor
    edges: torch.Tensor

    @property
    def num_verts(self) -> int:
        return self.verts.shape[0]

    def part_mask(self, part: str) -> torch.Tensor:
        """``[V]`` bool mask of one part ("body", "face", "left_hand", "right_hand")."""
        if part not in parts.PART_NAMES:
            raise ValueError(f"part: expected one of {parts.PART_NAMES}, got {part!r}")
        return self.part_labels == parts.PART_NAMES.index(part)

    def bone_region(self, bones: Sequence[int]) -> torch.Tensor:
        """``[V]`` bool mask of the vertices whose largest skinning weight is on one of ``bones``
        (joint indices, e.g. from :meth:`BodyModel.joint_index`): a body region such as the torso."""
        dominant = self.skin_indices.gather(1, self.skin_weights.argmax(1, keepdim=True))[:, 0]
        return torch.isin(dominant, torch.as_tensor(list(bones), dtype=torch.int64, device=dominant.device))


class BodyOutput(NamedTuple):
    """``bone_transforms [B, J, 4, 4]`` canonical → posed, and posed ``verts [B, V, 3]``."""

    bone_transforms: torch.Tensor
    verts: torch.Tensor


class ShapeSpace:
    """The shape parameters of a backend and their basis, loaded on first use.

    Args:
        names: ``S`` parameter names; default: ``[S]`` values the templates were built at.
        bounds: ``(low, high)`` each value must lie in, or None.
        load_basis: returns the :class:`~monocloth_warp.body.rig.ShapeBasis` (may be slow).
        coefficients: ``(shape [B, S], extra tensors) -> [B, C]`` basis coefficients.
    """

    def __init__(
        self,
        names: tuple[str, ...],
        default: np.ndarray,
        bounds: tuple[float, float] | None,
        load_basis: Callable[[], ShapeBasis],
        coefficients: Callable[[torch.Tensor, Mapping[str, torch.Tensor]], torch.Tensor],
    ) -> None:
        self.names, self.default, self.bounds = names, default, bounds
        self._load_basis, self.coefficients = load_basis, coefficients
        self._basis: ShapeBasis | None = None

    def basis(self) -> ShapeBasis:
        if self._basis is None:
            self._basis = self._load_basis()
        return self._basis


class BodyModel:
    """A posable body: rig, canonical templates (base and upsampled) and forward kinematics + skinning.

    Build one with :func:`monocloth_warp.body.load_body_model`. Attributes (tensors on ``device``,
    floats in ``dtype``):

    * ``name``; ``joint_names`` (``J``) and ``parents`` (root first, -1);
    * ``template`` and ``upsampled``: :class:`Template` in the canonical pose;
    * ``canonical_pose [J, 3, 3]``: the pose of the templates; ``canonical_rotations [J, 3, 3]`` (its
      world rotations) and ``canonical_joints [J, 3]``;
    * ``rest_joints [J, 3]``: joints of the rest pose (identity pose);
    * ``pose_feature_joints``: the 21 SMPL-X body-joint names of :meth:`pose_feature`;
    * ``shape_names`` / ``default_shape [S]``: the shape parameters (Anny: phenotypes in [0, 1];
      SMPL-X: betas).
    """

    def __init__(
        self,
        data: BodyData,
        assets: Mapping[str, np.ndarray],
        shape_space: ShapeSpace,
        *,
        device: torch.device | str = "cpu",
        dtype: torch.dtype = torch.float32,
    ) -> None:
        if dtype not in checks.FLOATS:
            raise TypeError(f"dtype: expected torch.float32 or torch.float64, got {dtype}")
        self._data, self._assets, self._shape_space = data, assets, shape_space
        # A concrete device ("cuda" → "cuda:0"), so it compares equal to the device of tensors made on it.
        self.device, self.dtype = torch.empty(0, device=device).device, dtype
        self.name = data.name
        self.source = data.source
        self.joint_names = data.joint_names
        self.parents = data.parents
        self.skeleton = Skeleton(data.parents, data.joint_names, self.device)
        self.pose_feature_joints = BODY_JOINTS
        self.shape_names = shape_space.names
        self.shape_bounds = shape_space.bounds

        def f(a: np.ndarray) -> torch.Tensor:
            return torch.as_tensor(np.asarray(a), dtype=dtype, device=self.device)

        def i(a: np.ndarray) -> torch.Tensor:
            return torch.as_tensor(np.asarray(a), dtype=torch.int64, device=self.device)

        self.default_shape = f(shape_space.default)
        self.rest_joints = f(data.rest_joints)
        self.canonical_pose = f(assets["canonical_pose"])
        with torch.no_grad():
            rot, pos = self.skeleton.forward_kinematics(self.canonical_pose[None], self.rest_joints)
        self.canonical_rotations, self.canonical_joints = rot[0], pos[0]
        self.template = Template(
            f(assets["canonical_verts"]),
            i(data.faces),
            i(data.skin_indices),
            f(data.skin_weights),
            i(data.part_labels),
            i(assets["edges"]),
        )
        self.upsampled = Template(
            f(assets["up_canonical_verts"]),
            i(assets["up_faces"]),
            i(assets["up_skin_indices"]),
            f(assets["up_skin_weights"]),
            i(assets["up_part_labels"]),
            i(assets["up_edges"]),
        )
        self.upsample_steps = int(assets["up_steps"])
        segments = [data.bone(name, "segment") for name in BODY_JOINTS]
        references = [data.bone(SEMANTIC_PARENTS[name], "segment") for name in BODY_JOINTS]
        self._feature_bones = (i(segments), i(references))
        self._shape_tensors: dict[str, torch.Tensor] | None = None

    # ------------------------------------------------------------------ construction helpers
    def to(self, device: torch.device | str | None = None, dtype: torch.dtype | None = None) -> BodyModel:
        """This model on another device and/or dtype (the shape basis, once loaded, is shared)."""
        return BodyModel(
            self._data, self._assets, self._shape_space, device=device or self.device, dtype=dtype or self.dtype
        )

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    @property
    def data(self) -> BodyData:
        """The backend's rig (NumPy, float64, rest pose)."""
        return self._data

    def identity_pose(self, batch: int = 1) -> torch.Tensor:
        """``[B, J, 3, 3]`` identities: the rest pose."""
        eye = torch.eye(3, dtype=self.dtype, device=self.device)
        return eye.expand(batch, self.num_joints, 3, 3).clone()

    def joint_index(self, name: str) -> int:
        """Index of a joint by name (clear error with close matches if unknown)."""
        if name not in self.joint_names:
            close = difflib.get_close_matches(name, self.joint_names, n=3)
            hint = f"; did you mean {close}?" if close else ""
            raise ValueError(f"unknown joint name {name!r} for body model {self.name!r}{hint}")
        return self.joint_names.index(name)

    def pose_from_named(self, rotations: Mapping[str, torch.Tensor], batch: int = 1) -> torch.Tensor:
        """A full pose from rotations of some joints (``[3, 3]`` or ``[B, 3, 3]`` each); others identity."""
        pose = self.identity_pose(batch)
        for name, rot in rotations.items():
            j = self.joint_index(name)
            checks.tensor(f"rotations[{name!r}]", rot, checks.FLOATS)
            if rot.shape[-2:] != (3, 3) or rot.dim() not in (2, 3):
                raise ValueError(f"rotations[{name!r}]: expected [3, 3] or [B, 3, 3], got {list(rot.shape)}")
            pose[:, j] = rot.to(self.device, self.dtype)
        return pose

    def shape_from_named(self, values: Mapping[str, float]) -> torch.Tensor:
        """``[1, S]`` shape parameters: the default with some values replaced by name."""
        shape = self.default_shape.clone()
        for name, value in values.items():
            if name not in self.shape_names:
                raise ValueError(
                    f"unknown shape parameter {name!r} for {self.name!r}; expected one of {self.shape_names}"
                )
            shape[self.shape_names.index(name)] = float(value)
        return shape[None]

    # ------------------------------------------------------------------ posing
    def forward(
        self,
        pose: torch.Tensor,
        shape: torch.Tensor | None = None,
        transl: torch.Tensor | None = None,
        *,
        upsampled: bool = False,
        check_values: bool = True,
    ) -> BodyOutput:
        """Pose the canonical template.

        Args:
            pose: ``[B, J, 3, 3]`` rotations (rest-relative, see :mod:`~monocloth_warp.body.kinematics`).
            shape: ``[B, S]`` or ``[1, S]`` shape parameters, or None for the default shape (whose
                canonical template is precomputed; other shapes re-pose their rest mesh first).
            transl: ``[B, 3]`` root translation (metres, world frame), or None.
            upsampled: pose the upsampled template instead of the base mesh.
            check_values: check values (finite, rotations orthonormal, shape in bounds); this reads
                them back (a device sync). Pass False in hot loops on validated inputs.

        Returns:
            :class:`BodyOutput` ``(bone_transforms [B, J, 4, 4], verts [B, V, 3])``; gradients flow to
            pose, shape and transl.
        """
        pose, shape, transl = self._check(pose, shape, transl, check_values)
        rest_joints, canonical_joints, canonical_verts = self._shaped(shape, upsampled)
        bone_transforms, _ = self._bones(pose, rest_joints, canonical_joints, transl)
        tpl = self.upsampled if upsampled else self.template
        verts, _ = skin_points(canonical_verts, bone_transforms, tpl.skin_weights, tpl.skin_indices, check_values=False)
        return BodyOutput(bone_transforms, verts)

    __call__ = forward

    def posed_bones(
        self,
        pose: torch.Tensor,
        shape: torch.Tensor | None = None,
        transl: torch.Tensor | None = None,
        *,
        check_values: bool = True,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`forward`'s ``bone_transforms [B, J, 4, 4]`` (canonical → posed) and the posed joints
        ``[B, J, 3]``, without posing the mesh (arguments as :meth:`forward`'s)."""
        pose, shape, transl = self._check(pose, shape, transl, check_values)
        rest_joints, canonical_joints, _ = self._shaped(shape, False)
        return self._bones(pose, rest_joints, canonical_joints, transl)

    def joints(
        self, pose: torch.Tensor, shape: torch.Tensor | None = None, transl: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Posed joint positions ``[B, J, 3]``."""
        pose, shape, transl = self._check(pose, shape, transl, True)
        return self.skeleton.forward_kinematics(pose, self._rest_joints_of(shape), transl)[1]

    def rest_transforms(
        self, pose: torch.Tensor, shape: torch.Tensor | None = None, transl: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Bone transforms from the **rest** pose (not the canonical one) to the posed body, ``[B, J, 4, 4]``."""
        pose, shape, transl = self._check(pose, shape, transl, True)
        rest_joints = self._rest_joints_of(shape)
        rot, pos = self.skeleton.forward_kinematics(pose, rest_joints, transl)
        return relative_bone_transforms(rot, pos, torch.eye(3, dtype=self.dtype, device=self.device), rest_joints)

    def canonical_verts(self, shape: torch.Tensor | None = None, *, upsampled: bool = False) -> torch.Tensor:
        """The canonical template of a shape, ``[B, V, 3]`` (``[1, V, 3]`` for the default)."""
        batch = 1 if shape is None else checks.tensor("shape", shape, checks.FLOATS).shape[0]
        _, shape, _ = self._check(self.identity_pose(batch), shape, None, True)
        verts = self._shaped(shape, upsampled)[2]
        return verts[None] if verts.dim() == 2 else verts

    def pose_feature(self, pose: torch.Tensor) -> torch.Tensor:
        """CloSim's pose feature ``[B, 126]``: 6-D rotations of the 21 :attr:`pose_feature_joints`.

        Each is the rotation of the joint's segment bone relative to its parent joint's segment bone
        (see :mod:`~monocloth_warp.body.rig`), flattened by :func:`~monocloth_warp.body.kinematics.rotation_6d`
        in the order of :attr:`pose_feature_joints`. The rest pose gives identities.
        """
        pose, _, _ = self._check(pose, None, None, False)
        rot = self.skeleton.world_rotations(pose)
        segments, references = self._feature_bones
        relative = rot[:, references].transpose(-1, -2) @ rot[:, segments]
        return rotation_6d(relative).reshape(pose.shape[0], -1)

    # ------------------------------------------------------------------ internals
    def _bones(self, pose, rest_joints, canonical_joints, transl) -> tuple[torch.Tensor, torch.Tensor]:
        """``(bone_transforms, joints)`` of checked ``pose`` for a shape's rest and canonical joints."""
        rot, pos = self.skeleton.forward_kinematics(pose, rest_joints, transl)
        return relative_bone_transforms(rot, pos, self.canonical_rotations, canonical_joints), pos

    def _rest_joints_of(self, shape: torch.Tensor | None) -> torch.Tensor:
        if shape is None:
            return self.rest_joints
        basis = self._shape_basis()
        coeffs = self._shape_space.coefficients(shape, basis)
        return basis["base_joints"] + torch.einsum("bc,cjx->bjx", coeffs, basis["joint_dirs"])

    def _shaped(self, shape: torch.Tensor | None, upsampled: bool) -> tuple[torch.Tensor, ...]:
        """``(rest_joints, canonical_joints, canonical_verts)`` for a shape (None: the default)."""
        tpl = self.upsampled if upsampled else self.template
        if shape is None:
            return self.rest_joints, self.canonical_joints, tpl.verts
        basis = self._shape_basis()
        coeffs = self._shape_space.coefficients(shape, basis)
        rest_joints = basis["base_joints"] + torch.einsum("bc,cjx->bjx", coeffs, basis["joint_dirs"])
        rest_verts = basis["base_verts"] + torch.einsum("bc,cvx->bvx", coeffs, basis["vert_dirs"])
        if upsampled:
            batch, num_verts = rest_verts.shape[:2]
            flat = rest_verts.permute(1, 0, 2).reshape(num_verts, batch * 3)
            rest_verts = torch.sparse.mm(basis["operator"], flat).reshape(-1, batch, 3).permute(1, 0, 2)
        canonical = self.canonical_pose.expand(shape.shape[0], -1, -1, -1)
        rot, pos = self.skeleton.forward_kinematics(canonical, rest_joints)
        eye = torch.eye(3, dtype=self.dtype, device=self.device)
        to_canonical = relative_bone_transforms(rot, pos, eye, rest_joints)
        verts, _ = skin_points(rest_verts, to_canonical, tpl.skin_weights, tpl.skin_indices, check_values=False)
        return rest_joints, pos, verts

    def _shape_basis(self) -> dict[str, torch.Tensor]:
        if self._shape_tensors is None:
            basis = self._shape_space.basis()
            op = operator_from_assets(self._assets).tocoo()
            indices = torch.as_tensor(np.stack([op.row, op.col]), dtype=torch.int64)
            operator = torch.sparse_coo_tensor(indices, torch.as_tensor(op.data), op.shape, check_invariants=True)
            operator = operator.coalesce()
            tensors = {
                "vert_dirs": basis.vert_dirs,
                "joint_dirs": basis.joint_dirs,
                "base_verts": basis.base_verts,
                "base_joints": basis.base_joints,
                **basis.extra,
            }
            self._shape_tensors = {
                k: torch.as_tensor(v, dtype=self.dtype, device=self.device) for k, v in tensors.items()
            }
            self._shape_tensors["operator"] = operator.to(device=self.device, dtype=self.dtype)
        return self._shape_tensors

    def _check(
        self, pose: torch.Tensor, shape: torch.Tensor | None, transl: torch.Tensor | None, check_values: bool
    ) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor | None]:
        checks.tensor("pose", pose, checks.FLOATS)
        if pose.dim() == 3 and pose.shape[-1] == 3 and pose.shape[-2] == self.num_joints:
            raise ValueError(
                f"pose: expected [B, {self.num_joints}, 3, 3] rotation matrices, got {list(pose.shape)} "
                "(axis-angle? convert with roma.rotvec_to_rotmat)"
            )
        shapes = checks.Shapes(J=self.num_joints, S=len(self.shape_names))
        shapes.check("pose", pose, ("B", "J", 3, 3))
        for name, t in (("pose", pose), ("shape", shape), ("transl", transl)):
            if t is None:
                continue
            checks.tensor(name, t, checks.FLOATS)
            if t.dtype != self.dtype or t.device != self.device:
                raise TypeError(
                    f"{name}: expected {str(self.dtype).replace('torch.', '')} on {self.device} like the body model, "
                    f"got {str(t.dtype).replace('torch.', '')} on {t.device} (use body.to(...) or tensor.to(...))"
                )
        if transl is not None:
            shapes.check("transl", transl, ("B", 3))
        if shape is not None:
            if shape.dim() != 2 or shape.shape[0] not in (1, shapes["B"]):
                raise ValueError(
                    f"shape: expected [B, {len(self.shape_names)}] or [1, {len(self.shape_names)}] with "
                    f"B={shapes['B']} (from pose), got {list(shape.shape)}"
                )
            shapes.check("shape", shape, (None, "S"))
            shape = shape.expand(shapes["B"], -1)
        if check_values:
            for name, t in (("pose", pose), ("shape", shape), ("transl", transl)):
                if t is not None:
                    checks.finite(name, t)
            _check_rotations(pose)
            if shape is not None and self.shape_bounds is not None:
                _check_bounds(shape, self.shape_names, self.shape_bounds)
        return pose, shape, transl


def _check_rotations(pose: torch.Tensor) -> None:
    eye = torch.eye(3, dtype=pose.dtype, device=pose.device)
    error = (pose.transpose(-1, -2) @ pose - eye).abs().amax(dim=(-1, -2))
    det = torch.linalg.det(pose)
    bad = (error > _ROTATION_TOLERANCE) | (det <= 0)
    if bool(bad.any()):
        b, j = (int(x) for x in torch.nonzero(bad)[0])
        raise ValueError(
            f"pose: entry [{b}, {j}] is not a rotation matrix (|RᵀR - I| = {float(error[b, j]):.3g}, "
            f"det = {float(det[b, j]):.3g}); {int(bad.sum())} such entries"
        )


def _check_bounds(shape: torch.Tensor, names: tuple[str, ...], bounds: tuple[float, float]) -> None:
    low, high = bounds
    outside = (shape < low) | (shape > high)
    if bool(outside.any()):
        b, s = (int(x) for x in torch.nonzero(outside)[0])
        raise ValueError(
            f"shape: {names[s]} = {float(shape[b, s]):.4g} (batch {b}) is outside [{low}, {high}]; "
            f"{int(outside.sum())} values out of range"
        )

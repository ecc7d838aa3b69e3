"""The Anny backend (``anny`` on PyPI; Apache-2.0 code, CC0 MakeHuman assets) — the default body.

``anny.Anny()`` as it comes: z up, metres, facing −y, rest pose an A-pose, 104 bones, 13,718
vertices, 27,420 triangles, 9 bone influences per vertex, linear blend skinning (its ``warp_lbs``
default, also its ``lbs`` option; dual quaternions only on request). This module converts it to the
project's frame in exactly one place, :data:`ANNY_TO_WORLD` (x stays the body's left, z up becomes
y up, −y forward becomes +z).

Parts come from Anny's own UV part map (``data/segmentation``): its ``hand.L`` / ``hand.R`` regions
are the hands; its head region with the eyes, eye cavities, mouth cavity and tongue is the head,
whose front is the face (:func:`monocloth_warp.body.parts.front_of_head`).

Shape: Anny's six default phenotypes (gender, age, muscle, weight, height, proportions), each in
[0, 1], 0.5 by default. They act through Anny's compact phenotype basis (136 blendshapes of
vertices and joints); :func:`phenotype_coefficients` uses Anny's own phenotype weighting.

Instantiating ``anny.Anny()`` is slow the first time on a machine (Anny builds ~790 MB under
``~/.cache/anny``, or ``$ANNY_CACHE_DIR``, in about three minutes); this module runs it only when the
project's own cache (:mod:`monocloth_warp.body.cache`) lacks an entry.
"""

from __future__ import annotations

import importlib.metadata
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

from . import parts
from .rig import BodyData, ShapeBasis

# The one conversion from Anny's frame (z up, facing −y) to the project's (y up, facing +z).
ANNY_TO_WORLD = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])

PHENOTYPES = ("gender", "age", "muscle", "weight", "height", "proportions")
PHENOTYPE_BOUNDS = (0.0, 1.0)

HEAD_PARTS = (
    "head",
    "eye_back.L",
    "eye_front.L",
    "eye_back.R",
    "eye_front.R",
    "eye_cavity.L",
    "eye_cavity.R",
    "mouth_cavity",
    "tongue",
)


def _semantic_bones() -> dict[str, tuple[str, str]]:
    """Semantic joint → (drive bone, segment bone); see :mod:`monocloth_warp.body.rig`.

    Anny splits thighs, shins and upper arms into two bones (the second one twists), the spine into
    five and the neck into three; a segment bone is the last bone of its limb segment.
    """
    bones = {
        "pelvis": ("root", "root"),
        "spine1": ("spine05", "spine04"),
        "spine2": ("spine03", "spine03"),
        "spine3": ("spine02", "spine01"),
        "neck": ("neck01", "neck03"),
        "head": ("head", "head"),
    }
    for side, s in (("left", "L"), ("right", "R")):
        bones |= {
            f"{side}_hip": (f"upperleg01.{s}", f"upperleg02.{s}"),
            f"{side}_knee": (f"lowerleg01.{s}", f"lowerleg02.{s}"),
            f"{side}_ankle": (f"foot.{s}", f"foot.{s}"),
            f"{side}_foot": (f"toe3-1.{s}", f"toe3-1.{s}"),
            f"{side}_collar": (f"clavicle.{s}", f"shoulder01.{s}"),
            f"{side}_shoulder": (f"upperarm01.{s}", f"upperarm02.{s}"),
            f"{side}_elbow": (f"lowerarm01.{s}", f"lowerarm02.{s}"),
            f"{side}_wrist": (f"wrist.{s}", f"wrist.{s}"),
        }
    return bones


SEMANTIC_BONES = _semantic_bones()


def anny_version() -> str:
    """The installed ``anny`` version (without importing it)."""
    try:
        return importlib.metadata.version("anny")
    except importlib.metadata.PackageNotFoundError as err:
        raise ImportError("the Anny body model needs the 'anny' package: pip install 'anny>=0.6.2'") from err


def phenotype_vector(values: Mapping[str, float] | None) -> np.ndarray:
    """``[6]`` phenotypes in :data:`PHENOTYPES` order from a mapping (missing ones 0.5), validated."""
    values = dict(values or {})
    unknown = set(values) - set(PHENOTYPES)
    if unknown:
        raise ValueError(f"phenotype: unknown names {sorted(unknown)}; Anny's phenotypes are {PHENOTYPES}")
    vector = np.array([float(values.get(name, 0.5)) for name in PHENOTYPES])
    for name, value in zip(PHENOTYPES, vector, strict=True):
        if not PHENOTYPE_BOUNDS[0] <= value <= PHENOTYPE_BOUNDS[1]:
            raise ValueError(f"phenotype: {name} = {value} is outside [0, 1]")
    return vector


def instantiate_anny() -> Any:
    """``anny.Anny()`` with its defaults (slow on a cold Anny cache, see the module docstring)."""
    import anny

    return anny.Anny()


def _world(points: torch.Tensor) -> np.ndarray:
    return points.detach().cpu().double().numpy() @ ANNY_TO_WORLD.T


def build_anny(model: Any, phenotype: np.ndarray) -> tuple[BodyData, ShapeBasis]:
    """The rig of an instantiated Anny model at a phenotype, and its shape basis (world frame)."""
    from anny.face_segmentation import get_face_segmentation_mask

    if tuple(model.phenotype_labels) != PHENOTYPES:
        raise ValueError(f"Anny model: expected phenotypes {PHENOTYPES}, got {tuple(model.phenotype_labels)}")
    with torch.no_grad():
        out = model(phenotype_kwargs=dict(zip(PHENOTYPES, phenotype.tolist(), strict=True)))
    rest_verts = _world(out["rest_vertices"][0])
    faces = model.get_triangular_faces().cpu().numpy().astype(np.int64)
    polygons = model.faces.cpu().numpy()

    def region(labels) -> np.ndarray:
        mask = get_face_segmentation_mask(model, list(labels)).cpu().numpy()
        return parts.vertex_mask_from_faces(polygons, mask, len(rest_verts))

    left, right = region(["hand.L"]), region(["hand.R"])
    face = parts.front_of_head(rest_verts, region(HEAD_PARTS))
    data = BodyData(
        name="anny",
        source=f"anny {anny_version()}",
        joint_names=tuple(model.bone_labels),
        parents=tuple(int(p) for p in model.bone_parents),
        rest_verts=rest_verts,
        rest_joints=_world(out["rest_bone_heads"][0]),
        faces=faces,
        skin_indices=model.vertex_bone_indices.cpu().numpy().astype(np.int64),
        skin_weights=model.vertex_bone_weights.detach().cpu().double().numpy(),
        part_labels=parts.compose_labels(len(rest_verts), face, left, right),
        semantic_joints=SEMANTIC_BONES,
        shape_names=PHENOTYPES,
        default_shape=phenotype,
        shape_bounds=PHENOTYPE_BOUNDS,
    )
    basis = ShapeBasis(
        vert_dirs=(model.blendshapes.detach().cpu().double().numpy() @ ANNY_TO_WORLD.T).astype(np.float32),
        joint_dirs=model.bone_heads_blendshapes.detach().cpu().double().numpy() @ ANNY_TO_WORLD.T,
        base_verts=_world(model.template_vertices),
        base_joints=_world(model.template_bone_heads),
        extra={
            "phenotype_mask": model.stacked_phenotype_blend_shapes_mask.cpu().numpy(),
            "phenotype_projection": model.phenotype_blendshape_projection.cpu().numpy(),
        },
    )
    return data, basis


def phenotype_coefficients(phenotypes: torch.Tensor, basis: Mapping[str, torch.Tensor]) -> torch.Tensor:
    """Anny's blendshape coefficients ``[B, C]`` of phenotypes ``[B, 6]`` (Anny's own weighting)."""
    from anny.models.phenotype import make_phenotype_anchors, phenotype_blendshape_weights

    anchors = make_phenotype_anchors(phenotypes.dtype, phenotypes.device)
    weights = phenotype_blendshape_weights(
        phenotypes, list(PHENOTYPES), anchors, basis["phenotype_mask"], extrapolate=False
    )
    return weights @ basis["phenotype_projection"]


def to_anny_pose(model: Any, rest_transforms: torch.Tensor, phenotype: np.ndarray) -> torch.Tensor:
    """Anny's own pose parameters (``'local-ref'`` deltas, ``[B, 104, 4, 4]``) for a posed body.

    Args:
        model: an instantiated ``anny.Anny()`` (its default pose parameterisation).
        rest_transforms: ``[B, J, 4, 4]`` rest → posed bone transforms in the world frame, from
            :meth:`monocloth_warp.body.BodyModel.rest_transforms`.
        phenotype: ``[6]`` the phenotype both sides use.

    ``model(pose_parameters=to_anny_pose(...), phenotype_kwargs=...)`` then poses Anny's own mesh
    the same way (Anny's vertices, in Anny's frame).
    """
    frame = torch.eye(4, dtype=rest_transforms.dtype, device=rest_transforms.device)
    frame[:3, :3] = torch.as_tensor(ANNY_TO_WORLD, dtype=rest_transforms.dtype, device=rest_transforms.device)
    transforms = frame.T @ rest_transforms @ frame
    with torch.no_grad():
        rest = model(phenotype_kwargs=dict(zip(PHENOTYPES, phenotype.tolist(), strict=True)))["rest_bone_poses"]
    rest = rest.to(transforms.dtype).expand_as(transforms)
    return model.get_pose_parameterization(
        {"rest_bone_poses": rest, "bone_poses": transforms @ rest}, pose_parameterization="local-ref"
    )

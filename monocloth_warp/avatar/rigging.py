"""Skinning of loose garments: a skirt or dress hangs from the hips, it is not split by the legs.

The avatar's Gaussians are skinned with the body's own weights, so a cloth Gaussian on the thigh
follows the thigh. A skirt's material does not: it hangs from the waist and the legs move inside it,
so with body skinning the same Gaussian sweeps across the skirt's print from frame to frame (its
colour averages to a blur) and the legs tear the skirt apart between them. :func:`hip_skinning`
hands the leg bones' share of the cloth Gaussians' weights to the pelvis (the skinning root), so
the garment moves rigidly with the hips below the waist; CloSim's offsets and the collision term
then move it off the legs and let it swing. For trousers the body's skinning is the right one.

:func:`resolve_cloth_skinning` picks between them (``ModelConfig.cloth_skinning``): ``"body"``,
``"hips"`` or ``"auto"``, which is ``"hips"`` when the subject says its garment is a dress or a
skirt (``metadata.garment.name``, as the synthetic generators record it) and ``"body"`` otherwise.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch

CLOTH_SKINNING = ("auto", "body", "hips")
LOOSE_GARMENTS = ("dress", "skirt")


def leg_bones(body) -> tuple[torch.Tensor, int]:
    """``([J] bool, root)``: the bones from each hip's drive bone down (thighs, shins, feet, toes) of a
    :class:`~monocloth_warp.body.BodyModel`, and the index of its pelvis bone."""
    parents = list(body.parents)
    hips = {body.data.bone("left_hip"), body.data.bone("right_hip")}
    legs = torch.zeros(len(parents), dtype=torch.bool)
    for bone in range(len(parents)):
        b = bone
        while b >= 0 and b not in hips:
            b = parents[b]
        legs[bone] = b >= 0
    return legs, body.data.bone("pelvis")


def hip_skinning(skin_indices: torch.Tensor, cloth: torch.Tensor, legs: torch.Tensor, root: int) -> torch.Tensor:
    """Skinning indices ``[N, K]`` with every leg bone (``legs [J]`` bool) of the rows in ``cloth [N]``
    (bool) replaced by ``root``: those weights now move with the pelvis. Weights are unchanged (a
    row may name the root more than once; skinning sums its slots)."""
    if skin_indices.dim() != 2 or cloth.shape != skin_indices.shape[:1]:
        raise ValueError(f"skin_indices [N, K] and cloth [N]: got {list(skin_indices.shape)} and {list(cloth.shape)}")
    if not 0 <= root < legs.numel() or bool(legs[root]):
        raise ValueError(f"root: expected a bone in [0, {legs.numel()}) that is not a leg bone, got {root}")
    legs = legs.to(skin_indices.device)
    replace = cloth.to(skin_indices.device, torch.bool)[:, None] & legs[skin_indices]
    return torch.where(replace, torch.full_like(skin_indices, root), skin_indices)


def resolve_cloth_skinning(choice: str, metadata: Mapping[str, Any]) -> str:
    """``"body"`` or ``"hips"`` for a ``ModelConfig.cloth_skinning`` choice and a subject's metadata."""
    if choice not in CLOTH_SKINNING:
        raise ValueError(f"model.cloth_skinning: expected one of {CLOTH_SKINNING}, got {choice!r}")
    if choice != "auto":
        return choice
    return "hips" if loose_garment(metadata) else "body"


def loose_garment(metadata: Mapping[str, Any]) -> bool:
    """Whether a subject's metadata names a loose garment (``metadata.garment.name`` a dress or skirt,
    as the synthetic generators record it)."""
    garment = metadata.get("garment") if isinstance(metadata, Mapping) else None
    name = garment.get("name") if isinstance(garment, Mapping) else None
    return name in LOOSE_GARMENTS


__all__ = ["CLOTH_SKINNING", "LOOSE_GARMENTS", "hip_skinning", "leg_bones", "loose_garment", "resolve_cloth_skinning"]

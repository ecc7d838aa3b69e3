"""Reference linear blend skinning (see ``monocloth_warp.kernels.lbs`` for the math)."""

from __future__ import annotations

import roma
import torch


def skin_points(
    points: torch.Tensor,
    bone_transforms: torch.Tensor,
    skin_weights: torch.Tensor,
    skin_indices: torch.Tensor | None = None,
    *,
    check_values: bool = True,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Same contract as :func:`monocloth_warp.kernels.skin_points`, in plain torch ops."""
    del check_values  # the reference trusts its inputs
    affine = bone_transforms[..., :3, :4]  # [B, J, 3, 4]
    if skin_indices is None:
        mixed = torch.einsum("nj,bjxy->bnxy", skin_weights, affine)
    else:
        gathered = affine[:, skin_indices.long()]  # [B, N, K, 3, 4]
        mixed = (skin_weights[None, :, :, None, None] * gathered).sum(dim=2)
    blended = mixed[..., :3]
    pts = points.expand(bone_transforms.shape[0], *points.shape[-2:]) if points.dim() == 2 else points
    posed = torch.einsum("bnxy,bny->bnx", blended, pts) + mixed[..., 3]
    return posed, blended


def posed_frames(
    blended: torch.Tensor, quats: torch.Tensor, *, check_values: bool = True
) -> tuple[torch.Tensor, torch.Tensor]:
    """Same contract as :func:`monocloth_warp.kernels.posed_frames`, in roma and torch ops (roma is xyzw)."""
    del check_values
    rotations = roma.special_gramschmidt(blended[..., :2])  # [B, N, 3, 3]
    q_rot = roma.rotmat_to_unitquat(rotations)  # [B, N, 4]
    q = roma.quat_wxyz_to_xyzw(torch.nn.functional.normalize(quats, dim=-1))  # [N or B, N, 4]
    return roma.quat_xyzw_to_wxyz(roma.quat_product(q_rot, q)), rotations

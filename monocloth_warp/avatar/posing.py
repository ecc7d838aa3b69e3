"""Posing canonical Gaussians with linear blend skinning.

Means go through :func:`monocloth_warp.kernels.skin_points`. Orientations are rotated by the rotation
closest to the blended linear part of the skinning (Gram–Schmidt on its first two columns, which is
exact for rigid bones and well defined for blends of nearly rigid ones); scales are left as they
are, since the blend's stretch is a skinning artefact, not a property of the surface.
:func:`pose_gaussians` finds the rotations and turns the quaternions in one fused op,
:func:`monocloth_warp.kernels.posed_frames`; :func:`posed_rotations` and :func:`rotate_quats` are the
same math in torch, for callers with rotations of their own. Quaternions are wxyz (the project's
convention); roma, used for the algebra, is xyzw.
"""

from __future__ import annotations

import roma
import torch

from monocloth_warp.kernels import posed_frames, skin_points


def posed_rotations(blended: torch.Tensor) -> torch.Tensor:
    """``[..., 3, 3]`` blended skinning matrices → the nearest rotations ``[..., 3, 3]``."""
    return roma.special_gramschmidt(blended[..., :2])


def rotate_quats(rotations: torch.Tensor, quats: torch.Tensor) -> torch.Tensor:
    """Left-multiply wxyz quaternions ``[..., 4]`` by rotation matrices ``[..., 3, 3]``; returns wxyz."""
    q_rot = roma.rotmat_to_unitquat(rotations)  # xyzw
    q = roma.quat_wxyz_to_xyzw(torch.nn.functional.normalize(quats, dim=-1))
    return roma.quat_xyzw_to_wxyz(roma.quat_product(q_rot, q))


def pose_gaussians(
    means: torch.Tensor,
    quats: torch.Tensor,
    bone_transforms: torch.Tensor,
    skin_weights: torch.Tensor,
    skin_indices: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Skin canonical Gaussians into ``B`` poses.

    Args:
        means: ``[N, 3]`` canonical centres. quats: ``[N, 4]`` wxyz canonical orientations.
        bone_transforms: ``[B, J, 4, 4]`` canonical → posed. skin_weights/indices: ``[N, K]``.

    Returns:
        ``means [B, N, 3]``, ``quats [B, N, 4]`` (wxyz, unit) and the posed rotations ``[B, N, 3, 3]``
        (to carry normals and other directions).
    """
    posed, blended = skin_points(means, bone_transforms, skin_weights, skin_indices, check_values=False)
    # rotate_quats(posed_rotations(blended), quats) in one fused op (the same values and signs)
    posed_quats, rotations = posed_frames(blended, quats, check_values=False)
    return posed, posed_quats, rotations


def vertex_normals(verts: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """Area-weighted unit vertex normals ``[..., V, 3]`` of a triangle mesh ``verts [..., V, 3]``."""
    a, b, c = (verts[..., faces[:, i], :] for i in range(3))
    face_n = torch.linalg.cross(b - a, c - a)  # [..., F, 3], length = 2 · area
    normals = torch.zeros_like(verts)
    for i in range(3):
        normals = normals.index_add(-2, faces[:, i], face_n)
    return torch.nn.functional.normalize(normals, dim=-1, eps=1e-12)

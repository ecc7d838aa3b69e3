"""pose_gaussians: the fused orientation op gives what the roma path gave, values, signs and gradients."""

from __future__ import annotations

import torch

from monocloth_warp.avatar.posing import pose_gaussians, posed_rotations, rotate_quats
from monocloth_warp.kernels import skin_points


def roma_path(means, quats, bone_transforms, skin_weights, skin_indices):
    """pose_gaussians as it was before posed_frames: skin_points, then the torch rotation chain."""
    posed, blended = skin_points(means, bone_transforms, skin_weights, skin_indices)
    rotations = posed_rotations(blended)
    return posed, rotate_quats(rotations, quats.expand(posed.shape[0], -1, -1)), rotations


def test_pose_gaussians_matches_the_roma_path(dtype, device, gen):
    batch, num_points, num_bones, per_point = 2, 200, 12, 4
    skew = torch.randn((batch, num_bones, 3, 3), generator=gen, dtype=torch.float64)
    rot = torch.linalg.matrix_exp(skew - skew.mT)  # rotations of any angle up to half turns
    transforms = torch.eye(4, dtype=torch.float64).repeat(batch, num_bones, 1, 1)
    transforms[..., :3, :3] = rot
    transforms[..., :3, 3] = torch.randn((batch, num_bones, 3), generator=gen, dtype=torch.float64)
    weights = torch.rand((num_points, per_point), generator=gen, dtype=torch.float64) ** 4  # mostly one bone
    weights /= weights.sum(1, keepdim=True)
    indices = torch.randint(0, num_bones, (num_points, per_point), generator=gen)
    means = torch.randn((num_points, 3), generator=gen, dtype=torch.float64)
    quats = 3.0 * torch.randn((num_points, 4), generator=gen, dtype=torch.float64)  # not unit
    inputs = [t.to(device, dtype) for t in (means, quats, transforms, weights)]
    indices = indices.to(device)
    cotangents = [
        torch.randn((batch, num_points, k), generator=gen, dtype=torch.float64).to(device, dtype) for k in (3, 4)
    ]

    def run(fn):
        leaves = [t.clone().requires_grad_() for t in inputs]
        posed, quats_out, rotations = fn(*leaves[:3], leaves[3], indices)
        loss = (posed * cotangents[0]).sum() + (quats_out * cotangents[1]).sum() + rotations[..., 0].sum()
        return (posed, quats_out, rotations), torch.autograd.grad(loss, leaves)

    (ours, ours_grads), (ref, ref_grads) = run(pose_gaussians), run(roma_path)
    tol = dict(rtol=1e-5, atol=1e-5) if dtype == torch.float32 else dict(rtol=1e-12, atol=1e-12)
    for a, b in zip(ours, ref, strict=True):
        torch.testing.assert_close(a, b, **tol)
    grad_tol = dict(rtol=1e-4, atol=1e-4) if dtype == torch.float32 else tol
    for a, b in zip(ours_grads, ref_grads, strict=True):
        torch.testing.assert_close(a, b, **grad_tol)

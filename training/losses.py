"""The image, geometry and temporal terms of MonoCloth's objective (the paper's Loss Functions section).

All functions take channels-last renders as the rasterizer returns them (``[C, H, W, D]``) and return
scalar tensors; masks are ``[C, H, W, 1]`` floats in [0, 1]. Physics terms live in
``monocloth_warp.kernels`` (cloth energies) and are weighted by the trainer; the L1 + SSIM and silhouette
terms are ``monocloth_warp.metrics``' ``rgb_loss`` and ``silhouette_loss`` (the evaluation's test-time
pose fit minimises them too).
"""

from __future__ import annotations

import torch


def cloth_loss(cloth_render: torch.Tensor, target: torch.Tensor, cloth_mask: torch.Tensor) -> torch.Tensor:
    """L_cloth: the cloth Gaussians rendered alone (black background) against the masked garment pixels."""
    return (cloth_render - target * cloth_mask).abs().mean()


def normal_loss(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """L_N = 1 − ⟨N_pred, N_gt⟩ averaged over masked pixels with a known prior normal (rendered normals
    are renormalised; a prior normal of zero length means unknown, as the subject format writes it)."""
    pred_unit = torch.nn.functional.normalize(pred, dim=-1, eps=1e-6)
    cos = (pred_unit * target).sum(-1, keepdim=True)
    valid = mask * (target.square().sum(-1, keepdim=True) > 0.25).to(mask.dtype)
    return ((1.0 - cos) * valid).sum() / valid.sum().clamp_min(1.0)


def erode(mask: torch.Tensor, pixels: int) -> torch.Tensor:
    """``mask`` ``[C, H, W, 1]`` (0/1) with every pixel within ``pixels`` (Chebyshev distance) of a zero removed."""
    if pixels <= 0:
        return mask
    outside = (1.0 - mask).permute(0, 3, 1, 2)
    grown = torch.nn.functional.max_pool2d(outside, 2 * pixels + 1, stride=1, padding=pixels)
    return (1.0 - grown).permute(0, 2, 3, 1)


def depth_loss(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """L_D = |D_pred − D_gt| averaged over masked pixels with valid (positive) ground-truth depth."""
    valid = mask * (target > 0).to(mask.dtype)
    return ((pred - target).abs() * valid).sum() / valid.sum().clamp_min(1.0)


def temporal_loss(offsets: torch.Tensor) -> torch.Tensor:
    """Σ_t ‖Δ_{t+1} − Δ_t‖² over a window of per-frame offsets ``[T, N, C]`` (mean over Gaussians)."""
    if offsets.shape[0] < 2 or offsets.shape[1] == 0:
        return offsets.new_zeros(())
    return (offsets[1:] - offsets[:-1]).square().sum(dim=(0, 2)).mean()


def classifier_loss(prob_render: torch.Tensor, cloth_mask: torch.Tensor, person_mask: torch.Tensor) -> torch.Tensor:
    """Binary cross-entropy of the rendered cloth-probability channel against the 2D cloth mask, on the person.

    ``prob_render`` is the alpha-composited probability ``[C, H, W, 1]``; dividing by the person mask's
    coverage keeps it a per-pixel probability where the person is.
    """
    p = prob_render.clamp(1e-4, 1 - 1e-4)
    bce = -(cloth_mask * p.log() + (1 - cloth_mask) * (1 - p).log())
    return (bce * person_mask).sum() / person_mask.sum().clamp_min(1.0)

"""Temporal stability of a rendered sequence against its ground truth.

:func:`flicker` compares temporal derivatives, in the spirit of the tOF/tLP measures of video
synthesis (Chu et al. 2020), but on colours, with no optical flow: with ``Δx_t = x_t − x_{t−1}``,

    flicker = mean over pairs, pixels and channels of |Δpred_t − Δgt_t|

It is 0 when the prediction changes from frame to frame exactly as the ground truth does, whatever
its per-frame error (a constant colour bias or a fixed blur costs nothing), and grows both with
changes the ground truth does not have (flicker, popping Gaussians) and with motion the prediction
misses (a frozen garment). Per-frame noise of standard deviation σ, independent between frames,
scores ``2σ/√π`` (the mean of |N(0, 2σ²)|). Units are those of the images ([0, 1]; × 255 for
8-bit levels).
"""

from __future__ import annotations

import torch

from monocloth_warp.kernels import checks


def flicker(
    pred: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor | None = None, reduction: str = "mean"
) -> torch.Tensor:
    """Mean absolute difference between the frame-to-frame changes of ``pred`` and of ``gt``.

    Args:
        pred, gt: ``[T, H, W, C]`` float sequences (T ≥ 2), same shape, dtype and device.
        mask: optional ``[T, H, W]`` bool or float; a pair of frames counts the pixels covered in
            either of its two frames (their union), so content that appears or vanishes is measured.
        reduction: ``"mean"`` for one value over all pairs (pixel-weighted), ``"none"`` for the
            ``[T − 1]`` per-pair values (NaN for a pair whose mask is empty).

    Returns:
        A scalar (``"mean"``) or ``[T − 1]`` tensor in the inputs' dtype and device.
    """
    checks.tensor("pred", pred, checks.FLOATS)
    checks.tensor("gt", gt, checks.FLOATS)
    checks.same_dtype("pred", pred, gt=gt)
    checks.same_device("pred", pred, gt=gt)
    shapes = checks.Shapes()
    shapes.check("pred", pred, ("T", "H", "W", "C"))
    shapes.check("gt", gt, ("T", "H", "W", "C"))
    if shapes["T"] < 2:
        raise ValueError(f"pred: expected at least 2 frames to measure change, got shape {list(pred.shape)}")
    if reduction not in ("mean", "none"):
        raise ValueError(f"reduction: expected 'mean' or 'none', got {reduction!r}")
    diff = ((pred[1:] - pred[:-1]) - (gt[1:] - gt[:-1])).abs().mean(dim=-1)  # [T-1, H, W]
    if mask is None:
        weight = torch.ones_like(diff)
    else:
        if not isinstance(mask, torch.Tensor):
            raise TypeError(f"mask: expected a torch.Tensor, got {type(mask).__name__}")
        shapes.check("mask", mask, ("T", "H", "W"))
        checks.same_device("pred", pred, mask=mask)
        m = mask.to(diff.dtype)
        weight = torch.maximum(m[1:], m[:-1])
    total, count = (diff * weight).flatten(1).sum(1), weight.flatten(1).sum(1)
    if reduction == "mean":
        return total.sum() / count.sum()
    return torch.where(count > 0, total / count, torch.full_like(total, float("nan")))

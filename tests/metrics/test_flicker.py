"""Temporal flicker on synthetic sequences whose flicker is known in closed form."""

from __future__ import annotations

import math

import pytest
import torch

from monocloth_warp.metrics import flicker


def _moving_gt(t=6, h=12, w=16, dtype=torch.float64):
    """A smooth colour ramp sliding right one pixel per frame, in [0.3, 0.7] (no clipping below)."""
    x = torch.arange(w, dtype=dtype)
    frames = [0.5 + 0.2 * torch.sin((x - k) / 3.0) for k in range(t)]
    ramp = torch.stack(frames)[:, None, :, None]  # [T, 1, W, 1]
    return ramp.expand(t, h, w, 3) * torch.tensor([1.0, 0.9, 0.8], dtype=dtype)


def test_exact_copies_and_constant_bias_do_not_flicker(device, dtype):
    gt = _moving_gt(dtype=dtype).to(device)
    assert flicker(gt, gt).item() == 0.0
    biased = gt + 0.1  # a per-frame error that does not change over time is not flicker
    assert flicker(biased, gt).abs().item() < 1e-6
    out = flicker(biased, gt, reduction="none")
    assert out.shape == (5,) and out.dtype == dtype and out.device == device


def test_single_frame_pop_and_frozen_prediction(device):
    gt = _moving_gt().to(device)
    pred = gt.clone()
    pred[3] += 0.05  # one frame brighter: pairs (2, 3) and (3, 4) each change by 0.05
    assert math.isclose(flicker(pred, gt).item(), 2 * 0.05 / 5, rel_tol=1e-9)
    per_pair = flicker(pred, gt, reduction="none")
    assert torch.allclose(per_pair, torch.tensor([0, 0, 0.05, 0.05, 0], dtype=torch.float64, device=device))
    frozen = gt[:1].expand_as(gt)  # misses all motion: scores the ground truth's own change
    expected = (gt[1:] - gt[:-1]).abs().mean()
    assert torch.isclose(flicker(frozen, gt), expected)


def test_independent_noise_scores_two_sigma_over_root_pi(gen):
    gt = _moving_gt(t=8, h=64, w=64)
    sigma = 0.02
    pred = gt + sigma * torch.randn(gt.shape, generator=gen, dtype=torch.float64)
    value = flicker(pred, gt).item()
    assert abs(value - 2 * sigma / math.sqrt(math.pi)) < 0.02 * value  # 98k samples: well inside 2 %
    assert flicker(gt + 2 * (pred - gt), gt).item() == pytest.approx(2 * value, rel=1e-9)


def test_mask_counts_the_union_of_each_pair(device):
    gt = torch.zeros(3, 4, 4, 3, dtype=torch.float64, device=device)
    pred = gt.clone()
    pred[1, 0, 0] = 0.3  # a pixel that pops in frame 1 only
    mask = torch.zeros(3, 4, 4, dtype=torch.bool, device=device)
    mask[1, 0, :2] = True  # covered in frame 1 only: both pairs count these 2 pixels
    per_pair = flicker(pred, gt, mask, reduction="none")
    assert torch.allclose(per_pair, torch.tensor([0.15, 0.15], dtype=torch.float64, device=device))
    assert torch.isclose(flicker(pred, gt, mask), torch.tensor(0.15, dtype=torch.float64, device=device))
    assert torch.isnan(flicker(pred, gt, torch.zeros_like(mask), reduction="none")).all()


def test_bad_inputs():
    gt = _moving_gt()
    with pytest.raises(ValueError, match="at least 2 frames"):
        flicker(gt[:1], gt[:1])
    with pytest.raises(ValueError, match="gt: expected shape"):
        flicker(gt, gt[:, :5])
    with pytest.raises(ValueError, match="mask: expected shape"):
        flicker(gt, gt, torch.ones(6, 12, 15))
    with pytest.raises(ValueError, match="reduction"):
        flicker(gt, gt, reduction="sum")

"""The geometry terms' pixel bookkeeping: what counts, what an unknown prior pixel does."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from monocloth_warp.training.losses import depth_loss, normal_loss


def _normals(h=4, w=5, seed=0):
    g = torch.Generator().manual_seed(seed)
    return F.normalize(torch.randn(1, h, w, 3, generator=g), dim=-1)


def test_normal_loss_is_one_minus_cos_over_known_masked_pixels():
    pred, target = _normals(seed=0), _normals(seed=1)
    mask = torch.ones(1, 4, 5, 1)
    mask[0, 0] = 0.0
    expected = (1 - (pred * target).sum(-1))[0, 1:].mean()
    torch.testing.assert_close(normal_loss(3.0 * pred, target, mask), expected)  # pred renormalised


def test_unknown_prior_normals_are_left_out_not_counted_as_misses():
    pred, target = _normals(seed=0), _normals(seed=1)
    mask = torch.ones(1, 4, 5, 1)
    partial = target.clone()
    partial[0, :, :2] = 0.0  # unknown there (zero-length), as the subject format writes it
    known = (1 - (pred * target).sum(-1))[0, :, 2:].mean()
    torch.testing.assert_close(normal_loss(pred, partial, mask), known)
    pred.requires_grad_(True)
    normal_loss(pred, partial, mask).backward()
    assert pred.grad[0, :, :2].abs().max() == 0 and pred.grad[0, :, 2:].abs().max() > 0
    assert normal_loss(pred, torch.zeros_like(target), mask) == 0  # nothing known: nothing to pay


def test_depth_loss_ignores_pixels_without_depth():
    pred = torch.full((1, 2, 2, 1), 2.0)
    target = torch.tensor([[[[1.5], [0.0]], [[2.5], [3.0]]]])
    mask = torch.tensor([[[[1.0], [1.0]], [[1.0], [0.0]]]])
    torch.testing.assert_close(depth_loss(pred, target, mask), torch.tensor(0.5))

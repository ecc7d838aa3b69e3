"""PSNR and SSIM against scikit-image and hand-computed values; silhouette IoU; compositing; bad inputs."""

from __future__ import annotations

import math

import pytest
import pytorch_msssim
import torch
from skimage.metrics import peak_signal_noise_ratio, structural_similarity

from monocloth_warp.metrics import PSNR_CAP_DB, on_background, psnr, silhouette_iou, ssim


def _pair(gen, b=2, h=24, w=30, noise=0.1, dtype=torch.float64):
    target = torch.rand(b, h, w, 3, generator=gen, dtype=dtype)
    pred = (target + noise * torch.randn(b, h, w, 3, generator=gen, dtype=dtype)).clamp(0, 1)
    return pred, target


def test_psnr_matches_skimage_in_both_layouts(device, dtype, gen):
    pred, target = _pair(gen, dtype=dtype)
    ref = torch.tensor([peak_signal_noise_ratio(t.double().numpy(), p.double().numpy(), data_range=1.0)
                        for p, t in zip(pred, target, strict=True)])  # fmt: skip
    pred, target = pred.to(device), target.to(device)
    ours = psnr(pred, target)
    assert ours.shape == (2,) and ours.dtype == dtype and ours.device == device
    tol = 1e-9 if dtype == torch.float64 else 1e-4
    assert torch.allclose(ours.cpu().double(), ref, atol=tol)
    first = psnr(pred.permute(0, 3, 1, 2), target.permute(0, 3, 1, 2))
    assert torch.allclose(first, ours)
    assert torch.allclose(psnr(pred[0], target[0]), ours[:1])  # a single [H, W, 3] image


def test_psnr_by_hand_and_masked(device):
    target = torch.zeros(1, 4, 4, 3, dtype=torch.float64, device=device)
    pred = target.clone()
    pred[0, :2] = 0.1  # error 0.1 on the top half only
    assert torch.isclose(psnr(pred, target)[0], torch.tensor(10 * math.log10(1 / 0.005), dtype=torch.float64))
    mask = torch.zeros(4, 4, dtype=torch.bool, device=device)
    mask[:2] = True  # exactly the wrong pixels: MSE 0.01 → 20 dB
    assert torch.isclose(psnr(pred, target, mask)[0], torch.tensor(20.0, dtype=torch.float64))
    assert psnr(pred, target, ~mask)[0] == PSNR_CAP_DB  # only correct pixels
    soft = torch.full((1, 1, 4, 4), 0.5, dtype=torch.float64, device=device)  # [B, 1, H, W] weights
    assert torch.isclose(psnr(pred, target, soft), psnr(pred, target)).all()
    empty = torch.zeros(1, 4, 4, dtype=torch.bool, device=device)
    assert torch.isnan(psnr(pred, target, empty)).all()


def test_ssim_matches_skimage(device, dtype, gen):
    pred, target = _pair(gen, dtype=dtype)
    ref = torch.tensor([
        structural_similarity(t.double().numpy(), p.double().numpy(), gaussian_weights=True, sigma=1.5,
                              use_sample_covariance=False, data_range=1.0, channel_axis=-1)
        for p, t in zip(pred, target, strict=True)
    ])  # fmt: skip
    ours = ssim(pred.to(device), target.to(device))
    assert ours.shape == (2,) and ours.device == device
    assert torch.allclose(ours.cpu().double(), ref, atol=1e-6)
    assert torch.allclose(ssim(target, target), torch.ones(2, dtype=dtype))
    assert (ours < 0.99).all()


def test_ssim_is_differentiable(gen):
    pred, target = _pair(gen, b=1, h=16, w=16)
    pred.requires_grad_(True)
    (1 - ssim(pred, target)).sum().backward()
    assert pred.grad is not None and torch.isfinite(pred.grad).all() and pred.grad.abs().sum() > 0


@pytest.mark.parametrize(
    "boxes",
    [
        [(20, 30, 14, 25)],  # rows, cols [start, stop) of the one image's differing patch
        [(0, 1, 0, 1)],  # one corner pixel
        [(47, 48, 38, 40)],  # the opposite corner
        [(5, 9, 0, 40), (30, 44, 31, 33)],  # two images, two patches: their union box
        [(3, 45, 2, 38)],  # almost everything: no crop
        [],  # identical images
    ],
)
def test_ssim_over_the_differing_crop_is_the_whole_images(boxes):
    # On the CPU ssim() filters only the crop that holds every window touching a differing pixel; value and
    # gradient must be those of the whole images (float64: to rounding).
    gen = torch.Generator().manual_seed(3)
    target = torch.rand(max(1, len(boxes)), 3, 48, 40, generator=gen, dtype=torch.float64)
    pred = target.clone()
    for b, (r0, r1, c0, c1) in enumerate(boxes):
        pred[b, :, r0:r1, c0:c1] = torch.rand(3, r1 - r0, c1 - c0, generator=gen, dtype=torch.float64)
    cotangent = torch.rand(pred.shape[0], generator=gen, dtype=torch.float64)
    grads = []
    for fn in (ssim, lambda p, t: pytorch_msssim.ssim(p, t, data_range=1.0, size_average=False)):
        x = pred.clone().requires_grad_(True)
        value = fn(x, target)
        (value * cotangent).sum().backward()
        grads.append((value.detach(), x.grad))
    (ours, ours_grad), (whole, whole_grad) = grads
    torch.testing.assert_close(ours, whole, rtol=0, atol=1e-12)
    torch.testing.assert_close(ours_grad, whole_grad, rtol=0, atol=1e-12)
    if not boxes:
        assert (ours == 1).all() and ours_grad.abs().max() < 1e-12


def test_ssim_crop_keeps_nan():
    pred, target = torch.rand(1, 3, 32, 32), torch.rand(1, 3, 32, 32)
    pred = target.clone()
    pred[0, 1, 30, 2] = float("nan")
    assert torch.isnan(ssim(pred, target)).all()


def test_silhouette_iou_by_hand(device):
    mask = torch.zeros(2, 4, 6, dtype=torch.bool, device=device)
    mask[:, 1:3, 1:4] = True  # 6 pixels
    alpha = torch.zeros(2, 4, 6, 1, device=device)
    alpha[0, 1:3, 1:4] = 0.9  # exact
    alpha[1, 1:3, 2:6] = 0.7  # 8 pixels, 4 of them on the mask: IoU 4 / 10
    alpha[1, 0, 0] = 0.5  # at the threshold: not covered
    iou = silhouette_iou(alpha, mask)
    assert iou.shape == (2,) and iou.device == device
    assert torch.allclose(iou.cpu(), torch.tensor([1.0, 0.4]))
    assert torch.allclose(silhouette_iou(alpha[..., 0], mask.float()), iou)  # [B, H, W] alpha, float mask
    assert torch.allclose(silhouette_iou(alpha[1, ..., 0], mask[1]), iou[1:])  # one [H, W] image
    assert silhouette_iou(alpha, mask, threshold=0.8)[1] == 0.0  # nothing of frame 1 above 0.8
    empty = torch.zeros(1, 4, 6, device=device)
    assert silhouette_iou(empty, empty.bool())[0] == 1.0  # both empty: nothing wrong


def test_silhouette_iou_bad_inputs():
    with pytest.raises(ValueError, match="threshold"):
        silhouette_iou(torch.rand(1, 4, 4), torch.ones(1, 4, 4, dtype=torch.bool), threshold=1.0)
    with pytest.raises(ValueError, match=r"alpha: expected \[B, H, W\]"):
        silhouette_iou(torch.rand(1, 4, 4, 3), torch.ones(1, 4, 4, dtype=torch.bool))
    with pytest.raises(ValueError, match=r"mask: expected \[1, 4, 4\]"):
        silhouette_iou(torch.rand(1, 4, 4), torch.ones(1, 4, 5, dtype=torch.bool))
    with pytest.raises(TypeError, match="alpha: expected dtype"):
        silhouette_iou(torch.ones(1, 4, 4, dtype=torch.uint8), torch.ones(1, 4, 4, dtype=torch.bool))


def test_on_background(device):
    image = torch.full((2, 3, 4, 3), 0.2, device=device)
    mask = torch.zeros(2, 3, 4, dtype=torch.bool, device=device)
    mask[:, 1] = True
    out = on_background(image, mask)
    assert torch.equal(out[:, 1], image[:, 1]) and (out[:, 0] == 1.0).all() and (out[:, 2] == 1.0).all()
    half = on_background(image, torch.full((2, 3, 4), 0.5, device=device), background=0.0)
    assert torch.allclose(half, torch.full_like(image, 0.1))


def test_bad_inputs():
    a = torch.rand(1, 16, 16, 3)
    with pytest.raises(ValueError, match="same shape"):
        psnr(a, torch.rand(1, 16, 15, 3))
    with pytest.raises(ValueError, match="3 colour channels"):
        psnr(torch.rand(1, 16, 16, 4), torch.rand(1, 16, 16, 4))
    with pytest.raises(TypeError, match="pred: expected dtype"):
        psnr((a * 255).to(torch.uint8), a)
    with pytest.raises(TypeError, match="target: expected dtype float32"):
        psnr(a, a.double())
    with pytest.raises(ValueError, match=r"mask: expected \[1, 16, 16\]"):
        psnr(a, a, torch.ones(8, 8))
    with pytest.raises(ValueError, match="at least 11"):
        ssim(torch.rand(1, 8, 8, 3), torch.rand(1, 8, 8, 3))
    with pytest.raises(ValueError, match="mask: expected shape"):
        on_background(a, torch.ones(1, 16, 16, 1))

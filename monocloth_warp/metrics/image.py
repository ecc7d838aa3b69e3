"""Image metrics: PSNR (optionally masked), SSIM (pytorch-msssim), silhouette IoU and white-background
compositing; and the two image terms that both the fit's objective and the evaluation's test-time
pose fit minimise, :func:`rgb_loss` (L1, 1 − SSIM) and :func:`silhouette_loss`.

Images are float tensors in [0, 1], ``[B, 3, H, W]`` or ``[B, H, W, 3]`` (channels-last is detected
when dimension 1 is not 3 and the last one is), or a single ``[3, H, W]`` / ``[H, W, 3]`` image,
on any device. Metrics return one value per image, ``[B]``, in the images' dtype and device.

The evaluation protocol of the paper (and of the avatar papers it compares with) composites the
ground truth on a white canvas with its mask before comparing; :func:`on_background` does that.
"""

from __future__ import annotations

import torch
from pytorch_msssim import ssim as _ssim

from monocloth_warp.kernels import checks

PSNR_CAP_DB = 120.0  # PSNR of identical images (MSE clamped to 1e-12), so averages stay finite
SSIM_WINDOW = 11  # Gaussian window of SSIM (σ = 1.5), as in Wang et al. 2004 and every 3DGS paper


def channels_first(name: str, img: torch.Tensor) -> torch.Tensor:
    """``img`` as ``[B, 3, H, W]``: adds a batch dimension to a single image, moves channels-last."""
    checks.tensor(name, img, checks.FLOATS)
    if img.dim() == 3:
        img = img[None]
    if img.dim() != 4:
        raise ValueError(f"{name}: expected [B, 3, H, W] or [B, H, W, 3], got shape {list(img.shape)}")
    if img.shape[1] != 3 and img.shape[-1] == 3:
        img = img.permute(0, 3, 1, 2)
    if img.shape[1] != 3:
        raise ValueError(f"{name}: expected 3 colour channels ([B, 3, H, W] or [B, H, W, 3]), got {list(img.shape)}")
    return img


def _pair(pred: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    pred, target = channels_first("pred", pred), channels_first("target", target)
    if pred.shape != target.shape:
        raise ValueError(f"pred, target: expected the same shape, got {list(pred.shape)} and {list(target.shape)}")
    checks.same_dtype("pred", pred, target=target)
    checks.same_device("pred", pred, target=target)
    return pred, target


def _masks(mask: torch.Tensor, batch: int, height: int, width: int, device: torch.device) -> torch.Tensor:
    """``mask`` ([B, H, W], [H, W] or [B, 1, H, W], bool or float) as a float ``[B, H, W]``."""
    if not isinstance(mask, torch.Tensor):
        raise TypeError(f"mask: expected a torch.Tensor, got {type(mask).__name__}")
    if mask.device != device:
        raise ValueError(f"mask: expected a tensor on {device} like pred, got one on {mask.device}")
    m = mask[:, 0] if mask.dim() == 4 and mask.shape[1] == 1 else mask
    if m.dim() == 2:
        m = m[None].expand(batch, -1, -1)
    if tuple(m.shape) != (batch, height, width):
        raise ValueError(f"mask: expected [{batch}, {height}, {width}] or [{height}, {width}], got {list(mask.shape)}")
    return m


def psnr(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """Peak signal-to-noise ratio in dB of images in [0, 1], ``[B]``.

    Args:
        pred, target: images (see the module docstring), same shape, dtype and device.
        mask: optional ``[B, H, W]`` or ``[H, W]`` weights (bool or float in [0, 1]); the mean squared
            error is then the weighted mean over the masked pixels (all channels).

    Returns:
        ``[B]`` PSNR; identical images give :data:`PSNR_CAP_DB`; an image whose mask is empty gives NaN.
    """
    pred, target = _pair(pred, target)
    err = (pred - target).square().mean(dim=1)  # [B, H, W]
    if mask is None:
        mse = err.flatten(1).mean(1)
    else:
        m = _masks(mask, *err.shape, err.device).to(err.dtype)
        count = m.flatten(1).sum(1)
        mse = (err * m).flatten(1).sum(1) / count
        mse = torch.where(count > 0, mse, torch.full_like(mse, float("nan")))
    return -10.0 * torch.log10(mse.clamp_min(1e-12))


def ssim(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Structural similarity of images in [0, 1], ``[B]`` (1 for identical images).

    Gaussian window of 11 pixels, σ = 1.5, K = (0.01, 0.03), over the valid region (no padding), mean
    over channels — the same as ``skimage.metrics.structural_similarity(gaussian_weights=True,
    sigma=1.5, use_sample_covariance=False, data_range=1)``. Differentiable; images must be at least
    11×11 pixels.
    """
    pred, target = _pair(pred, target)
    if min(pred.shape[-2:]) < SSIM_WINDOW:
        raise ValueError(
            f"pred: SSIM needs images of at least {SSIM_WINDOW}×{SSIM_WINDOW} pixels, got {list(pred.shape[-2:])}"
        )
    if pred.device.type != "cpu":  # finding the box would read the device back: the convolutions are cheap there
        return _ssim(pred, target, data_range=1.0, size_average=False)
    pred, target, share = _differing_windows(pred, target)
    value = _ssim(pred, target, data_range=1.0, size_average=False)
    return value if share == 1.0 else 1.0 - share * (1.0 - value)


def _differing_windows(pred: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, float]:
    """The crop of ``pred, target [B, 3, H, W]`` that holds every SSIM window with a pixel where they
    differ, and the share of all windows it holds.

    A window over identical pixels scores exactly 1, in floating point too (its two means, variances
    and the covariance are the same numbers), and its gradient is 0 (1 is SSIM's maximum), so the mean
    over the whole image is ``1 − share · (1 − mean over the crop)``, value and gradient: a fit's
    frame differs from its target only where the person and the splats are (a third of the image or
    less), and the Gaussian filters cost their pixel count.
    """
    height, width = pred.shape[-2:]
    differs = (pred != target).any(1).any(0)  # [H, W]; NaN differs
    rows, cols = differs.any(1).nonzero()[:, 0], differs.any(0).nonzero()[:, 0]
    if rows.numel() == 0:  # identical: any one window scores 1
        r0 = r1 = c0 = c1 = 0
    else:
        r0, r1, c0, c1 = int(rows[0]), int(rows[-1]), int(cols[0]), int(cols[-1])
    reach = SSIM_WINDOW - 1  # windows start up to this many pixels before a differing pixel
    top, bottom = max(0, min(r0 - reach, height - SSIM_WINDOW)), min(height, max(r1 + SSIM_WINDOW, SSIM_WINDOW))
    left, right = max(0, min(c0 - reach, width - SSIM_WINDOW)), min(width, max(c1 + SSIM_WINDOW, SSIM_WINDOW))
    share = ((bottom - top - reach) * (right - left - reach)) / ((height - reach) * (width - reach))
    if share == 1.0:
        return pred, target, share
    return pred[..., top:bottom, left:right], target[..., top:bottom, left:right], share


def rgb_loss(pred: torch.Tensor, target: torch.Tensor, ssim_weight: float) -> tuple[torch.Tensor, torch.Tensor]:
    """``(L1, 1 − SSIM)`` between ``[C, H, W, 3]`` images in [0, 1]."""
    l1 = (pred - target).abs().mean()
    dssim = 1.0 - ssim(pred, target).mean() if ssim_weight > 0 else pred.new_zeros(())
    return l1, dssim


def silhouette_loss(alpha: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """L_S = ‖S_pred − S_gt‖² averaged over pixels."""
    return (alpha - mask).square().mean()


def silhouette_iou(alpha: torch.Tensor, mask: torch.Tensor, threshold: float = 0.5) -> torch.Tensor:
    """Intersection over union of a rendered silhouette and a ground-truth mask, ``[B]``.

    The protocol's PSNR composites the prediction with the ground-truth mask, so whatever the avatar
    draws outside the person (a translucent skirt wider than the real one, specks) never counts there;
    this does: pixels where ``alpha > threshold`` against the mask's pixels.

    Args:
        alpha: ``[B, H, W]``, ``[B, H, W, 1]`` or ``[H, W]`` rendered opacity in [0, 1] (float).
        mask: the ground truth, the same ``[B, H, W]`` or ``[H, W]`` (bool, or float thresholded at 0.5),
            on ``alpha``'s device.
        threshold: the opacity at which a pixel counts as covered, in (0, 1).

    Returns:
        ``[B]`` float IoU in [0, 1] in ``alpha``'s dtype; 1 where both silhouettes are empty.
    """
    checks.tensor("alpha", alpha, checks.FLOATS)
    if not 0.0 < threshold < 1.0:
        raise ValueError(f"threshold: expected a value in (0, 1), got {threshold}")
    a = alpha[..., 0] if alpha.dim() == 4 and alpha.shape[-1] == 1 else alpha
    if a.dim() == 2:
        a = a[None]
    if a.dim() != 3:
        raise ValueError(f"alpha: expected [B, H, W], [B, H, W, 1] or [H, W], got shape {list(alpha.shape)}")
    m = _masks(mask, *a.shape, a.device)
    covered, person = a > threshold, (m > 0.5) if m.is_floating_point() else m.bool()
    inter = (covered & person).flatten(1).sum(1).to(a.dtype)
    union = (covered | person).flatten(1).sum(1).to(a.dtype)
    return torch.where(union > 0, inter / union.clamp_min(1), torch.ones_like(inter))


def on_background(image: torch.Tensor, mask: torch.Tensor, background: float = 1.0) -> torch.Tensor:
    """Composite ``image`` over a uniform background: ``mask · image + (1 − mask) · background``.

    Args:
        image: ``[..., H, W, 3]`` float in [0, 1] (channels-last, as frames are stored).
        mask: ``[..., H, W]`` bool or float alpha in [0, 1], same leading dimensions and device.
        background: grey level of the canvas; 1.0 is the white canvas of the evaluation protocol.

    Returns:
        ``[..., H, W, 3]`` in ``image``'s dtype and device.
    """
    checks.tensor("image", image, checks.FLOATS)
    if image.dim() < 3 or image.shape[-1] != 3:
        raise ValueError(f"image: expected [..., H, W, 3], got shape {list(image.shape)}")
    if not isinstance(mask, torch.Tensor) or tuple(mask.shape) != tuple(image.shape[:-1]):
        got = list(mask.shape) if isinstance(mask, torch.Tensor) else type(mask).__name__
        raise ValueError(f"mask: expected shape {list(image.shape[:-1])} (image without channels), got {got}")
    checks.same_device("image", image, mask=mask)
    alpha = mask.to(image.dtype)[..., None]
    return alpha * image + (1.0 - alpha) * background

"""Evaluation metrics: image quality, perceptual distance, geometry and temporal stability.

* image — :func:`psnr` (optionally masked), :func:`ssim` (pytorch-msssim), :func:`silhouette_iou`,
  :func:`on_background` (white-canvas compositing of the evaluation protocol); :func:`rgb_loss` and
  :func:`silhouette_loss`, the image terms that the fit and the evaluation's test-time pose fit minimise
* lpips — :class:`LPIPS` and :func:`load_lpips`, from local weight files only (``(None, reason)`` otherwise)
* geometry — :func:`chamfer_distance`, :func:`nearest_distances` (scipy KD-tree),
  :func:`points_inside` and :func:`inside_fraction` (Warp mesh winding number, CPU or CUDA)
* temporal — :func:`flicker` (difference of temporal derivatives of prediction and ground truth)
"""

from .geometry import chamfer_distance, inside_fraction, nearest_distances, points_inside
from .image import PSNR_CAP_DB, on_background, psnr, rgb_loss, silhouette_iou, silhouette_loss, ssim
from .lpips import LPIPS, LPIPSWeights, find_lpips_weights, load_lpips
from .temporal import flicker

__all__ = [
    "LPIPS",
    "PSNR_CAP_DB",
    "LPIPSWeights",
    "chamfer_distance",
    "find_lpips_weights",
    "flicker",
    "inside_fraction",
    "load_lpips",
    "nearest_distances",
    "on_background",
    "points_inside",
    "psnr",
    "rgb_loss",
    "silhouette_iou",
    "silhouette_loss",
    "ssim",
]

"""Dense optical flow between consecutive video frames: the motion signal every real video carries.

:func:`video_flow` estimates forward flow for pairs of frames with OpenCV's DIS optical flow (Kroeger
et al. 2016, "Fast Optical Flow using Dense Inverse Search"), on the frames' grey levels, and keeps
only pixels where it can be trusted: on the person in both frames (masks), and where the backward
flow brings the pixel back to within ``tolerance`` pixels of where it started (a forward–backward
check, which drops occluded and disoccluded pixels — an arm passing in front of a skirt). A fit
compares it with the screen-space motion of its Gaussians (``LossConfig.flow``); no ground truth is read.

Conventions: flow ``[P, H, W, 2]`` in pixels, ``(dx, dy)`` with x right and y down (OpenCV), from the
first frame of a pair to the second; pixel centres at +0.5 as elsewhere in the project.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch


def _grey(image: torch.Tensor) -> np.ndarray:
    """``[H, W, 3]`` uint8 RGB → ``[H, W]`` uint8 grey (OpenCV's weights)."""
    return cv2.cvtColor(np.ascontiguousarray(image.cpu().numpy()), cv2.COLOR_RGB2GRAY)


def video_flow(
    images: torch.Tensor,
    masks: torch.Tensor,
    pairs: torch.Tensor,
    *,
    tolerance: float = 1.0,
    preset: str = "medium",
) -> tuple[torch.Tensor, torch.Tensor]:
    """Forward flow of frame pairs and where it is reliable.

    Args:
        images: ``[F, H, W, 3]`` uint8 RGB frames.
        masks: ``[F, H, W]`` person masks (any dtype; > 0.5 is the person).
        pairs: ``[P, 2]`` int64 frame indices ``(a, b)``: flow from ``a`` to ``b``.
        tolerance: largest forward–backward disagreement (pixels) of a kept pixel.
        preset: DIS preset, ``ultrafast``, ``fast`` or ``medium``.

    Returns:
        ``flow [P, H, W, 2]`` float32 pixels and ``valid [P, H, W]`` bool, on the CPU.
    """
    presets = {
        "ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST,
        "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
        "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM,
    }
    if preset not in presets:
        raise ValueError(f"preset: expected one of {tuple(presets)}, got {preset!r}")
    if images.dim() != 4 or images.shape[-1] != 3 or images.dtype != torch.uint8:
        raise ValueError(f"images: expected uint8 [F, H, W, 3], got {images.dtype} {list(images.shape)}")
    if masks.shape != images.shape[:3]:
        raise ValueError(f"masks: expected shape {list(images.shape[:3])}, got {list(masks.shape)}")
    if pairs.dim() != 2 or pairs.shape[1] != 2:
        raise ValueError(f"pairs: expected shape [P, 2], got {list(pairs.shape)}")
    if pairs.numel() and (int(pairs.min()) < 0 or int(pairs.max()) >= images.shape[0]):
        raise ValueError(f"pairs: expected frame indices in [0, {images.shape[0]})")
    if not tolerance > 0:
        raise ValueError(f"tolerance: expected a positive number of pixels, got {tolerance}")
    height, width = images.shape[1:3]
    dis = cv2.DISOpticalFlow_create(presets[preset])
    grid = np.stack(np.meshgrid(np.arange(width, dtype=np.float32), np.arange(height, dtype=np.float32)), -1)
    flows = np.zeros((pairs.shape[0], height, width, 2), np.float32)
    valid = np.zeros((pairs.shape[0], height, width), bool)
    person = (masks > 0.5).cpu().numpy()
    for p, (a, b) in enumerate(pairs.tolist()):
        first, second = _grey(images[a]), _grey(images[b])
        forward = dis.calc(first, second, None)
        backward = dis.calc(second, first, None)
        target = grid + forward
        # The backward flow where each pixel lands, and whether the landing point is on the person.
        back = cv2.remap(backward, target[..., 0], target[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        landed = cv2.remap(person[b].astype(np.float32), target[..., 0], target[..., 1], cv2.INTER_LINEAR) > 0.5
        consistent = np.linalg.norm(forward + back, axis=-1) < tolerance
        flows[p] = forward
        valid[p] = person[a] & landed & consistent
    return torch.from_numpy(flows), torch.from_numpy(valid)


__all__ = ["video_flow"]

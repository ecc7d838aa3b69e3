"""Resizing views (e.g. loading full-HD datasets at half resolution), with intrinsics to match.

With pixel centres at +0.5, continuous image coordinates scale exactly with the image, so K's first
two rows scale by the size ratio. Colours are area-averaged; masks are area-averaged and thresholded
at one half; labels, depth and normals take the nearest source sample (averaging them across an
edge would invent labels, depths floating between surfaces, or non-unit normals).
"""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import torch

from .subject import Subject, Views


def _each(t: torch.Tensor, size: tuple[int, int], interpolation: int) -> torch.Tensor:
    return torch.from_numpy(np.stack([cv2.resize(x, size, interpolation=interpolation) for x in t.numpy()]))


def resize_views(views: Views, width: int, height: int) -> Views:
    """The same views at ``width`` × ``height`` (see the module docstring for how each channel is resampled)."""
    if width <= 0 or height <= 0:
        raise ValueError(f"width, height: expected positive sizes, got {width}×{height}")
    if (width, height) == (views.width, views.height):
        return views
    size = (width, height)
    nearest = cv2.INTER_NEAREST_EXACT
    scale = torch.tensor([width / views.width, height / views.height, 1.0], dtype=torch.float64)
    masks = _each(views.masks.to(torch.float32), size, cv2.INTER_AREA) >= 0.5
    normals = None
    if views.normals is not None:
        normals = _each(views.normals, size, nearest)
    return replace(
        views,
        images=_each(views.images, size, cv2.INTER_AREA),
        masks=masks,
        Ks=views.Ks * scale[None, :, None],
        labels=None if views.labels is None else _each(views.labels, size, nearest),
        normals=normals,
        depths=None if views.depths is None else _each(views.depths, size, nearest),
    )


def downscale_subject(subject: Subject, factor: float) -> Subject:
    """``subject`` with every view (frames and novel views) shrunk by ``factor`` (> 1 shrinks), rounding sizes down."""
    if factor <= 0:
        raise ValueError(f"downscale: expected a positive factor, got {factor}")
    w, h = int(subject.frames.width / factor), int(subject.frames.height / factor)
    novel = subject.novel_views
    return replace(
        subject,
        frames=resize_views(subject.frames, w, h),
        novel_views=None if novel is None else resize_views(novel, w, h),
        metadata={**subject.metadata, "downscale": factor},
    )

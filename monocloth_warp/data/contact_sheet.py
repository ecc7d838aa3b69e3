"""A contact sheet of a subject: RGB, mask, cloth labels, normals and depth of a few frames, plus
novel views, tiled into one image (numpy + OpenCV)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
import torch

from .files import write_png
from .subject import Subject, Views

# Label colours (RGB) of the default label map; other values cycle through a fixed palette.
LABEL_COLORS = np.array(
    [
        (0, 0, 0),  # background
        (230, 190, 160),  # body
        (60, 120, 220),  # upper garment
        (60, 180, 90),  # lower garment
        (220, 60, 160),  # full garment
        (120, 70, 30),  # hair
        (240, 200, 40),  # shoes
        (40, 200, 200),
        (200, 100, 40),
        (150, 150, 150),
    ],
    np.uint8,
)
_COLUMNS = ("rgb", "mask", "labels", "normals", "depth")


def colorize_labels(labels: np.ndarray) -> np.ndarray:
    """[H, W] uint8 labels → [H, W, 3] uint8 RGB with :data:`LABEL_COLORS`."""
    return LABEL_COLORS[labels.astype(np.int64) % len(LABEL_COLORS)]


def colorize_normals(normals: np.ndarray) -> np.ndarray:
    """[H, W, 3] camera-frame unit normals → RGB ``(n + 1) / 2``, background (zero) black."""
    rgb = ((normals + 1.0) * 127.5).clip(0, 255).astype(np.uint8)
    rgb[~np.any(normals != 0, axis=-1)] = 0
    return rgb


def colorize_depth(depth: np.ndarray) -> np.ndarray:
    """[H, W] depth (0 = none) → RGB, near = warm, normalised over the valid pixels."""
    valid = depth > 0
    if not valid.any():
        return np.zeros((*depth.shape, 3), np.uint8)
    lo, hi = float(depth[valid].min()), float(depth[valid].max())
    t = np.where(valid, 1.0 - (depth - lo) / max(hi - lo, 1e-6), 0.0)
    rgb = cv2.applyColorMap((t * 255).astype(np.uint8), cv2.COLORMAP_TURBO)[:, :, ::-1]
    rgb[~valid] = 0
    return np.ascontiguousarray(rgb)


def _tiles(views: Views, i: int) -> list[np.ndarray]:
    h, w = views.height, views.width
    blank = np.full((h, w, 3), 40, np.uint8)
    out = [views.images[i].numpy(), np.repeat(views.masks[i].numpy()[:, :, None] * np.uint8(255), 3, axis=2)]
    out.append(blank if views.labels is None else colorize_labels(views.labels[i].numpy()))
    out.append(blank if views.normals is None else colorize_normals(views.normals[i].numpy()))
    out.append(blank if views.depths is None else colorize_depth(views.depths[i].numpy()))
    return out


def _caption(tile: np.ndarray, text: str) -> np.ndarray:
    tile = tile.copy()
    scale = max(0.3, tile.shape[0] / 600)
    cv2.putText(
        tile, text, (4, int(14 * scale / 0.4)), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), 1, cv2.LINE_AA
    )
    return tile


def contact_sheet(
    subject: Subject,
    frames: Sequence[int] | None = None,
    novel: int = 4,
    path: str | Path | None = None,
) -> np.ndarray:
    """Tile ``frames`` (default: four spread over the video) as rows of RGB | mask | labels | normals |
    depth, then up to ``novel`` novel views of the first test frame that has them (RGB row, then the
    same five columns for the first one). Returns [H, W, 3] uint8 RGB; writes a PNG to ``path``."""
    n = len(subject)
    frames = list(frames) if frames is not None else sorted({round(k * (n - 1) / 3) for k in range(4)})
    rows = []
    for i in frames:
        tiles = _tiles(subject.frames, i)
        rows.append(
            [
                _caption(tiles[0], f"frame {subject.frame_names[i]}"),
                *[_caption(t, c) for t, c in zip(tiles[1:], _COLUMNS[1:], strict=True)],
            ]
        )
    nv = subject.novel_views
    if nv is not None and len(nv) and novel > 0:
        first = int(nv.frame_index[0])
        picks = torch.nonzero(nv.frame_index == first).reshape(-1)[:novel].tolist()
        tiles = _tiles(nv, picks[0])
        rows.append(
            [
                _caption(tiles[0], f"novel {nv.names[picks[0]]}"),
                *[_caption(t, c) for t, c in zip(tiles[1:], _COLUMNS[1:], strict=True)],
            ]
        )
        others = [_caption(nv.images[j].numpy(), nv.names[j]) for j in picks[1:]]
        if others:
            blank = np.full_like(others[0], 40)
            rows.append((others + [blank] * len(_COLUMNS))[: len(_COLUMNS)])
    sheet = np.concatenate([np.concatenate(r, axis=1) for r in rows], axis=0)
    if path is not None:
        write_png(path, sheet)
    return sheet

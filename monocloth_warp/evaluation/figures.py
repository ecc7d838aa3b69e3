"""Figures of a fit: a GT | ours | error (| as rendered) contact sheet and loss / PSNR training curves
(OpenCV).

Both return ``[H, W, 3]`` uint8 RGB images and, given ``path``, write them as PNG atomically.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
import torch

from monocloth_warp.data.files import write_png
from monocloth_warp.export.video import Frame, to_uint8_frame
from monocloth_warp.metrics import psnr

from .plot import Series, line_plot

COLORBAR_HEIGHT = 32  # pixels of the strip under the sheet that holds the error colour bar
_COLUMNS = ("ground truth", "ours", "|error|", "as rendered")
_FONT = cv2.FONT_HERSHEY_SIMPLEX


def _stack(name: str, frames: Sequence[Frame] | np.ndarray | torch.Tensor) -> np.ndarray:
    out = np.stack([to_uint8_frame(f, i) for i, f in enumerate(frames)]) if len(frames) else None
    if out is None:
        raise ValueError(f"{name}: expected at least one [H, W, 3] frame, got none")
    return out


def colorize_error(err: np.ndarray, vmax: float) -> np.ndarray:
    """``[H, W]`` errors in [0, 1] units → ``[H, W, 3]`` uint8 heat map (inferno: black → yellow),
    saturating at ``vmax``."""
    level = np.round(np.clip(err / vmax, 0.0, 1.0) * 255).astype(np.uint8)
    return np.ascontiguousarray(cv2.applyColorMap(level, cv2.COLORMAP_INFERNO)[:, :, ::-1])


_MIN_CAPTION_SCALE = 0.25  # below this Hershey glyphs are no longer legible


def _caption_style(height: int, width: int, text: str) -> tuple[float, int] | None:
    """Font scale and stroke for a caption of a ``height`` × ``width`` tile: sized to the height, and
    shrunk so that the whole text, outline included, fits the width (a 540-pixel-wide portrait tile);
    None when it would have to be too small to read."""
    if width <= 8:
        return None
    scale = max(0.3, height / 640)
    while scale >= _MIN_CAPTION_SCALE:
        thickness = max(1, round(scale))
        (w, _), _ = cv2.getTextSize(text, _FONT, scale, thickness)
        if w + 8 <= width:
            return scale, thickness
        scale *= 0.95 * (width - 8) / w  # the stroke's share of the width does not shrink with it
    return None


def _caption(tile: np.ndarray, text: str) -> None:
    """White text with a dark outline in the tile's top-left corner, sized to the tile (none on a tile
    too small for it).

    The outline is the text itself drawn at the eight one-pixel shifts: OpenCV's glyph advance grows
    with the stroke, so a thicker copy underneath would drift out of step along the line.
    """
    style = _caption_style(tile.shape[0], tile.shape[1], text)
    if style is None:
        return
    scale, thickness = style
    (_, h), _ = cv2.getTextSize(text, _FONT, scale, thickness)
    x, y = 3, h + 3
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            if dx or dy:
                cv2.putText(tile, text, (x + dx, y + dy), _FONT, scale, (0, 0, 0), thickness, cv2.LINE_AA)
    cv2.putText(tile, text, (x, y), _FONT, scale, (255, 255, 255), thickness, cv2.LINE_AA)


def _colorbar(width: int, tile_w: int, vmax: float) -> np.ndarray:
    """The strip under the sheet, its colour bar under the error column (the third)."""
    strip = np.full((COLORBAR_HEIGHT, width, 3), 255, np.uint8)
    ramp = np.repeat(np.linspace(0, 255, tile_w - 16).round().astype(np.uint8)[None], 10, axis=0)
    bar = cv2.applyColorMap(ramp, cv2.COLORMAP_INFERNO)[:, :, ::-1]
    x0 = 2 * tile_w + 8
    strip[4:14, x0 : x0 + bar.shape[1]] = bar
    scale = 0.35
    for text, x, align in (("0", x0, 0.0), (f"{vmax:.3g}", x0 + bar.shape[1], 1.0)):
        (w, _), _ = cv2.getTextSize(text, _FONT, scale, 1)
        cv2.putText(strip, text, (int(x - align * w), 27), _FONT, scale, (30, 30, 30), 1, cv2.LINE_AA)
    note = "|pred - gt|, mean over RGB"
    (w, _), _ = cv2.getTextSize(note, _FONT, scale, 1)
    cv2.putText(strip, note, (max(2, x0 - w - 10), 14), _FONT, scale, (30, 30, 30), 1, cv2.LINE_AA)
    return strip


def comparison_sheet(
    gt: Sequence[Frame] | np.ndarray | torch.Tensor,
    pred: Sequence[Frame] | np.ndarray | torch.Tensor,
    *,
    labels: Sequence[str] | None = None,
    vmax: float | None = None,
    rendered: Sequence[Frame] | np.ndarray | torch.Tensor | None = None,
    path: str | Path | None = None,
) -> np.ndarray:
    """One row per frame: ground truth | ours | colour-mapped absolute error (| as rendered), and a
    colour bar.

    Args:
        gt, pred: ``T`` frames ``[H, W, 3]`` each (uint8 or float in [0, 1]; arrays, tensors on any
            device, or a ``[T, H, W, 3]`` stack), the same size.
        rendered: optional ``T`` frames of the same size in a fourth column: the prediction before
            the protocol's compositing with the ground-truth mask, so what the avatar draws outside the
            person shows (the error and the PSNR caption stay those of ``pred``).
        labels: ``T`` row captions (e.g. ``"frame 12"``); each row also shows its PSNR.
        vmax: error (in [0, 1] units) at the top of the colour map; default: the 99th percentile of
            all errors, so one scale serves every row.

    Returns:
        ``[T·H + COLORBAR_HEIGHT, K·W, 3]`` uint8 RGB (``K`` = 3, or 4 with ``rendered``); the tiles are
        the frames as given, captions drawn in their top-left corners.
    """
    gt_u8, pred_u8 = _stack("gt", gt), _stack("pred", pred)
    if gt_u8.shape != pred_u8.shape:
        raise ValueError(f"gt, pred: expected frames of the same count and size, got {gt_u8.shape} and {pred_u8.shape}")
    raw_u8 = None if rendered is None else _stack("rendered", rendered)
    if raw_u8 is not None and raw_u8.shape != gt_u8.shape:
        raise ValueError(f"rendered: expected frames of the count and size of gt {gt_u8.shape}, got {raw_u8.shape}")
    t, _, w, _ = gt_u8.shape
    if labels is not None and len(labels) != t:
        raise ValueError(f"labels: expected one caption per frame ({t}), got {len(labels)}")
    err = np.abs(pred_u8.astype(np.float32) - gt_u8.astype(np.float32)).mean(axis=-1) / 255.0
    if vmax is None:
        vmax = max(float(np.percentile(err, 99)), 1.0 / 255)
    elif not vmax > 0:
        raise ValueError(f"vmax: expected > 0, got {vmax}")
    db = psnr(torch.from_numpy(pred_u8).double() / 255, torch.from_numpy(gt_u8).double() / 255).tolist()
    rows = []
    for i in range(t):
        tiles = [gt_u8[i].copy(), pred_u8[i].copy(), colorize_error(err[i], vmax)]
        _caption(tiles[0], f"{_COLUMNS[0]}  {labels[i]}" if labels is not None else _COLUMNS[0])
        _caption(tiles[1], f"{_COLUMNS[1]}  {db[i]:.2f} dB")
        _caption(tiles[2], _COLUMNS[2])
        if raw_u8 is not None:
            tiles.append(raw_u8[i].copy())
            _caption(tiles[3], _COLUMNS[3])
        rows.append(np.concatenate(tiles, axis=1))
    sheet = np.concatenate([*rows, _colorbar(len(tiles) * w, w, vmax)], axis=0)
    if path is not None:
        write_png(path, sheet)
    return sheet


def training_curves(
    loss: Series,
    psnr_curves: Series | None = None,
    *,
    log_loss: bool = True,
    size: tuple[int, int] = (1000, 380),
    path: str | Path | None = None,
) -> np.ndarray:
    """Loss (log scale by default) and, when given, PSNR against training step, side by side.

    Args:
        loss: ``{name: (steps, values)}``, e.g. ``{"total": …, "L1": …}``.
        psnr_curves: ``{name: (steps, dB)}``, e.g. ``{"train": …, "held-out": …}`` (may be evaluated at
            other steps than the loss).
        size: (width, height) of the whole figure; with PSNR curves each panel takes half the width.

    Returns:
        ``[height, width, 3]`` uint8 RGB.
    """
    width, height = size
    panel_w = width // 2 if psnr_curves else width
    panels = [line_plot(loss, size=(panel_w, height), title="loss", xlabel="step", ylabel="loss", log_y=log_loss)]
    if psnr_curves:
        panels.append(line_plot(psnr_curves, size=(width - panel_w, height), title="PSNR", xlabel="step", ylabel="dB"))
    figure = np.concatenate(panels, axis=1)
    if path is not None:
        write_png(path, figure)
    return figure

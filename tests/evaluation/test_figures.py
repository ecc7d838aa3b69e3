"""Contact sheet and training curves: sizes, tile contents, error colours, and monotone curves drawn
monotonically (read back from pixel columns)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from monocloth_warp.data.errors import Problems
from monocloth_warp.data.files import read_image
from monocloth_warp.evaluation import (
    COLORBAR_HEIGHT,
    PALETTE,
    colorize_error,
    comparison_sheet,
    line_plot,
    log_ticks,
    nice_ticks,
    training_curves,
)


def _inferno(level: int) -> np.ndarray:
    return cv2.applyColorMap(np.full((1, 1), level, np.uint8), cv2.COLORMAP_INFERNO)[0, 0, ::-1]


def test_comparison_sheet_layout_and_contents(tmp_path, gen, device):
    t, h, w = 3, 48, 40
    gt = torch.rand(t, h, w, 3, generator=gen)
    pred = gt.clone()
    pred[:, h // 2 :, : w // 2] = (pred[:, h // 2 :, : w // 2] + 0.5).clamp(max=1.0) - 0.5  # large errors there
    path = tmp_path / "sheet.png"
    sheet = comparison_sheet(gt.to(device), pred.to(device), labels=["a", "b", "c"], vmax=0.1, path=path)
    assert sheet.shape == (t * h + COLORBAR_HEIGHT, 3 * w, 3) and sheet.dtype == np.uint8
    assert np.array_equal(read_image(path, Problems(tmp_path), "sheet", channels=3), sheet)
    gt_u8 = np.round(gt.numpy() * 255).astype(np.uint8)
    pred_u8 = np.round(pred.numpy() * 255).astype(np.uint8)
    for i in range(t):
        rows = slice(i * h + h // 2, (i + 1) * h)  # below the captions
        assert np.array_equal(sheet[rows, :w], gt_u8[i, h // 2 :])
        assert np.array_equal(sheet[rows, w : 2 * w], pred_u8[i, h // 2 :])
        error_tile = sheet[rows, 2 * w :]
        assert (error_tile[:, w // 2 :] == _inferno(0)).all()  # no error: the colour map's bottom
        big = np.abs(pred_u8[i, h // 2 :, : w // 2].astype(int) - gt_u8[i, h // 2 :, : w // 2]).mean(-1) >= 0.1 * 255
        assert big.any() and (error_tile[:, : w // 2][big] == _inferno(255)).all()  # saturated at vmax


def test_comparison_sheet_defaults_and_errors(gen):
    gt = np.zeros((2, 32, 32, 3), np.uint8)
    sheet = comparison_sheet(gt, gt + 10)  # uint8 stacks, default vmax
    assert sheet.shape == (64 + COLORBAR_HEIGHT, 96, 3)
    with pytest.raises(ValueError, match="same count and size"):
        comparison_sheet(gt, gt[:1])
    with pytest.raises(ValueError, match=r"labels: expected one caption per frame \(2\)"):
        comparison_sheet(gt, gt, labels=["x"])
    with pytest.raises(ValueError, match="vmax"):
        comparison_sheet(gt, gt, vmax=0.0)
    with pytest.raises(ValueError, match="gt: expected at least one"):
        comparison_sheet([], [])
    with pytest.raises(ValueError, match="rendered: expected frames of the count and size"):
        comparison_sheet(gt, gt, rendered=gt[:, :16])


def test_comparison_sheet_rendered_column(gen):
    t, h, w = 2, 40, 36
    gt = np.zeros((t, h, w, 3), np.uint8)
    pred = gt + 20
    raw = np.full((t, h, w, 3), 200, np.uint8)
    three = comparison_sheet(gt, pred, vmax=0.1)
    four = comparison_sheet(gt, pred, vmax=0.1, rendered=raw)
    assert four.shape == (t * h + COLORBAR_HEIGHT, 4 * w, 3)
    assert np.array_equal(four[: t * h, : 3 * w], three[: t * h])  # the first three columns unchanged
    below = slice(h // 2, h)  # under the caption
    assert (four[below, 3 * w :] == 200).all() and (four[h + h // 2 : 2 * h, 3 * w :] == 200).all()
    assert np.array_equal(four[t * h :, : 3 * w], three[t * h :])  # the colour bar stays under the errors


def test_colorize_error_scale():
    err = np.array([[0.0, 0.05, 0.1, 0.5]])
    rgb = colorize_error(err, vmax=0.1)
    assert rgb.shape == (1, 4, 3)
    assert (rgb[0, 0] == _inferno(0)).all() and (rgb[0, 2] == _inferno(255)).all() and (rgb[0, 3] == rgb[0, 2]).all()
    assert (rgb[0, 1] == _inferno(128)).all()


def _line_rows(img: np.ndarray, color) -> dict[int, float]:
    """Mean row of the pixels of ``color`` (within anti-aliasing tolerance) in each column."""
    near = np.abs(img.astype(int) - np.array(color)).max(axis=-1) <= 40
    return {c: float(np.flatnonzero(near[:, c]).mean()) for c in range(img.shape[1]) if near[:, c].any()}


@pytest.mark.parametrize("sign", [1, -1])
def test_monotone_data_draws_monotone_lines(sign):
    x = np.linspace(0, 10, 60)
    y = sign * x**2
    img = line_plot({"y": (x, y)}, size=(400, 300))
    assert img.shape == (300, 400, 3)
    rows = _line_rows(img, PALETTE[0])
    cols = sorted(rows)
    assert len(cols) > 250  # the line spans most of the plot's width
    steps = np.diff([rows[c] for c in cols])
    assert (sign * steps <= 1.0).all()  # up the image (smaller rows) as y grows, at most AA wobble
    rise = rows[cols[0]] - rows[cols[-1]]
    assert sign * rise > 180  # and it climbs (or falls) through most of the plot's height


def test_log_axis_straightens_exponential_decay():
    x = np.linspace(0, 1000, 200)
    y = 0.5 * np.exp(-x / 150)
    residual = {}
    for log_y in (False, True):
        rows = _line_rows(line_plot({"loss": (x, y)}, size=(500, 320), log_y=log_y), PALETTE[0])
        cols = np.array(sorted(rows), float)
        r = np.array([rows[c] for c in sorted(rows)])
        fit = np.polyval(np.polyfit(cols, r, 1), cols)
        residual[log_y] = np.abs(r - fit).max()
    assert residual[True] < 2.0 < 20.0 < residual[False]


def test_gaps_legend_and_errors():
    x = np.arange(100.0)
    y = x.copy()
    y[40:60] = np.nan  # a gap: no line there
    img = line_plot({"a": (x, y)}, size=(400, 300))
    rows = _line_rows(img, PALETTE[0])
    cols = sorted(rows)
    assert max(np.diff(cols)) > 40  # the line breaks across the missing fifth of the data
    two = {"a": (x, x), "b": (x, 0.5 * x)}
    without = line_plot(two, size=(400, 300), legend=False)
    with_legend = line_plot(two, size=(400, 300))
    assert not np.array_equal(without, with_legend)
    for color in PALETTE[:2]:  # the legend sits where no line is: it hides none of their pixels
        line = np.abs(without.astype(int) - np.array(color)).max(-1) <= 10
        assert (with_legend[line] == without[line]).all()
    with pytest.raises(ValueError, match="same length"):
        line_plot({"a": (x, x[:5])})
    with pytest.raises(ValueError, match="needs values > 0"):
        line_plot({"a": (x, -x - 1)}, log_y=True)
    with pytest.raises(ValueError, match="at least one"):
        line_plot({})


def test_ticks():
    assert nice_ticks(0, 2990).tolist() == [0, 500, 1000, 1500, 2000, 2500, 3000]
    assert nice_ticks(13.2, 29.8).tolist() == [10, 15, 20, 25, 30]
    rng = np.random.default_rng(0)
    for lo, span in zip(rng.uniform(-100, 100, 50), 10 ** rng.uniform(-3, 3, 50), strict=True):
        ticks = nice_ticks(lo, lo + span)
        step = ticks[1] - ticks[0]
        mantissa = step / 10 ** np.floor(np.log10(step) + 1e-9)
        assert ticks[0] <= lo and ticks[-1] >= lo + span and 3 <= len(ticks) <= 12
        assert min(abs(mantissa - m) for m in (1, 2, 5, 10)) < 1e-6
    assert np.allclose(log_ticks(0.0057, 0.5), [0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5])
    assert np.allclose(log_ticks(0.001, 1000), 10.0 ** np.arange(-3, 4))


def test_training_curves_sizes(tmp_path):
    steps = np.arange(0, 500, 5)
    loss = {"total": (steps, 0.3 * np.exp(-steps / 100) + 0.01)}
    both = training_curves(loss, {"train": (steps, 20 + np.log1p(steps))}, size=(801, 300), path=tmp_path / "c.png")
    assert both.shape == (300, 801, 3) and (tmp_path / "c.png").is_file()
    assert training_curves(loss, size=(500, 260)).shape == (260, 500, 3)


@pytest.mark.parametrize("h, w", [(960, 540), (128, 160), (384, 384)])
def test_captions_fit_their_tiles(h, w):
    # A tall, narrow tile (a 540×960 portrait video) once had its caption sized to the height alone,
    # so the text ran past the tile's right edge and was cut there.
    white = np.full((1, h, w, 3), 255, np.uint8)
    sheet = comparison_sheet(white, white, labels=["frame 000240"])
    gt_tile = sheet[:h, :w]
    dark = gt_tile.min(-1) < 128
    assert dark[: h // 4].any()  # the caption is there, near the top
    cols = np.nonzero(dark.any(0))[0]
    assert cols.max() < w - 2  # and ends inside the tile
    ours = sheet[:h, w : 2 * w].min(-1) < 128  # "ours  XX dB" on the white prediction tile
    assert ours[: h // 4].any() and np.nonzero(ours.any(0))[0].max() < w - 2


def test_a_caption_too_long_for_its_tile_is_left_out():
    white = np.full((1, 96, 40, 3), 255, np.uint8)
    sheet = comparison_sheet(white, white, labels=["a caption far too long for forty pixels"])
    assert (sheet[:96, :40] == 255).all()

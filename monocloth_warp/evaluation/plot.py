"""Line charts drawn with OpenCV (no matplotlib): axes, nice ticks, grid, labels, legend, log scale.

Images are ``[H, W, 3]`` uint8 RGB on a white canvas, ready for ``data.files.write_png``. Lines are
anti-aliased and drawn with sub-pixel precision; non-finite points (and non-positive ones on a log
axis) break a line instead of being drawn.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import cv2
import numpy as np

# Distinct line colours (RGB), after the "tab10" palette.
PALETTE = (
    (31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
    (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207),
)  # fmt: skip
_FONT = cv2.FONT_HERSHEY_SIMPLEX
_INK, _GRID, _FRAME = (30, 30, 30), (228, 228, 228), (120, 120, 120)
_SHIFT = 4  # sub-pixel bits for cv2 drawing
Series = Mapping[str, tuple[Sequence[float], Sequence[float]]]


def nice_ticks(lo: float, hi: float, target: int = 5) -> np.ndarray:
    """Evenly spaced ticks with a step of 1, 2 or 5 × 10^k that cover [lo, hi] (first ≤ lo, last ≥ hi).

    The step is the one closest to ``(hi − lo) / target``, so there are about ``target`` intervals.
    """
    if not hi > lo:
        pad = 0.5 * abs(lo) if lo != 0 else 0.5
        lo, hi = lo - pad, hi + pad
    raw = (hi - lo) / max(target, 1)
    mag = 10.0 ** math.floor(math.log10(raw))
    step = min((m * mag for m in (1, 2, 5, 10)), key=lambda st: abs(math.log(st / raw)))  # nearest in ratio
    first, last = math.floor(lo / step + 1e-9), math.ceil(hi / step - 1e-9)
    return np.arange(first, last + 1) * step


def log_ticks(lo: float, hi: float) -> np.ndarray:
    """Ticks of a log axis covering [lo, hi] (> 0), from the 1-2-5 sequence.

    The first tick is the largest 1, 2 or 5 × 10^k ≤ lo and the last the smallest ≥ hi, so the axis
    hugs the data; between them every decade, and the 2s and 5s too when they span ≤ 2 decades.
    """
    a, b = math.floor(math.log10(lo) + 1e-9), math.ceil(math.log10(hi) - 1e-9)
    steps = [(m * 10.0**k, m == 1) for k in range(a, b + 2) for m in (1, 2, 5)]  # (tick, is a decade)
    first = max(t for t, _ in steps if t <= lo * (1 + 1e-9))
    last = min(t for t, _ in steps if t >= hi * (1 - 1e-9) and t > first)
    dense = math.log10(last / first) <= 2 + 1e-9
    inner = [t for t, decade in steps if first < t < last and (dense or decade)]
    return np.array([first, *inner, last])


def tick_label(value: float, step: float | None = None) -> str:
    """Tick text: as many decimals as the step needs on a linear axis; compact powers on a log axis."""
    if step is not None:
        decimals = max(0, -math.floor(math.log10(step) + 1e-9))
        text = f"{value:.{decimals}f}"
        return "0" if float(text) == 0 else text
    exponent = math.floor(math.log10(value) + 1e-9)
    mantissa = round(value / 10.0**exponent)
    if -3 <= exponent <= 4:
        return f"{value:g}"
    return f"{mantissa}e{exponent}" if mantissa != 1 else f"1e{exponent}"


def _text(img: np.ndarray, text: str, org: tuple[int, int], scale: float, anchor: str = "left") -> None:
    (w, h), _ = cv2.getTextSize(text, _FONT, scale, 1)
    x, y = org
    if anchor == "center":
        x -= w // 2
    elif anchor == "right":
        x -= w
    cv2.putText(img, text, (int(x), int(y + h // 2)), _FONT, scale, _INK, 1, cv2.LINE_AA)


def _vertical_text(img: np.ndarray, text: str, centre: tuple[int, int], scale: float) -> None:
    (w, h), base = cv2.getTextSize(text, _FONT, scale, 1)
    patch = np.full((h + base + 4, w + 4, 3), 255, np.uint8)
    cv2.putText(patch, text, (2, h + 2), _FONT, scale, _INK, 1, cv2.LINE_AA)
    patch = np.ascontiguousarray(np.rot90(patch))  # reads bottom to top
    ph, pw = patch.shape[:2]
    y0, x0 = max(0, centre[1] - ph // 2), max(0, centre[0] - pw // 2)
    region = img[y0 : y0 + ph, x0 : x0 + pw]
    region[:] = np.minimum(region, patch[: region.shape[0], : region.shape[1]])  # dark ink over the canvas


def line_plot(
    series: Series,
    *,
    size: tuple[int, int] = (640, 400),
    title: str = "",
    xlabel: str = "",
    ylabel: str = "",
    log_y: bool = False,
    legend: bool | None = None,
) -> np.ndarray:
    """Draw named ``(x, y)`` series as lines on shared axes.

    Args:
        series: ``{name: (x values, y values)}``, each pair of equal length; colours follow
            :data:`PALETTE` in the mapping's order.
        size: (width, height) of the image in pixels.
        log_y: logarithmic y axis (positive values only; others break the line).
        legend: list the names in a box, placed in the corner of the plot the lines cover least;
            by default only when there is more than one series.

    Returns:
        ``[height, width, 3]`` uint8 RGB.
    """
    width, height = size
    if width < 160 or height < 120:
        raise ValueError(f"size: expected at least 160×120 pixels, got {width}×{height}")
    if not series:
        raise ValueError("series: expected at least one named (x, y) series, got none")
    curves = {}
    for name, (xs, ys) in series.items():
        x, y = np.asarray(xs, np.float64).reshape(-1), np.asarray(ys, np.float64).reshape(-1)
        if x.shape != y.shape:
            raise ValueError(f"series[{name!r}]: expected x and y of the same length, got {x.size} and {y.size}")
        ok = np.isfinite(x) & np.isfinite(y) & ((y > 0) if log_y else True)
        curves[name] = (x, np.log10(np.where(ok, y, 1.0)) if log_y else y, ok)
    valid_x = np.concatenate([x[ok] for x, _, ok in curves.values()])
    valid_y = np.concatenate([y[ok] for _, y, ok in curves.values()])
    if valid_x.size == 0:
        raise ValueError("series: no finite points to draw" + (" (a log axis needs values > 0)" if log_y else ""))

    scale = max(0.35, min(width, 2 * height) / 1400)
    line_h = cv2.getTextSize("0", _FONT, scale, 1)[0][1]
    xticks = nice_ticks(float(valid_x.min()), float(valid_x.max()))
    if log_y:
        yticks = log_ticks(10.0 ** valid_y.min(), 10.0 ** valid_y.max())
        ypos, ylabels = np.log10(yticks), [tick_label(t) for t in yticks]
    else:
        yticks = nice_ticks(float(valid_y.min()), float(valid_y.max()))
        ypos, ylabels = yticks, [tick_label(t, yticks[1] - yticks[0]) for t in yticks]
    label_w = max(cv2.getTextSize(t, _FONT, scale, 1)[0][0] for t in ylabels)
    left = int(label_w + 3 * line_h + (2 * line_h if ylabel else 0))
    right, top = int(2.5 * line_h), int(3 * line_h if title else 1.5 * line_h)
    bottom = int(3.5 * line_h + (2 * line_h if xlabel else 0))
    pw, ph = width - left - right, height - top - bottom
    x0, x1, y0, y1 = xticks[0], xticks[-1], ypos[0], ypos[-1]

    def to_px(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        px = left + (x - x0) / (x1 - x0) * (pw - 1)
        py = top + (1 - (y - y0) / (y1 - y0)) * (ph - 1)
        return np.stack([px, py], -1)

    img = np.full((height, width, 3), 255, np.uint8)
    for x in xticks:
        (px, _), = to_px(np.array([x]), np.array([y0]))  # fmt: skip
        cv2.line(img, (round(px), top), (round(px), top + ph - 1), _GRID, 1)
        _text(img, tick_label(x, xticks[1] - xticks[0]), (round(px), top + ph + 1.2 * line_h), scale, "center")
    for y, text in zip(ypos, ylabels, strict=True):
        (_, py), = to_px(np.array([x0]), np.array([y]))  # fmt: skip
        cv2.line(img, (left, round(py)), (left + pw - 1, round(py)), _GRID, 1)
        _text(img, text, (left - line_h // 2 - 2, round(py)), scale, "right")
    cv2.rectangle(img, (left, top), (left + pw - 1, top + ph - 1), _FRAME, 1)
    if title:
        _text(img, title, (left + pw // 2, int(1.4 * line_h)), scale * 1.15, "center")
    if xlabel:
        _text(img, xlabel, (left + pw // 2, height - int(1.3 * line_h)), scale, "center")
    if ylabel:
        _vertical_text(img, ylabel, (int(1.2 * line_h), top + ph // 2), scale)

    covered = np.zeros((height, width), np.uint8)  # where the lines are, to keep the legend off them
    for (x, y, ok), color in zip(curves.values(), _colors(len(curves)), strict=True):
        pts = np.round(to_px(np.where(ok, x, x0), np.where(ok, y, y0)) * (1 << _SHIFT)).astype(
            np.int32
        )  # gaps: not drawn
        runs = np.split(np.arange(x.size), np.flatnonzero(np.diff(ok.astype(np.int8)) != 0) + 1)
        for run in (r for r in runs if ok[r[0]]):
            for target, ink in ((img, color), (covered, 255)):
                if run.size == 1:
                    cv2.circle(target, tuple(pts[run[0]]), 2 << _SHIFT, ink, -1, cv2.LINE_AA, _SHIFT)
                else:
                    cv2.polylines(target, [pts[run]], False, ink, 2, cv2.LINE_AA, _SHIFT)
    if legend if legend is not None else len(curves) > 1:
        _legend(img, covered, list(curves), (left, top, left + pw - 1, top + ph - 1), scale, line_h)
    return img


def _colors(n: int) -> list[tuple[int, int, int]]:
    return [PALETTE[i % len(PALETTE)] for i in range(n)]


def _legend(
    img: np.ndarray, covered: np.ndarray, names: list[str], plot: tuple[int, int, int, int], scale: float, line_h: int
) -> None:
    """A boxed legend (a swatch of each line's colour and its name) in the least covered plot corner."""
    swatch, pad, row = 3 * line_h, line_h, 2 * line_h
    text_w = max(cv2.getTextSize(n, _FONT, scale, 1)[0][0] for n in names)
    w, h = swatch + text_w + 3 * pad, row * len(names) + pad
    px0, py0, px1, py1 = plot
    corners = [
        (px1 - pad - w, py0 + pad),
        (px0 + pad, py0 + pad),
        (px1 - pad - w, py1 - pad - h),
        (px0 + pad, py1 - pad - h),
    ]
    x0, y0 = min(corners, key=lambda c: int(covered[c[1] : c[1] + h + 1, c[0] : c[0] + w + 1].sum()))
    x1, y1 = x0 + w, y0 + h
    cv2.rectangle(img, (x0, y0), (x1, y1), (255, 255, 255), -1)
    cv2.rectangle(img, (x0, y0), (x1, y1), _FRAME, 1)
    for i, (name, color) in enumerate(zip(names, _colors(len(names)), strict=True)):
        cy = y0 + pad + i * row + line_h // 2
        cv2.line(img, (x0 + pad, cy), (x0 + pad + swatch, cy), color, 2, cv2.LINE_AA)
        _text(img, name, (x0 + 2 * pad + swatch, cy), scale)

"""What an evaluation shows: the GT | ours | error contact sheet, the training curves, a terminal table."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from monocloth_warp.data import Subject, Views

from .figures import comparison_sheet, training_curves

SHEET_FILE, CURVES_FILE = "comparison.png", "curves.png"


def sheet_keys(test: list[int], novel: Views | None, num_frames: int, num_novel: int) -> list[tuple[str, int]]:
    """The contact sheet's rows: ``num_frames`` held-out frames spread over ``test`` (``("frame", f)``) and
    the first ``num_novel`` novel views (``("novel", i)``)."""
    frames = [test[round(i)] for i in np.linspace(0, len(test) - 1, min(num_frames, len(test)))] if test else []
    count = 0 if novel is None else min(num_novel, len(novel))
    return [("frame", f) for f in dict.fromkeys(frames)] + [("novel", i) for i in range(count)]


def write_figures(
    out_dir: Path,
    kept: dict[tuple[str, int], tuple[torch.Tensor, torch.Tensor, torch.Tensor]],
    keys: list[tuple[str, int]],
    subject: Subject,
    history: Sequence[dict[str, float]] | None,
    metrics: dict[str, Any],
    log: Callable[[str], None],
) -> None:
    """The contact sheet of the ``kept`` (ground truth, prediction, render before the mask's compositing)
    ``[H, W, 3]`` images in the order of ``keys`` and, when there is a history, the training curves with
    the validation PSNR of held-back training frames where it was logged and the held-out PSNR (over the
    person's pixels, as the trainer logs it) at the step whose state was evaluated (the last, or the one
    model selection kept). Records the written files' names under ``metrics["figures"]``."""
    rows = []
    for kind, i in keys:
        if (kind, i) in kept:
            name = subject.frames.names[i] if kind == "frame" else subject.novel_views.names[i]
            rows.append((kept[kind, i], f"{kind} {name}"))
    # Rows of one sheet share a size: novel views of another size than the frames are left out.
    rows = [r for r in rows if r[0][0].shape == rows[0][0][0].shape]
    if rows:
        comparison_sheet([r[0][0] for r in rows], [r[0][1] for r in rows], labels=[r[1] for r in rows],
                         rendered=[r[0][2] for r in rows], path=out_dir / SHEET_FILE)  # fmt: skip
        metrics["figures"] = {"comparison": SHEET_FILE}
    steps = [row for row in history or () if "step" in row and "total" in row]
    if steps:
        x = [row["step"] for row in steps]
        loss = {
            name: (x, [row.get(name, float("nan")) for row in steps]) for name in ("total", "l1") if name in steps[-1]
        }
        # The trainer logs PSNR over the person's pixels, so the held-out points are that one too.
        curves = {"train, mean per log interval": (x, [row.get("psnr", float("nan")) for row in steps])}
        validated = [row for row in steps if row.get("val_psnr") is not None]
        if validated:
            curves["validation (held-back frames)"] = (
                [r["step"] for r in validated],
                [r["val_psnr"] for r in validated],
            )
        kept = (metrics.get("selection") or {}).get("kept_step") or x[-1]
        for name, key in (("held-out", "heldout"), ("held-out, fitted poses", "heldout_fitted_poses")):
            if key in metrics and metrics[key]["psnr_masked"] is not None:
                curves[name] = ([kept], [metrics[key]["psnr_masked"]])
        training_curves(loss, curves, path=out_dir / CURVES_FILE)
        metrics.setdefault("figures", {})["curves"] = CURVES_FILE
    elif history is not None:
        log("no training history rows with step and total: no curves figure")


def summary_table(metrics: dict[str, Any]) -> str:
    """A few lines for the terminal: PSNR (whole image, and over the person's pixels), SSIM, LPIPS and the
    silhouette IoU per section, then flicker and the cloth metrics."""

    def cell(value: float | None, spec: str, width: int = 8) -> str:
        return f"{'—' if value is None else format(value, spec):>{width}}"

    sections = {
        "heldout": "held-out frames",
        "novel_view": "novel views",
        "heldout_fitted_poses": "held-out, fitted poses",
        "novel_view_fitted_poses": "novel views, fitted poses",
    }
    lines = [f"{'':27s}{'PSNR':>8s}{'masked':>8s}{'SSIM':>8s}{'LPIPS':>8s}{'IoU':>8s}{'n':>5s}"]
    for key, label in sections.items():
        if key in metrics:
            s = metrics[key]
            count = s.get("frames", s.get("views", 0))
            values = cell(s["psnr"], ".2f") + cell(s["psnr_masked"], ".2f") + cell(s["ssim"], ".4f")
            values += cell(s["lpips"], ".4f") + cell(s.get("silhouette_iou"), ".4f")  # older files: none
            lines.append(f"{label:27s}{values}{count:5d}")
    cloth, temporal = metrics["cloth"], metrics["temporal"]
    inside = None if cloth["inside_body"] is None else 100 * cloth["inside_body"]
    lines.append(
        f"flicker {cell(temporal['flicker'], '.4f', 0)}   cloth Chamfer {cell(cloth['chamfer_cm'], '.2f', 0)} cm   "
        f"cloth inside the body {cell(inside, '.1f', 0)} %"
    )
    if metrics["lpips_note"].startswith("LPIPS unavailable"):
        lines.append(metrics["lpips_note"])
    return "\n".join(lines)

"""Tables of finished fits (``evaluation/tables.py``): values by path, markdown, settings, the files."""

from __future__ import annotations

import json

import pytest

from monocloth_warp.evaluation.tables import (
    Column,
    common_settings,
    fit_settings,
    markdown_table,
    metric,
    row,
    write_table,
)

COLUMNS = [Column("PSNR", ("heldout", "psnr"), ".2f", True), Column("LPIPS", ("heldout", "lpips"), ".3f", False)]
COLUMNS += [Column("inside", ("cloth", "inside_body"), ".1%"), Column("s", ("fit_seconds",), ".0f")]


def test_metric_and_row_read_nested_values_or_none():
    metrics = {"heldout": {"psnr": 25.1, "lpips": None}, "cloth": {"inside_body": 0.012}, "fit_seconds": 479.4}
    assert metric(metrics, ("heldout", "psnr")) == 25.1 and metric(metrics, ("novel_view", "psnr")) is None
    assert metric(metrics, ("fit_seconds", "deeper")) is None
    assert row(metrics, COLUMNS) == {"heldout.psnr": 25.1, "heldout.lpips": None, "cloth.inside_body": 0.012,
                                     "fit_seconds": 479.4}  # fmt: skip


def test_markdown_table_formats_marks_and_appends():
    rows = {
        "a": {"heldout.psnr": 25.123, "heldout.lpips": 0.2, "cloth.inside_body": 0.012, "fit_seconds": 479.4},
        "b": {"heldout.psnr": 24.0, "heldout.lpips": None, "cloth.inside_body": 0.5, "fit_seconds": 100.0},
    }
    plain = markdown_table("subject", COLUMNS, rows).splitlines()
    assert plain[0] == "| subject | PSNR | LPIPS | inside | s |" and plain[1] == "|---|---|---|---|---|"
    assert plain[2] == "| a | 25.12 | 0.200 | 1.2% | 479 |" and plain[3] == "| b | 24.00 | — | 50.0% | 100 |"
    marked = markdown_table("Method", COLUMNS, rows, mark_best=True, suffixes={"b": {"heldout.psnr": " ± 0.07"}})
    lines = marked.splitlines()
    # Best PSNR (higher) and LPIPS (lower) bold; columns without a direction never.
    assert lines[2] == "| a | **25.12** | **0.200** | 1.2% | 479 |"
    assert lines[3] == "| b | 24.00 ± 0.07 | — | 50.0% | 100 |"


def test_fit_settings_common_settings_and_files(tmp_path):
    config = {"optim": {"steps": 800, "decomposition_steps": 170}, "data": {"downscale": 1},
              "model": {"upsampled": False}, "device": "cpu"}  # fmt: skip
    (tmp_path / "config.json").write_text(json.dumps(config))
    settings = fit_settings(tmp_path)
    assert settings == {"steps": 800, "decomposition at": 170, "downscale": 1, "template": "base", "device": "cpu"}
    other = {**settings, "steps": 600}
    assert (
        common_settings({"a": settings, "b": other}) == "decomposition at 170, downscale 1, template base, device cpu"
    )
    assert common_settings({}) == ""
    md, js = write_table(tmp_path / "out", "quality", "| a |\n", {"rows": {"a": {"x": None}}})
    assert md.read_text() == "| a |\n" and json.loads(js.read_text()) == {"rows": {"a": {"x": None}}}
    assert sorted(p.name for p in md.parent.iterdir()) == ["quality.json", "quality.md"]  # no temporary left
    with pytest.raises(FileNotFoundError):
        fit_settings(tmp_path / "missing")

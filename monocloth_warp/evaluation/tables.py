"""Tables of finished fits: values read from each run's ``metrics.json`` and ``config.json``, written as
markdown and JSON.

What ``examples/ablation.py`` (one row per variant) and ``examples/benchmarks/bench_quality.py``
(one row per subject) share. A :class:`Column` names a value by its path in ``metrics.json``; a
value a run does not have (LPIPS without local weights, a Chamfer distance without a ground-truth
garment) is shown as ``—`` and kept as ``null``.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from monocloth_warp.data.files import atomic_write_bytes


@dataclass(frozen=True)
class Column:
    """One column: its header, the value's path in ``metrics.json``, how to format it and which way is
    better (``higher``: True or False; None where neither is, e.g. a time)."""

    label: str
    path: tuple[str, ...]
    spec: str = ".2f"
    higher: bool | None = None

    @property
    def key(self) -> str:
        """The dotted path (``heldout.psnr``): the column's name in JSON tables."""
        return ".".join(self.path)


def metric(metrics: Mapping[str, Any], path: Sequence[str]) -> Any:
    """The value at ``path`` in a nested ``metrics`` mapping, or None where any key is missing."""
    value: Any = metrics
    for key in path:
        value = value.get(key) if isinstance(value, Mapping) else None
    return value


def row(metrics: Mapping[str, Any], columns: Sequence[Column]) -> dict[str, Any]:
    """One table row: column key → the run's value (None where it has none)."""
    return {c.key: metric(metrics, c.path) for c in columns}


def markdown_table(
    first: str,
    columns: Sequence[Column],
    rows: Mapping[str, Mapping[str, Any]],
    *,
    mark_best: bool = False,
    suffixes: Mapping[str, Mapping[str, str]] | None = None,
) -> str:
    """A markdown table: a first column headed ``first`` with the row names, then one per column.

    Args:
        rows: row name → column key → value (:func:`row`); None is shown as ``—``.
        mark_best: bold the best value of each column that has a better direction.
        suffixes: row name → column key → text appended to that cell (e.g. ``" ± 0.07"``).
    """
    best = {}
    for c in columns:
        values = [r[c.key] for r in rows.values() if r.get(c.key) is not None]
        if mark_best and values and c.higher is not None:
            best[c.key] = max(values) if c.higher else min(values)
    lines = [f"| {first} | " + " | ".join(c.label for c in columns) + " |", "|---" * (len(columns) + 1) + "|"]
    for name, values in rows.items():
        cells = []
        for c in columns:
            value = values.get(c.key)
            text = "—" if value is None else format(value, c.spec)
            if value is not None and value == best.get(c.key):
                text = f"**{text}**"
            cells.append(text + (suffixes or {}).get(name, {}).get(c.key, ""))
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def fit_settings(run: Path) -> dict[str, Any]:
    """What a run was fitted with, from its ``config.json``, independent of the preset named: steps,
    when the cloth set was fixed, downscale, template and device."""
    config = json.loads((Path(run) / "config.json").read_text())
    return {
        "steps": config["optim"]["steps"],
        "decomposition at": config["optim"]["decomposition_steps"],
        "downscale": config["data"]["downscale"],
        "template": {True: "upsampled", False: "base"}.get(config["model"]["upsampled"], config["model"]["upsampled"]),
        "device": config["device"],
    }


def common_settings(settings: Mapping[str, Mapping[str, Any]]) -> str:
    """The settings every run shares, as ``"steps 800, downscale 1, …"`` (for a table's caption)."""
    runs = list(settings.values())
    if not runs:
        return ""
    return ", ".join(f"{k} {v}" for k, v in runs[0].items() if all(r.get(k) == v for r in runs))


def write_table(out: Path, stem: str, markdown: str, document: Mapping[str, Any]) -> tuple[Path, Path]:
    """Write ``OUT/STEM.md`` and ``OUT/STEM.json`` (each atomically); returns their paths."""
    out = Path(out)
    md, js = out / f"{stem}.md", out / f"{stem}.json"
    atomic_write_bytes(md, markdown.encode())
    atomic_write_bytes(js, (json.dumps(document, indent=2) + "\n").encode())
    return md, js


__all__ = ["Column", "common_settings", "fit_settings", "markdown_table", "metric", "row", "write_table"]

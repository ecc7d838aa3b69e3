"""Generation time of the default subject, stage by stage, on each device asked for, side by side.

Generates the subject of a :class:`~monocloth_warp.synth.DefaultSubjectConfig` (default: the full
embedded default subject) into a temporary folder once per device — the cache is not used — and
times its stages from the generator's own log (body and motion, garment, cloth simulation,
textures, rendering and writing), then the cache hit. Prints a table and writes JSON.

    python examples/benchmarks/bench_default_subject.py [--devices cpu,cuda] [--size 384] [--frames 147]
        [--json runs/bench_default_subject.json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import tempfile
import time
from pathlib import Path

import torch
import warp as wp

from monocloth_warp.data.files import atomic_write_bytes
from monocloth_warp.synth import DefaultSubjectConfig, make_default_subject

STAGES = ("body and motion", "garment", "cloth", "textures", "render")


def run(config: DefaultSubjectConfig, device: str) -> dict[str, float]:
    """Seconds per stage (each log line closes the stage it names) and in all."""
    marks: list[tuple[float, str]] = []

    def record(line: str) -> None:
        marks.append((time.perf_counter(), line.split(":")[0]))

    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        path = make_default_subject(Path(tmp) / "subject", config, device=device, log=record)
        total = time.perf_counter() - start
        hit = time.perf_counter()
        make_default_subject(path, config, device=device)
        hit = time.perf_counter() - hit
    seconds = dict.fromkeys(STAGES, 0.0)
    previous = start
    for stamp, stage in marks:
        if stage in seconds:
            seconds[stage] += stamp - previous
            previous = stamp
    return {**seconds, "total": total, "cache hit": hit}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--devices", default="cpu" + (",cuda" if torch.cuda.is_available() else ""))
    parser.add_argument("--size", type=int, default=DefaultSubjectConfig.width)
    parser.add_argument("--frames", type=int, default=DefaultSubjectConfig.frames)
    parser.add_argument("--json", type=Path, default=Path("runs/bench_default_subject.json"))
    args = parser.parse_args(argv)
    wp.config.log_level = wp.LOG_WARNING
    config = DefaultSubjectConfig(width=args.size, height=args.size, frames=args.frames)
    devices = [d.strip() for d in args.devices.split(",") if d.strip()]
    results = {device: run(config, device) for device in devices}

    rows = [*STAGES, "total", "cache hit"]
    print(f"default subject: {args.size}² × {args.frames} frames, {config.garment}, {config.substeps} substeps")
    ratio = f"{'ratio':>10}" if len(devices) > 1 else ""
    print(f"{'stage':<18}" + "".join(f"{d + ' (s)':>14}" for d in devices) + ratio)
    for row in rows:
        values = [results[d][row] for d in devices]
        line = f"{row:<18}" + "".join(f"{v:>14.3f}" for v in values)
        if len(devices) > 1 and values[-1] > 0:
            line += f"{values[0] / values[-1]:>9.1f}×"
        print(line)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    doc = {
        "workload": {"config": dataclasses.asdict(config)},
        "machine": {
            "platform": platform.platform(),
            "cpu_count": os.cpu_count(),
            "cuda": torch.cuda.get_device_name() if torch.cuda.is_available() else None,
        },
        "seconds": results,
    }
    atomic_write_bytes(args.json, json.dumps(doc, indent=1).encode())
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Are two cloth-solver runs on the same inputs identical, bit for bit? Frame by frame, by variant.

Two :class:`~monocloth_warp.cloth.ClothSolver` runs in lockstep (the dress on the proxy body of the
cloth tests, a fast motion), compared after every frame; each variant switches one part of a step
off, to find the part that is not deterministic on a device:

    python examples/benchmarks/solver_determinism.py [--device cuda] [--frames 12]

Prints, per variant, the first frame at which the runs differ and the largest difference by the end.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tests" / "cloth"))
from proxy_body import fast_motion, pose, proxy_body

from monocloth_warp.cloth import ClothSolver, ClothSolverConfig, make_garment

VARIANTS = {
    "default": {},
    "no friction": {"friction": 0.0},
    "no contact (body 10 m away)": {},
    "no bending": {"bend_compliance": 1.0e12},
    "one substep": {"substeps": 1},
}


def run(device: str, frames: int) -> int:
    body = proxy_body(cell=0.035)
    dress = make_garment("dress", body, spacing=0.05)
    transforms = fast_motion(frames)
    bodies, targets = pose(body, transforms), dress.pin_targets(transforms)
    print(f"device {device}; dress {dress.verts.shape[0]} vertices; {frames} frames")
    for name, changes in VARIANTS.items():
        config = dataclasses.replace(ClothSolverConfig(), **changes)
        shift = torch.tensor([0.0, 10.0, 0.0]) if name.startswith("no contact") else torch.zeros(3)
        solvers = [
            ClothSolver(
                dress.verts.to(device),
                dress.faces.to(device),
                (bodies[0] + shift).to(device),
                body.faces.to(device),
                dress.pinned.to(device),
                targets[0].to(device),
                config,
            )
            for _ in range(2)
        ]
        first, worst = None, 0.0
        for t in range(1, frames):
            a, b = (s.step((bodies[t] + shift).to(device), targets[t].to(device)) for s in solvers)
            diff = float((a - b).abs().max())
            if diff > 0 and first is None:
                first = t
            worst = max(worst, diff)
        verdict = "identical" if first is None else f"differ from frame {first}, max |Δ| {worst:.3e} m"
        print(f"  {name:<30} {verdict}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--frames", type=int, default=12)
    args = parser.parse_args(argv)
    return run(args.device, args.frames)


if __name__ == "__main__":
    sys.exit(main())

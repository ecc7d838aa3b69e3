"""Where a training step's time goes: a per-stage profile of fitting steps, before and after the hand-over.

Builds the trainer of ``monocloth fit`` (any preset, ``--set`` overrides), runs ``--warmup`` steps, then
times ``--steps`` steps of the static phase (canonical Gaussians + LBS) and, after the cloth set is
fixed, ``--steps`` steps of the dynamic phase (CloSim, physics terms). Each stage is the wall time of
one call site, measured by wrapping it (nested stages are not double counted: a stage's time excludes
the stages called inside it):

* ``features``: the canonical features (triplane) and the cloth classifier;
* ``drive``: skinning, CloSim and the pose-dependent offsets (``drive_frame``), without ``features``;
* ``render``: the splatting forward (every ``render`` call of the step: the image, the cloth-only pass);
* ``physics``: the garment terms (stretch, bending, collision, inertia);
* ``losses``: everything else of the objective (RGB, SSIM, geometry, regularisers, sampling);
* ``backward``: ``total.backward()`` (every stage's backward together);
* ``optimizer``: Adam's step, the schedule and the bookkeeping (``finish_step``).

Device work is synchronised at each boundary on CUDA, so the split is exact but a little slower than a
fit. The command line and the table go to stdout, ``--json`` writes the numbers::

    python examples/benchmarks/profile_step.py --downscale 1 --steps 30 --threads 2
"""

from __future__ import annotations

import argparse
import contextlib
import json
import platform
import sys
import tempfile
import time
from pathlib import Path

import torch

STAGES = ("features", "drive", "render", "physics", "losses", "backward", "optimizer")


class Clock:
    """Exclusive wall time per stage: entering a stage pauses the one it is called from."""

    def __init__(self, device: torch.device) -> None:
        self.cuda = device.type == "cuda"
        self.totals = dict.fromkeys(STAGES, 0.0)
        self.stack: list[tuple[str, float]] = []

    def _now(self) -> float:
        if self.cuda:
            torch.cuda.synchronize()
        return time.perf_counter()

    @contextlib.contextmanager
    def stage(self, name: str):
        now = self._now()
        if self.stack:
            outer, since = self.stack[-1]
            self.totals[outer] += now - since
        self.stack.append((name, now))
        try:
            yield
        finally:
            now = self._now()
            inner, since = self.stack.pop()
            self.totals[inner] += now - since
            if self.stack:
                self.stack[-1] = (self.stack[-1][0], now)

    def wrap(self, owner, attribute: str, name: str) -> None:
        original = getattr(owner, attribute)

        def timed(*args, **kwargs):
            with self.stage(name):
                return original(*args, **kwargs)

        setattr(owner, attribute, timed)


def profile(trainer, steps: int, clock: Clock) -> dict[str, float]:
    """Run ``steps`` steps of ``trainer`` under ``clock``; returns ms per step by stage and in total."""
    clock.totals = dict.fromkeys(STAGES, 0.0)
    start = clock._now()
    for _ in range(steps):
        with clock.stage("losses"):
            total, values = trainer.step_loss()
        trainer.optimizer.zero_grad(set_to_none=True)
        with clock.stage("backward"):
            total.backward()
        with clock.stage("optimizer"):
            trainer.finish_step(values)
    wall = clock._now() - start
    out = {k: 1e3 * v / steps for k, v in clock.totals.items()}
    out["step"] = 1e3 * wall / steps
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("subject", nargs="?", help="a subject folder (default: the embedded default subject)")
    p.add_argument("--preset", default="default")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config overrides")
    p.add_argument("--device", default="cpu")
    p.add_argument("--downscale", type=int, default=1)
    p.add_argument("--threads", type=int, help="torch threads (default: torch's own)")
    p.add_argument("--warmup", type=int, default=5, help="steps before each timed phase")
    p.add_argument("--steps", type=int, default=20, help="timed steps per phase")
    p.add_argument("--json", type=Path)
    args = p.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)

    import monocloth_warp.training.trainer as trainer_module
    from monocloth_warp.avatar.model import GaussianAvatar
    from monocloth_warp.cli.fit import configured
    from monocloth_warp.data import load_subject
    from monocloth_warp.synth.default_subject import make_default_subject
    from monocloth_warp.training.config import with_overrides
    from monocloth_warp.training.run import body_for_subject, versions

    named = argparse.Namespace(config=None, preset=args.preset, set=args.set, steps=None, device=args.device,
                               format=None)  # fmt: skip
    base, overrides = configured(named)
    config = with_overrides(base, {**overrides, "data.downscale": args.downscale})
    path = args.subject or make_default_subject(log=lambda s: None)
    subject = load_subject(path, downscale=config.data.downscale)
    body, options = body_for_subject(subject)
    device = torch.device(args.device)
    clock = Clock(device)
    with tempfile.TemporaryDirectory() as run_dir:
        trainer = trainer_module.Trainer(config, subject, body, options, Path(run_dir), log=lambda s: None)
        trainer.open_run()
        clock.wrap(GaussianAvatar, "canonical_features", "features")
        clock.wrap(trainer_module, "drive_frame", "drive")
        clock.wrap(trainer_module, "render", "render")
        clock.wrap(trainer, "physics", "physics")
        profile(trainer, args.warmup, clock)
        static = profile(trainer, args.steps, clock)
        trainer.step = config.optim.decomposition_steps  # the hand-over comes with the next step
        profile(trainer, args.warmup, clock)
        dynamic = profile(trainer, args.steps, clock)
        gaussians = trainer.avatar.num_gaussians
    print(" ".join(["python", *sys.argv]))
    print(f"\n{platform.processor() or platform.machine()}, torch {torch.__version__}, "
          f"{torch.get_num_threads()} torch threads, {args.device}; {subject.frames.width}×{subject.frames.height}, "
          f"{gaussians} Gaussians, preset {args.preset}\n")  # fmt: skip
    print("| stage | static phase, ms/step | share | dynamic phase, ms/step | share |")
    print("|---|---|---|---|---|")

    def share(d: dict[str, float], key: str) -> str:
        return "" if key == "step" else f"{100 * d[key] / d['step']:.0f} %"

    for key in (*STAGES, "step"):
        print(f"| {key} | {static[key]:.1f} | {share(static, key)} | {dynamic[key]:.1f} | {share(dynamic, key)} |")
    if args.json:
        record = {"static": static, "dynamic": dynamic, "gaussians": gaussians, "device": args.device,
                  "threads": torch.get_num_threads(), "argv": sys.argv, **versions()}  # fmt: skip
        args.json.write_text(json.dumps(record, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

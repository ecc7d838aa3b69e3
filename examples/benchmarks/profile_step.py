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
fit (``--cpu-time``: the process's CPU time instead, steadier on a shared machine). The command line and the
table go to stdout, ``--json`` writes the numbers::

    python examples/benchmarks/profile_step.py --downscale 1 --steps 30 --threads 2

``--threads`` is torch's thread count; the Warp passes the kernels split over threads on the CPU
(splatting, collision query, ray casting) use ``--warp-threads`` (default: the library's, up to 2 cores).
The CPU time of ``--cpu-time`` counts every thread's, so it cannot show what a second thread gains.

``--baseline TREE`` times another checkout's code (a folder with the project's ``monocloth_warp/``,
``kernels/`` and ``training/``, e.g. ``git worktree add --detach ../base main``) against this one's in the
same run: ``--repeats`` fresh processes of each, alternating, each the profile above with the same
arguments; the table gives each stage's median over the processes and the ratio baseline / this::

    python examples/benchmarks/profile_step.py --baseline ../base --repeats 3
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import dataclasses
import functools
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

STAGES = ("features", "drive", "render", "physics", "losses", "backward", "optimizer")

# Runs a script with the project's packages imported from another tree: the editable install's finder
# maps each package to a folder (setuptools' package-dir), so the baseline's folders replace ours there.
_WITH_TREE = """
import os, runpy, sys
tree, script = os.path.abspath(sys.argv[1]), sys.argv[2]
folders = {"monocloth_warp": "monocloth_warp", "monocloth_warp.kernels": "kernels",
           "monocloth_warp.training": "training"}
sys.path = [p for p in sys.path if p and os.path.abspath(p) != os.getcwd()]
maps = [getattr(sys.modules.get(getattr(f, "__module__", "")), "MAPPING", None) for f in sys.meta_path]
mapping = next((m for m in maps if isinstance(m, dict) and "monocloth_warp" in m), None)
if mapping is None:
    raise SystemExit("--baseline: expected the project installed in editable mode (pip install -e .)")
mapping.update({name: os.path.join(tree, folder) for name, folder in folders.items()})
import monocloth_warp, monocloth_warp.kernels, monocloth_warp.training
for module in (monocloth_warp, monocloth_warp.kernels, monocloth_warp.training):
    if not os.path.abspath(module.__file__).startswith(tree + os.sep):
        raise SystemExit(f"--baseline: {module.__name__} came from {module.__file__}, not from {tree}")
sys.argv = [script, *sys.argv[3:]]
runpy.run_path(script, run_name="__main__")
"""


class Clock:
    """Exclusive wall time (or the process's CPU time) per stage: entering a stage pauses the one it is
    called from."""

    def __init__(self, device: torch.device, cpu_time: bool = False) -> None:
        self.cuda = device.type == "cuda"
        self.read = time.process_time if cpu_time else time.perf_counter
        self.totals = dict.fromkeys(STAGES, 0.0)
        self.stack: list[tuple[str, float]] = []

    def _now(self) -> float:
        if self.cuda:
            torch.cuda.synchronize()
        return self.read()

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


class LaunchClock:
    """Wall time of the Warp work per kernel (``--launches``): every ``launch_tensors`` and ``launch_split``
    call of the project's modules (a split launch under its first part's kernel) and every BVH build."""

    def __init__(self) -> None:
        self.totals: dict[str, float] = collections.defaultdict(float)
        self.calls: collections.Counter = collections.Counter()
        self.undo: list[tuple[object, str, object]] = []  # (owner, attribute, original), for close()
        from monocloth_warp.kernels import _meshes, bridge

        timed = {}
        for name in ("launch_tensors", "launch_split"):
            original = getattr(bridge, name, None)
            if original is not None:
                kernel_of = (lambda parts: parts[0][0]) if name == "launch_split" else (lambda kernel: kernel)
                prefix = "split: " if name == "launch_split" else ""
                timed[id(original)] = self._wrap(original, lambda first, k=kernel_of, p=prefix: p + k(first).key)
        for module in list(sys.modules.values()):  # the modules that imported them by name too
            if getattr(module, "__name__", "").startswith("monocloth_warp"):
                for attr, value in list(vars(module).items()):
                    if id(value) in timed:
                        self.undo.append((module, attr, value))
                        setattr(module, attr, timed[id(value)])
        self.undo.append((_meshes.CachedMeshes, "_build", _meshes.CachedMeshes._build))
        _meshes.CachedMeshes._build = self._wrap(_meshes.CachedMeshes._build, lambda first: "BVH build (wp.Mesh)")

    def close(self) -> None:
        """Put the wrapped functions back."""
        for owner, attribute, original in reversed(self.undo):
            setattr(owner, attribute, original)
        self.undo.clear()

    def _wrap(self, original, label):
        def timed(first, *args, **kwargs):
            start = time.perf_counter()
            try:
                return original(first, *args, **kwargs)
            finally:
                self.totals[label(first)] += time.perf_counter() - start
                self.calls[label(first)] += 1

        return timed

    def reset(self) -> None:
        self.totals.clear()
        self.calls.clear()


def warp_threads() -> int:
    """The threads the Warp CPU passes are split over in the code imported (1 in a tree without the split)."""
    from monocloth_warp.kernels import bridge

    return bridge.cpu_threads() if hasattr(bridge, "cpu_threads") else 1


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("subject", nargs="?", help="a subject folder (default: the embedded default subject)")
    p.add_argument("--preset", default="default")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config overrides")
    p.add_argument("--device", default="cpu")
    p.add_argument("--downscale", type=int, default=1)
    p.add_argument("--threads", type=int, help="torch threads (default: torch's own)")
    p.add_argument("--warp-threads", type=int, metavar="N",
                   help="threads the Warp CPU passes are split over (kernels.bridge.set_cpu_threads; default: "
                        "$MONOCLOTH_CPU_THREADS, else up to 2 cores; a tree without the split ignores it)")  # fmt: skip
    p.add_argument("--warmup", type=int, default=5, help="steps before each timed phase")
    p.add_argument("--steps", type=int, default=20, help="timed steps per phase")
    p.add_argument("--json", type=Path)
    p.add_argument("--cpu-time", action="store_true",
                   help="the process's CPU time instead of wall time (all its threads: with one torch thread, "
                        "the work done whatever else runs on a shared machine)")  # fmt: skip
    p.add_argument("--alternate", metavar="N,M",
                   help="instead of the table: each phase's steps alternate between N and M Warp CPU threads, one "
                        "step each, in one process (what a shared machine's load does falls on both alike); "
                        "prints the median step of each")  # fmt: skip
    p.add_argument("--alternate-matmul", action="store_true",
                   help="instead of the table: each phase's steps alternate CloSim's products between float32 and "
                        "bfloat16 operands (closim.matmul), one step each, in one process")  # fmt: skip
    p.add_argument("--launches", action="store_true",
                   help="also the Warp work's wall time per kernel, dynamic phase (not with --baseline)")  # fmt: skip
    p.add_argument("--baseline", type=Path, metavar="TREE", help="another checkout, its code timed beside this one's")
    p.add_argument("--repeats", type=int, default=3, help="with --baseline: processes of each, alternating")
    args = p.parse_args(argv)
    if args.baseline:
        if args.launches or args.alternate or args.alternate_matmul:
            p.error("--launches, --alternate, --alternate-matmul: not with --baseline (run each tree on its own)")
        return side_by_side(args, sys.argv[1:] if argv is None else argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.warp_threads:  # through the environment: a baseline tree without the setting runs as before
        os.environ["MONOCLOTH_CPU_THREADS"] = str(args.warp_threads)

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
    clock = Clock(device, args.cpu_time)
    launches = LaunchClock() if args.launches else None
    with tempfile.TemporaryDirectory() as run_dir, contextlib.ExitStack() as undo:
        if launches is not None:
            undo.callback(launches.close)
        trainer = trainer_module.Trainer(config, subject, body, options, Path(run_dir), log=lambda s: None)
        trainer.open_run()
        clock.wrap(GaussianAvatar, "canonical_features", "features")
        clock.wrap(trainer_module, "drive_frame", "drive")
        clock.wrap(trainer_module, "render", "render")
        clock.wrap(trainer, "physics", "physics")
        if args.alternate or args.alternate_matmul:
            return alternate(trainer, config, args, clock)
        profile(trainer, args.warmup, clock)
        static = profile(trainer, args.steps, clock)
        trainer.step = config.optim.decomposition_steps  # the hand-over comes with the next step
        profile(trainer, args.warmup, clock)
        if launches is not None:
            launches.reset()
        dynamic = profile(trainer, args.steps, clock)
        gaussians = trainer.avatar.num_gaussians
    print(" ".join(["python", *sys.argv]))
    print(f"\n{platform.processor() or platform.machine()}, torch {torch.__version__}, "
          f"{torch.get_num_threads()} torch threads, {warp_threads()} Warp CPU threads, {args.device}; "
          f"{subject.frames.width}×{subject.frames.height}, {gaussians} Gaussians, preset {args.preset}\n")  # fmt: skip
    print("| stage | static phase, ms/step | share | dynamic phase, ms/step | share |")
    print("|---|---|---|---|---|")

    def share(d: dict[str, float], key: str) -> str:
        return "" if key == "step" else f"{100 * d[key] / d['step']:.0f} %"

    for key in (*STAGES, "step"):
        print(f"| {key} | {static[key]:.1f} | {share(static, key)} | {dynamic[key]:.1f} | {share(dynamic, key)} |")
    if launches is not None:
        print("\n| Warp work of the dynamic phase | ms/step | calls/step |")
        print("|---|---|---|")
        for label, total in sorted(launches.totals.items(), key=lambda kv: -kv[1]):
            if 1e3 * total / args.steps >= 0.1:
                print(f"| {label} | {1e3 * total / args.steps:.1f} | {launches.calls[label] / args.steps:.1f} |")
    if args.json:
        record = {"static": static, "dynamic": dynamic, "gaussians": gaussians, "device": args.device,
                  "threads": torch.get_num_threads(), "warp_threads": warp_threads(), "argv": sys.argv,
                  **versions()}  # fmt: skip
        if launches is not None:
            record["launches_ms"] = {k: 1e3 * v / args.steps for k, v in launches.totals.items()}
        args.json.write_text(json.dumps(record, indent=1))
    return 0


def alternate(trainer, config, args, clock: Clock) -> int:
    """``--alternate N,M`` (N and M Warp CPU threads) or ``--alternate-matmul`` (CloSim's products from
    float32, then bfloat16 operands): per phase, ``--steps`` steps of each setting in turn, one step at a
    time; median step time."""
    from monocloth_warp.kernels import bridge

    def matmul(value: str):
        closim = trainer.avatar.closim
        return lambda: setattr(closim, "config", dataclasses.replace(closim.config, matmul=value))

    if args.alternate_matmul:  # the record's keys, the table's headers, the settings
        settings = {m: (f"CloSim {m}", matmul(m)) for m in ("float32", "bfloat16")}
    else:
        settings = {n: (f"{n} Warp threads", functools.partial(bridge.set_cpu_threads, int(n)))
                    for n in args.alternate.split(",")}  # fmt: skip
    labels = list(settings)
    print(" ".join(["python", *sys.argv]))
    print(f"\n{platform.processor() or platform.machine()}, torch {torch.__version__}, {torch.get_num_threads()} "
          f"torch threads, {args.device}; medians of {args.steps} steps each, the settings in turn\n")  # fmt: skip
    print("| phase | " + " | ".join(f"{settings[label][0]}, ms" for label in labels) + " | × |")
    print("|---|" + "---|" * (len(labels) + 1))
    record = {}
    for phase in ("static", "dynamic"):
        if phase == "dynamic":
            trainer.step = config.optim.decomposition_steps  # the hand-over comes with the next step
        profile(trainer, args.warmup, clock)
        times: dict[str, list[float]] = {label: [] for label in labels}
        for i in range(args.steps * len(labels)):
            label = labels[i % len(labels)]
            settings[label][1]()
            times[label].append(profile(trainer, 1, clock)["step"])
        medians = [statistics.median(times[label]) for label in labels]
        record[phase] = dict(zip(labels, medians, strict=True))
        print(f"| {phase} | " + " | ".join(f"{m:.1f}" for m in medians) + f" | {medians[0] / medians[-1]:.2f} |")
    if args.json:
        args.json.write_text(json.dumps({"median_ms": record, "argv": sys.argv}, indent=1))
    return 0


def side_by_side(args, argv: list[str]) -> int:
    """``--baseline``: this profile in fresh processes of the baseline's code and of this one's, alternating."""
    if not (args.baseline / "monocloth_warp").is_dir():
        raise SystemExit(f"--baseline: expected a checkout of the project, {args.baseline} has no monocloth_warp/")
    rest, skip = [], False
    for i, a in enumerate(argv):  # the same arguments, less the ones that drive the comparison
        if skip:
            skip = False
        elif a in ("--baseline", "--repeats", "--json"):
            skip = True
        elif not a.startswith(("--baseline=", "--repeats=", "--json=")):
            rest.append(argv[i])
    script = str(Path(__file__).resolve())
    commands = {
        "baseline": [sys.executable, "-c", _WITH_TREE, str(args.baseline.resolve()), script, *rest],
        "this": [sys.executable, script, *rest],
    }
    runs: dict[str, list[dict]] = {"baseline": [], "this": []}
    with tempfile.TemporaryDirectory() as folder:
        for repeat in range(args.repeats):
            for name in ("baseline", "this") if repeat % 2 == 0 else ("this", "baseline"):
                out = Path(folder) / f"{name}-{repeat}.json"
                done = subprocess.run([*commands[name], "--json", str(out)], capture_output=True, text=True)
                if done.returncode:
                    raise SystemExit(f"--baseline: the {name} run failed:\n{done.stderr[-3000:]}")
                runs[name].append(json.loads(out.read_text()))
    median = {name: {phase: {key: statistics.median(r[phase][key] for r in records) for key in (*STAGES, "step")}
                     for phase in ("static", "dynamic")} for name, records in runs.items()}  # fmt: skip
    first = runs["this"][0]
    print(" ".join(["python", *sys.argv]))
    split = (runs["baseline"][0].get("warp_threads", 1), first.get("warp_threads", 1))
    print(f"\n{platform.processor() or platform.machine()}, torch {torch.__version__}, {first['threads']} torch "
          f"threads, Warp CPU threads {split[0]} (baseline) and {split[1]}, "
          f"{first['device']}; {first['gaussians']} Gaussians; baseline {args.baseline}; medians of {args.repeats} "
          f"processes each, alternating; {'CPU' if args.cpu_time else 'wall'} time\n")  # fmt: skip
    print("| stage | static, baseline ms | this ms | × | dynamic, baseline ms | this ms | × |")
    print("|---|---|---|---|---|---|---|")
    for key in (*STAGES, "step"):
        cells = []
        for phase in ("static", "dynamic"):
            old, new = median["baseline"][phase][key], median["this"][phase][key]
            cells += [f"{old:.1f}", f"{new:.1f}", f"{old / new:.2f}" if new > 0.05 else ""]
        print(f"| {key} | " + " | ".join(cells) + " |")
    if args.json:
        args.json.write_text(json.dumps({"median": median, "runs": runs, "baseline": str(args.baseline),
                                         "argv": sys.argv}, indent=1))  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

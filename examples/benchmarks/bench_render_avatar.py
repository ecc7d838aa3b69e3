"""Benchmark of the avatar's render in one training step, stage by stage, against an earlier rasterizer.

The workload is what the ``default`` preset renders every step: the Anny avatar (13,718 Gaussians,
or 54,848 with ``--upsampled``) posed in its canonical star pose, seen by a camera 2.6 m in front
(``tests/avatar/test_model.py``'s ``front_camera``), rendered twice and differentiated with random
cotangents:

* ``all``: every Gaussian with all 7 channels (rgb, world normals, cloth probability), white background;
* ``cloth``: the cloth Gaussians only (a shirt-shaped torso set, 12% of them), rgb, black background.

Each pass is split into the stages of ``rasterize_gaussians``: ``project`` (EWA projection),
``bin`` (tile intersections and their sort, with the one host synchronisation), ``raster`` (the
tiled compositing and the torch glue around it), their backward passes, and ``other`` (validation,
autograd and everything else in the pass). The same stages of the kernels of an earlier git revision
(``--baseline``, by default the rasterizer before its CPU loop order) are timed side by side in the
same process, repeats alternating between the two, and their outputs and gradients are compared.
Times are medians over ``--repeats`` in ms, wall clock and process CPU time (on a shared machine the
CPU time is the steadier of the two; the Warp CPU kernels are single-threaded). On a machine whose
cores are busy with other work pass ``--threads 1``: each of torch's multi-threaded ops otherwise
waits for a second thread that is not scheduled (about 16 ms an op on the shared 2-core machine).

    python examples/benchmarks/bench_render_avatar.py                     # 256² and 384², 13,718 Gaussians
    python examples/benchmarks/bench_render_avatar.py --upsampled --out bench_render_avatar.json
    python examples/benchmarks/bench_render_avatar.py --device cuda --sizes 512 1024 --upsampled

``--baseline none`` times the current kernels alone; the baseline needs git and this repository.
"""

from __future__ import annotations

import argparse
import datetime
import importlib
import io
import json
import platform
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

import torch
import warp as wp

import monocloth_warp.kernels
from monocloth_warp.avatar import AvatarConfig, GaussianAvatar, template_from_body
from monocloth_warp.body import load_body_model
from monocloth_warp.data.files import atomic_write_bytes

#: main before the CPU loop order of the rasterizer (the kernels of issue 3 and their first fixes).
BASELINE = "84a22eb"
STAGES = ("project", "bin", "raster", "raster bwd", "project bwd")
PASSES = ("all", "cloth")
LEAVES = ("means", "quats", "scales", "opacities", "colors", "normals", "cloth_prob")


def parse_args() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    p.add_argument("--sizes", nargs="+", type=int, default=[256, 384], help="square image sizes")
    p.add_argument("--upsampled", action="store_true", help="the 54,848-Gaussian upsampled template")
    p.add_argument("--baseline", default=BASELINE, help="git revision whose kernels/ is timed too, or 'none'")
    p.add_argument("--repeats", type=int, default=7)
    p.add_argument("--warmup", type=int, default=2)
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None, help="write the results as JSON here")
    return p.parse_args()


def load_baseline(rev: str, folder: Path):
    """The ``kernels/`` package of git revision ``rev``, unpacked in ``folder`` (which must outlive its use:
    Warp reads the kernels' source when it compiles them) and imported under a name of its own."""
    root = Path(__file__).resolve().parents[2]
    archive = subprocess.run(["git", "-C", str(root), "archive", rev, "kernels"], capture_output=True, check=True)
    with tarfile.open(fileobj=io.BytesIO(archive.stdout)) as tar:
        tar.extractall(folder, filter="data")
    name = f"baseline_kernels_{rev}"
    (folder / "kernels").rename(folder / name)
    sys.path.insert(0, str(folder))
    return importlib.import_module(name)


class StageClock:
    """Times the stages of one kernels package's ``rasterize_gaussians`` (wall, CPU seconds) as they run.

    It rebinds the stage functions of that package's ``splat`` module, so it must wrap a package that
    nothing else in the process uses while the benchmark runs.
    """

    def __init__(self, package, cuda: bool) -> None:
        self.cuda = cuda
        self.spent = {name: [0.0, 0.0] for name in STAGES}
        splat = package.splat
        splat.intersect_tiles = self._timed("bin", splat.intersect_tiles)
        for cls, name in ((splat._Project, "project"), (splat._Rasterize, "raster")):
            cls.forward = staticmethod(self._timed(name, cls.forward))
            cls.backward = staticmethod(self._timed(f"{name} bwd", cls.backward))

    def sync(self) -> None:
        if self.cuda:
            torch.cuda.synchronize()

    def _timed(self, name: str, fn):
        def run(*args, **kwargs):
            self.sync()
            wall, cpu = time.perf_counter(), time.process_time()
            out = fn(*args, **kwargs)
            self.sync()
            self.spent[name][0] += time.perf_counter() - wall
            self.spent[name][1] += time.process_time() - cpu
            return out

        return run

    def reset(self) -> None:
        for v in self.spent.values():
            v[:] = [0.0, 0.0]


def front_camera(size: int, device) -> tuple[torch.Tensor, torch.Tensor]:
    """``tests/avatar/test_model.py``'s camera: 2.6 m in front of the body, looking at its front."""
    K = torch.tensor([[1.3 * size, 0.0, size / 2], [0.0, 1.3 * size, size / 2], [0.0, 0.0, 1.0]])
    view = torch.eye(4)
    view[:3, :3] = torch.diag(torch.tensor([1.0, -1.0, -1.0]))
    view[:3, 3] = torch.tensor([0.0, 0.2, 2.6])
    return view[None].to(device), K[None].to(device)


def posed_avatar(upsampled: bool, device) -> tuple[dict, torch.Tensor]:
    """The posed Gaussians (detached, float32) and the cloth set (a torso shell, like the trainer tests')."""
    body = load_body_model("anny", device=device)
    torch.manual_seed(0)
    avatar = GaussianAvatar(template_from_body(body, upsampled=upsampled), AvatarConfig()).to(device)
    bones, _ = body.forward(body.canonical_pose[None])
    with torch.no_grad():
        g = avatar.posed(bones)
    verts = avatar.t_verts
    cloth = (verts[:, 1] > -0.15) & (verts[:, 1] < 0.45) & (verts[:, 0].abs() < 0.2)
    return {name: getattr(g, name).detach().contiguous() for name in LEAVES}, cloth


def pass_inputs(posed: dict, cloth: torch.Tensor, which: str, device) -> tuple[dict, torch.Tensor]:
    """The Gaussians of a pass (the cloth subset is taken outside the timing) and its background."""
    if which == "all":
        return posed, torch.tensor([1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0], device=device)[None]
    return {k: v[cloth] for k, v in posed.items()}, torch.zeros(1, 3, device=device)


def render_pass(rasterize, g: dict, which: str, bg: torch.Tensor, size: int):
    """``(render, alpha, depth, meta)`` of one pass, with the features ``monocloth_warp.avatar.render`` uses."""
    view, K = front_camera(size, bg.device)
    feats = torch.cat([g["colors"], g["normals"], g["cloth_prob"][:, None]], 1) if which == "all" else g["colors"]
    return rasterize(g["means"], g["quats"], g["scales"], g["opacities"], feats, view, K, size, size, bg)


def cotangents(size: int, channels: int, seed: int, device) -> list[torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    shapes = [(1, size, size, channels), (1, size, size, 1), (1, size, size, 1)]
    return [torch.randn(s, generator=gen).to(device) for s in shapes]


def run_pass(package, clock: StageClock, gaussians: dict, which: str, bg, size: int, cot) -> dict:
    """One forward + backward of a pass: stage times, total times, outputs and gradients."""
    leaves = {k: v.clone().requires_grad_() for k, v in gaussians.items()}
    clock.reset()
    clock.sync()
    wall, cpu = time.perf_counter(), time.process_time()
    render, alpha, depth, meta = render_pass(package.rasterize_gaussians, leaves, which, bg, size)
    torch.autograd.backward((render, alpha, depth), cot)
    clock.sync()
    total = (time.perf_counter() - wall, time.process_time() - cpu)
    times = {name: tuple(v) for name, v in clock.spent.items()}
    times["other"] = tuple(t - sum(times[n][i] for n in STAGES) for i, t in enumerate(total))
    times["total"] = total
    grads = {k: v.grad for k, v in leaves.items() if v.grad is not None}
    return {"times": times, "outputs": (render, alpha, depth), "grads": grads, "isect": meta["num_intersections"]}


def agreement(a: dict, b: dict) -> dict:
    """Largest output difference; per input, the largest gradient difference over the largest |gradient|.

    ``max_rel_grad`` leaves out inputs whose gradient is rounding noise (below 1e-3 at its largest, such
    as the quaternions of isotropic Gaussians, which do not change the image).
    """
    out = max(float((x - y).detach().abs().max()) for x, y in zip(a["outputs"], b["outputs"], strict=True))
    rel = {}
    for k, g in b["grads"].items():
        rel[k] = float((a["grads"][k] - g).abs().max() / g.abs().max().clamp_min(1e-30))
    worst = max(v for k, v in rel.items() if b["grads"][k].abs().max() >= 1e-3)
    return {"max_abs_output": out, "max_rel_grad": worst, "rel_grad": rel}


def median_times(runs: list[dict]) -> dict:
    keys = (*STAGES, "other", "total")
    return {k: [statistics.median(r["times"][k][i] for r in runs) * 1e3 for i in range(2)] for k in keys}


def measure(sides: dict, posed, cloth, size: int, args) -> dict:
    """Both passes on every side, repeats interleaved; per pass and side the median stage times."""
    device = posed["means"].device
    result = {}
    for which in PASSES:
        cot = cotangents(size, 7 if which == "all" else 3, args.seed, device)
        gaussians, bg = pass_inputs(posed, cloth, which, device)
        runs = {side: [] for side in sides}
        for i in range(args.warmup + args.repeats):
            for side, (package, clock) in sides.items():
                run = run_pass(package, clock, gaussians, which, bg, size, cot)
                if i >= args.warmup:
                    runs[side].append(run)
        row = {side: median_times(r) for side, r in runs.items()}
        row["intersections"] = runs["new"][0]["isect"]
        if "baseline" in sides:
            row["agreement"] = agreement(runs["new"][-1], runs["baseline"][-1])
        result[which] = row
    return result


def print_table(title: str, row: dict, clocks: tuple[int, ...]) -> None:
    names = ("wall", "cpu")
    has_base = "baseline" in row
    print(title)
    cols = "".join(f" | {names[c]} base | {names[c]} new | ×" if has_base else f" | {names[c]} ms" for c in clocks)
    print(f"| stage{cols} |")
    print("|---" * (1 + len(clocks) * (3 if has_base else 1)) + "|")
    for stage in (*STAGES, "other", "total"):
        cells = ""
        for c in clocks:
            new = row["new"][stage][c]
            if has_base:
                base = row["baseline"][stage][c]
                cells += (
                    f" | {base:.1f} | {new:.1f} | {base / new:.1f}" if new > 0 else f" | {base:.1f} | {new:.1f} | –"
                )
            else:
                cells += f" | {new:.1f}"
        print(f"| {stage}{cells} |")
    if "agreement" in row:
        a = row["agreement"]
        grad = a["max_rel_grad"]
        print(f"new vs baseline: max |Δ output| {a['max_abs_output']:.2e}, max |Δ grad| / max |grad| {grad:.2e}")
    print()


def main() -> None:
    args = parse_args()
    wp.config.log_level = wp.LOG_WARNING
    if args.device == "cuda" and not torch.cuda.is_available():
        raise SystemExit("--device cuda: torch sees no CUDA device")
    if args.threads:
        torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory(prefix="bench-render-avatar-") as scratch:
        run(args, Path(scratch))


def run(args: argparse.Namespace, scratch: Path) -> None:
    device = torch.device(args.device)
    cuda = device.type == "cuda"
    sides = {"new": (monocloth_warp.kernels, StageClock(monocloth_warp.kernels, cuda))}
    if args.baseline != "none":
        try:
            base = load_baseline(args.baseline, scratch)
        except (OSError, subprocess.CalledProcessError) as e:
            msg = f"--baseline {args.baseline}: cannot read kernels/ from git ({e}); pass --baseline none"
            raise SystemExit(msg) from e
        sides = {"baseline": (base, StageClock(base, cuda)), **sides}
    posed, cloth = posed_avatar(args.upsampled, device)
    num = posed["means"].shape[0]
    device_name = torch.cuda.get_device_name(device) if cuda else platform.processor() or "cpu"
    clocks = (0,) if cuda else (0, 1)
    print(f"avatar render, {num:,} Gaussians ({int(cloth.sum()):,} cloth), {device_name}, torch {torch.__version__} "
          f"({torch.get_num_threads()} threads), warp {wp.__version__}; medians of {args.repeats} in ms\n")  # fmt: skip
    rows = []
    for size in args.sizes:
        result = measure(sides, posed, cloth, size, args)
        for which in PASSES:
            row = result[which]
            channels = "7 channels" if which == "all" else "cloth rgb"
            print_table(
                f"{size}×{size}, pass '{which}' ({channels}), {row['intersections']:,} intersections", row, clocks
            )
            rows.append({"size": size, "pass": which, **row})
        step = {side: [sum(result[w][side]["total"][c] for w in PASSES) for c in range(2)] for side in sides}
        line = ", ".join(f"{side} {step[side][0]:.1f} ms wall / {step[side][1]:.1f} ms cpu" for side in sides)
        print(f"{size}×{size}: render of one training step (both passes, fwd + bwd): {line}\n")
    if args.out:
        result = {
            "benchmark": "render_avatar",
            "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "device": device_name,
            "torch": torch.__version__,
            "torch_threads": torch.get_num_threads(),
            "warp": wp.__version__,
            "gaussians": num,
            "cloth_gaussians": int(cloth.sum()),
            "baseline": args.baseline,
            "repeats": args.repeats,
            "units": "ms, [wall, cpu]",
            "rows": rows,
        }
        atomic_write_bytes(args.out, json.dumps(result, indent=2).encode())
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

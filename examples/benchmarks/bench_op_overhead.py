"""Per-call cost of the toolkit's ops: this tree against a baseline tree, side by side in one process.

At tiny sizes (16 points or Gaussians) an op's kernels do next to nothing, so its time is its host
cost: argument checks, tensor allocations, array wrapping, kernel launches and the autograd
plumbing. That cost is the same Python on the CPU and on CUDA, where it bounds the small and
medium workloads. Each workload also runs at a realistic size, and the plain-torch reference
(``monocloth_warp.kernels.reference``) is timed beside them where it fits in memory. The collision
and visibility rows query a torus whose vertices stay put, so they time the query, not the BVH
build (rebuilt whenever the body moves: once a training step).

    python examples/benchmarks/bench_op_overhead.py [--device cpu|cuda] [--baseline TREE] [--quick]
        [--check] [--out bench_op_overhead.json]

``--baseline TREE`` names another checkout (e.g. ``git worktree add /tmp/base main``): its
``kernels/`` package is loaded beside this one under another name, and the two run alternately,
round after round, so that a noisy machine slows both alike (the plain-torch reference is timed
after them). ``--check`` first compares the outputs
and gradients of both trees bit for bit. Times are per call, medians over rounds of many calls; on
CUDA each round is timed with events after a synchronisation, so a time is the throughput of
back-to-back calls (host and device overlapping, as in a training loop).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import platform
import statistics
import sys
import time
from collections.abc import Callable
from datetime import date
from pathlib import Path
from types import ModuleType

import torch
import warp as wp

import monocloth_warp.kernels as current
from monocloth_warp.data.files import atomic_write_bytes
from monocloth_warp.kernels import reference
from monocloth_warp.kernels.reference.splat import random_scene


def load_tree(root: Path) -> ModuleType:
    """The ``kernels`` package of another checkout, imported as ``baseline_kernels``."""
    package = root / "kernels"
    spec = importlib.util.spec_from_file_location(
        "baseline_kernels", package / "__init__.py", submodule_search_locations=[str(package)]
    )
    if spec is None or spec.loader is None:
        raise SystemExit(f"error: no kernels package under {root}")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def per_call_us(device: torch.device, fn: Callable[[], object], calls: int) -> float:
    """Time of one round of ``calls`` calls, per call, in µs."""
    if device.type == "cuda":
        torch.cuda.synchronize(device)
        start, end = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
        start.record()
        for _ in range(calls):
            fn()
        end.record()
        torch.cuda.synchronize(device)
        return start.elapsed_time(end) * 1e3 / calls
    t0 = time.perf_counter()
    for _ in range(calls):
        fn()
    return (time.perf_counter() - t0) * 1e6 / calls


def compare(impls: dict[str, Callable[[], object]], device, rounds: int, calls: int) -> dict[str, float]:
    """Median per-call µs of each implementation, the implementations alternating round by round."""
    for fn in impls.values():
        for _ in range(3):
            fn()
    times: dict[str, list[float]] = {name: [] for name in impls}
    for r in range(rounds):
        order = list(impls.items())
        if r % 2:
            order.reverse()
        for name, fn in order:
            times[name].append(per_call_us(device, fn, calls))
    return {name: statistics.median(ts) for name, ts in times.items()}


# ---- workloads: each returns {"forward": fn(ops), "forward+backward": fn(ops)} builders ----


def timed_call(call: Callable[[], object], backward: bool, *cotangents: torch.Tensor) -> Callable[[], object]:
    """What one timed call runs: ``call()``, and for the forward+backward phase its backward with ``cotangents``."""

    def run():
        out = call()
        if backward:
            torch.autograd.backward(out, cotangents)
        return out

    return run


def skinning(num_points: int, per_point: int, batch: int, device: torch.device) -> Callable:
    gen = torch.Generator().manual_seed(0)
    num_bones = 104
    points = torch.randn((num_points, 3), generator=gen)
    transforms = torch.eye(4).repeat(batch, num_bones, 1, 1)
    transforms[..., :3, :] += 0.1 * torch.randn((batch, num_bones, 3, 4), generator=gen)
    indices = torch.randint(0, num_bones - per_point, (num_points, 1), generator=gen) + torch.arange(per_point)
    weights = torch.rand((num_points, per_point), generator=gen)
    weights /= weights.sum(1, keepdim=True)
    leaves = [t.to(device).requires_grad_() for t in (points, transforms, weights)]
    indices = indices.to(device)
    v_posed = torch.randn((batch, num_points, 3), generator=gen).to(device)
    v_blended = torch.randn((batch, num_points, 3, 3), generator=gen).to(device)

    def make(skin_points, backward: bool) -> Callable[[], object]:
        return timed_call(lambda: skin_points(*leaves, indices, check_values=False), backward, v_posed, v_blended)

    return make, leaves


def torus(num_nodes: int) -> tuple[torch.Tensor, torch.Tensor]:
    """A closed triangulated torus of about ``num_nodes`` vertices: faces ``[F, 3]`` int64 (F = 2V) and
    vertices ``[V, 3]`` float32 (radii 0.3 and 0.1 m, outward-oriented)."""
    rows = max(2, int(round((num_nodes / 2) ** 0.5)))
    cols = max(3, num_nodes // rows)
    grid = torch.arange(rows * cols).reshape(rows, cols)
    right, down = grid.roll(-1, 1), grid.roll(-1, 0)
    faces = torch.cat([torch.stack([grid, down, right], -1), torch.stack([right, down, down.roll(-1, 1)], -1)])
    u = torch.arange(rows).repeat_interleave(cols) * (2 * torch.pi / rows)
    v = torch.arange(cols).repeat(rows) * (2 * torch.pi / cols)
    ring = 0.3 + 0.1 * v.cos()
    verts = torch.stack([ring * u.cos(), ring * u.sin(), 0.1 * v.sin()], -1)
    return faces.reshape(-1, 3), verts


def graph(num_nodes: int, width: int, device: torch.device, weighted: bool = False) -> Callable:
    gen = torch.Generator().manual_seed(0)
    faces, verts = torus(num_nodes)
    edges = current.edges_from_faces(faces.to(device))
    x = torch.randn((verts.shape[0], width), generator=gen).to(device).requires_grad_()
    v_out = torch.randn(x.shape, generator=gen).to(device)
    weight = torch.rand(edges.shape[0], generator=gen).to(device).requires_grad_() if weighted else None
    copies = {}  # an edges tensor per implementation: nothing cached by one is found by another

    def make(gcn_aggregate, backward: bool) -> Callable[[], object]:
        mine = copies.setdefault(gcn_aggregate, edges.clone())
        return timed_call(lambda: gcn_aggregate(x, mine, weight, check_values=False), backward, v_out)

    return make, [x] if weight is None else [x, weight]


def rows_op(num_nodes: int, width: int, device: torch.device, scatter: bool) -> Callable:
    """gather_rows of ``x [V, D]`` at 6V indices (as many as a mesh's half-edges), or scatter_add_rows back."""
    gen = torch.Generator().manual_seed(0)
    index = torch.randint(0, num_nodes, (6 * num_nodes,), generator=gen).to(device)
    x = torch.randn((6 * num_nodes if scatter else num_nodes, width), generator=gen).to(device).requires_grad_()
    v_out = torch.randn((num_nodes if scatter else 6 * num_nodes, width), generator=gen).to(device)
    copies = {}

    def make(op, backward: bool) -> Callable[[], object]:
        mine = copies.setdefault(op, index.clone())
        return timed_call(lambda: op(x, mine, num_nodes) if scatter else op(x, mine), backward, v_out)

    return make, [x]


def collision(num_points: int, body_nodes: int, device: torch.device) -> Callable:
    gen = torch.Generator().manual_seed(0)
    faces, verts = torus(body_nodes)
    faces, body = faces.to(device), verts.clone().to(device).requires_grad_()
    points = (verts[torch.randint(0, verts.shape[0], (num_points,), generator=gen)] * 1.05).to(device)
    points = (points + 0.01 * torch.randn((num_points, 3), generator=gen).to(device)).requires_grad_()
    v_out = torch.randn((num_points,), generator=gen).to(device)

    def make(body_signed_distance, backward: bool) -> Callable[[], object]:
        return timed_call(lambda: body_signed_distance(points, body, faces, check_values=False), backward, v_out)

    return make, [points, body]


def visibility(num_points: int, body_nodes: int, device: torch.device) -> Callable:
    gen = torch.Generator().manual_seed(0)
    faces, verts = torus(body_nodes)
    faces, verts = faces.to(device), verts.to(device)
    origins = (0.5 * torch.randn((num_points, 3), generator=gen)).to(device)
    directions = current.cone_directions(torch.tensor([0.3, 0.4, 1.0]), 4.0, 4).to(device)

    def make(ray_visibility, backward: bool) -> Callable[[], object]:
        del backward  # a step function: no gradient

        def run():
            return ray_visibility(origins, directions, verts, faces, check_values=False)

        return run

    return make, []


def splatting(num_gaussians: int, size: int, device: torch.device) -> Callable:
    scene = random_scene(num_gaussians, 1, size, size, 3, seed=0, dtype=torch.float32, device=device)
    leaves = {k: scene[k].clone().requires_grad_() for k in ("means", "quats", "scales", "opacities", "features")}
    rest = {k: v for k, v in scene.items() if k not in leaves}
    gen = torch.Generator().manual_seed(1)
    v_render = torch.randn((1, size, size, 3), generator=gen).to(device)
    v_alpha = torch.randn((1, size, size, 1), generator=gen).to(device)

    def make(rasterize_gaussians, backward: bool) -> Callable[[], object]:
        def run():
            render, alpha, depth, _ = rasterize_gaussians(**leaves, **rest)
            if backward:
                torch.autograd.backward((render, alpha), (v_render, v_alpha))
            return render, alpha, depth

        return run

    return make, list(leaves.values())


def workloads(device: torch.device, quick: bool) -> list[tuple[str, Callable, str]]:
    """(name, workload, op) triples; op names the function each tree is asked for."""
    big = not quick
    rows = [
        ("skin_points V=16 K=4 B=1", lambda: skinning(16, 4, 1, device), "skin_points"),
        ("skin_points V=13,718 K=4 B=1", lambda: skinning(13_718, 4, 1, device), "skin_points"),
        ("rasterize_gaussians N=16 32×32", lambda: splatting(16, 32, device), "rasterize_gaussians"),
        ("gcn_aggregate V=16 D=64", lambda: graph(16, 64, device), "gcn_aggregate"),
        ("gcn_aggregate V=16 D=64 weighted", lambda: graph(16, 64, device, True), "gcn_aggregate"),
        ("gather_rows V=16 D=64 M=96", lambda: rows_op(16, 64, device, False), "gather_rows"),
        ("scatter_add_rows V=16 D=64 M=96", lambda: rows_op(16, 64, device, True), "scatter_add_rows"),
        ("body_signed_distance V=16 Fb=400", lambda: collision(16, 200, device), "body_signed_distance"),
        ("ray_visibility N=16 K=4 F=400", lambda: visibility(16, 200, device), "ray_visibility"),
    ]
    if big:
        rows.insert(2, ("skin_points V=55,000 K=8 B=8", lambda: skinning(55_000, 8, 8, device), "skin_points"))
        size = 1080 if device.type == "cuda" else 384
        count = 100_000 if device.type == "cuda" else 13_718
        rows.append(
            (
                f"rasterize_gaussians N={count:,} {size}×{size}",
                lambda: splatting(count, size, device),
                "rasterize_gaussians",
            )
        )
        rows += [
            ("gcn_aggregate V=54,946 D=64", lambda: graph(54_946, 64, device), "gcn_aggregate"),
            ("gcn_aggregate V=54,946 D=64 weighted", lambda: graph(54_946, 64, device, True), "gcn_aggregate"),
            ("gather_rows V=54,946 D=64 M=329,676", lambda: rows_op(54_946, 64, device, False), "gather_rows"),
            (
                "scatter_add_rows V=54,946 D=64 M=329,676",
                lambda: rows_op(54_946, 64, device, True),
                "scatter_add_rows",
            ),
            (
                "body_signed_distance V=13,718 Fb=27,390",
                lambda: collision(13_718, 13_718, device),
                "body_signed_distance",
            ),
            ("ray_visibility N=13,718 K=4 F=27,390", lambda: visibility(13_718, 13_718, device), "ray_visibility"),
        ]
        if device.type == "cuda":  # issue 19's bandwidth size
            million = ("skin_points V=1,000,000 K=4 B=1", lambda: skinning(1_000_000, 4, 1, device), "skin_points")
            rows.insert(3, million)
    return rows


def skin_bytes(name: str) -> int | None:
    """The fewest bytes a float32 skinning forward moves: points, weights, indices in; posed, blended out."""
    if not name.startswith("skin_points"):
        return None
    v, k, b = (int(part.split("=")[1].replace(",", "")) for part in name.split()[1:4])
    return 4 * (3 * v + 2 * v * k + 12 * b * v)


#: Workloads whose plain-torch reference is dense (every point against every triangle): timed only
#: at the tiny size, as is the skinning reference at B=8 on the CPU (seconds a call).
DENSE_REFERENCE = ("body_signed_distance", "ray_visibility")


def implementations(op: str, trees: dict[str, ModuleType]) -> dict[str, Callable]:
    impls = {name: getattr(tree, op) for name, tree in trees.items()}
    if op != "rasterize_gaussians":
        impls["torch"] = getattr(reference, op)
    return impls


def bits(t: torch.Tensor) -> torch.Tensor:
    return t.detach().contiguous().view(torch.int32 if t.dtype == torch.float32 else torch.int64)


def check_identical(name: str, workload: Callable, op: str, trees: dict[str, ModuleType]) -> bool:
    """Outputs and gradients (forward + backward) of the first two trees, bit for bit.

    Each tree runs twice: where a tree does not repeat its own gradients (float atomics add in an
    unspecified order on CUDA), its gradients are only compared to the other tree's to that extent.
    """
    make, leaves = workload()

    def once(impl) -> tuple[list, list]:
        out = make(impl, True)()
        outs = [bits(t) for t in ([out] if isinstance(out, torch.Tensor) else out)]
        grads = [bits(t.grad) for t in leaves]
        for t in leaves:
            t.grad = None
        return outs, grads

    def same(a: list, b: list) -> bool:
        return all(torch.equal(x, y) for x, y in zip(a, b, strict=True))

    old, new = list(implementations(op, trees).values())[:2]
    (o_old, g_old), (_, g_old2), (o_new, g_new) = once(old), once(old), once(new)
    outputs_same = same(o_old, o_new)
    repeatable = same(g_old, g_old2)
    grads_same = same(g_old, g_new)
    ok = outputs_same and (grads_same or not repeatable)
    grads = "identical" if grads_same else ("DIFFERENT" if repeatable else "differ, as two runs of the old tree do")
    print(f"  {name}: outputs {'identical' if outputs_same else 'DIFFERENT'}; gradients {grads}")
    return ok


def copy_bandwidth(device: torch.device) -> float | None:
    """The card's device-to-device copy rate in GB/s, bytes read and written (None on the CPU)."""
    if device.type != "cuda":
        return None
    src = torch.empty(1 << 28, dtype=torch.uint8, device=device)
    dst = torch.empty_like(src)
    us = statistics.median(per_call_us(device, lambda: dst.copy_(src), 5) for _ in range(5))
    return 2 * src.numel() / (us * 1e-6) / 1e9


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--baseline", type=Path, help="another checkout whose kernels/ to time beside this one")
    parser.add_argument("--quick", action="store_true", help="tiny sizes only, few rounds (a smoke run)")
    parser.add_argument("--check", action="store_true", help="first compare both trees' results bit for bit")
    parser.add_argument("--rounds", type=int, default=None)
    parser.add_argument("--out", type=Path, default=Path("bench_op_overhead.json"))
    args = parser.parse_args(argv)
    wp.config.log_level = wp.LOG_WARNING
    wp.config.quiet = True
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        print("error: --device cuda given, but torch sees no CUDA device", file=sys.stderr)
        return 2
    trees = {"new": current}
    if args.baseline is not None:
        trees = {"old": load_tree(args.baseline), "new": current}
    rounds = args.rounds or (5 if args.quick else 21)
    card = torch.cuda.get_device_name(device) if device.type == "cuda" else platform.processor() or "cpu"
    print(f"device: {card}; torch {torch.__version__} ({torch.get_num_threads()} threads); warp {wp.__version__}")
    print(f"{date.today()}; trees: " + ", ".join(f"{k}={getattr(v, '__file__', '?')}" for k, v in trees.items()))
    ok = True
    if args.check and len(trees) == 2:
        print("bit-for-bit check, old against new:")
        for name, workload, op in workloads(device, args.quick):
            ok &= check_identical(name, workload, op, trees)
    names = [*trees, "torch"]
    header = f"{'workload':<40} {'phase':<9}" + "".join(f" {n:>10}" for n in names) + "   new/old"
    print(header)
    print("(µs per call, medians over rounds; '-' where the workload has no torch reference timed)")
    rows = []
    for name, workload, op in workloads(device, args.quick):
        make, leaves = workload()
        impls = implementations(op, trees)
        for phase, backward in (("forward", False), ("fwd+bwd", True))[: 2 if leaves else 1]:
            numel = 1 if "=16 " in name else 0
            calls = 200 if numel and device.type == "cpu" else (500 if numel else 20)
            if device.type == "cpu" and not numel:
                calls = 3
            runs = {k: make(v, backward) for k, v in impls.items()}
            if not numel and (
                op in DENSE_REFERENCE or (op == "skin_points" and device.type == "cpu" and "B=8" in name)
            ):
                runs.pop("torch")
            if "1,000,000" in name:
                calls = 10
            # the trees alternate; the torch reference runs apart (its large temporaries slow
            # whatever runs next on the CPU)
            reference_run = runs.pop("torch", None)
            times = compare(runs, device, rounds, calls)
            if reference_run is not None:
                times |= compare({"torch": reference_run}, device, rounds, calls)
            row = {"workload": name, "phase": phase, "us": times}
            if "old" in times:
                row["new_over_old"] = times["new"] / times["old"]
            rows.append(row)
            nbytes = skin_bytes(name)
            if nbytes and phase == "forward" and device.type == "cuda":
                row["new_GBps"] = nbytes / (times["new"] * 1e-6) / 1e9
            cells = "".join(f" {times[n]:10.1f}" if n in times else f" {'-':>10}" for n in names)
            ratio = f"   {row['new_over_old']:.2f}" if "new_over_old" in row else ""
            gbps = f"   {row['new_GBps']:.0f} GB/s" if "new_GBps" in row else ""
            print(f"{name:<40} {phase:<9}{cells}{ratio}{gbps}", flush=True)
    copy = copy_bandwidth(device)
    if copy:
        print(f"device-to-device copy: {copy:.0f} GB/s (read + write)")
    report = {
        "copy_GBps": copy,
        "device": card,
        "date": str(date.today()),
        "torch": torch.__version__,
        "warp": wp.__version__,
        "threads": torch.get_num_threads(),
        "baseline": str(args.baseline) if args.baseline else None,
        "bit_identical": ok if args.check else None,
        "rows": rows,
    }
    atomic_write_bytes(args.out, json.dumps(report, indent=2).encode())
    print(f"wrote {args.out}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

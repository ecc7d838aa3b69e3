"""Where the time of one ``rasterize_gaussians`` call goes: stage by stage, host against device.

``bench_splat.py`` says how fast a call is; this says why. For one fixed random scene (the same
generator as the benchmark) it reports, in ms per call (medians):

* ``wall``: the whole call (forward, or ``loss.backward()``), synchronised before and after;
* ``host``: the time the Python thread spends issuing it (launch and torch overhead, plus the one
  synchronisation of the forward, which waits for the projection and the prefix sum);
* per stage (projection, binning, rasterisation; backward: rasterisation, projection), the wall
  time of the stage run alone between two synchronisations;
* ``device``: the summed time of the kernels the call ran on the GPU (``torch.profiler``, which
  sees Warp's kernels as well as torch's), and the ten most expensive ones.

When ``device`` is well below ``wall`` the GPU waits for the host: launch and glue costs, not the
kernels, bound the call. On the CPU everything is host time and the device columns are empty.

    python examples/benchmarks/profile_splat.py --device cuda --size 1920x1080 --count 100000
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import torch
import warp as wp

from monocloth_warp.data.files import atomic_write_bytes
from monocloth_warp.kernels import rasterize_gaussians
from monocloth_warp.kernels.reference.splat import random_scene

# the benchmark's scene conventions (this folder; also when run with ``python -P``)
sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_splat import GRAD_INPUTS, cotangents, leaves


def parse_args() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    p.add_argument("--size", default="1920x1080", help="WxH")
    p.add_argument("--count", type=int, default=100_000, help="number of Gaussians")
    p.add_argument("--repeats", type=int, default=20)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--backward-shapes",
        nargs="*",
        default="2x32 4x64 8x128 16x256 2x32n 4x64n 8x128n 16x256n 16x64n 2x32nf 16x256nf".split(),
        help="CUDA backward launch shapes to time, as ROWSxBATCH (rows of a tile per block, Gaussians per "
        "batch), then n for the warp-intrinsic sums (LaunchShape.native_sums), f for fast math",
    )
    p.add_argument("--out", default=None, help="write the results as JSON here")
    return p.parse_args()


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def timed(device: torch.device, fn, repeats: int, setup=lambda: None) -> dict:
    """Median wall and host (issue) time of ``fn(setup())`` in ms."""
    walls, hosts = [], []
    for _ in range(repeats + 2):
        state = setup()
        sync(device)
        t0 = time.perf_counter()
        fn(state)
        t1 = time.perf_counter()
        sync(device)
        t2 = time.perf_counter()
        walls.append(t2 - t0)
        hosts.append(t1 - t0)
    return {"wall_ms": 1e3 * statistics.median(walls[2:]), "host_ms": 1e3 * statistics.median(hosts[2:])}


def device_kernels(device: torch.device, fn, repeats: int, setup=lambda: None) -> dict:
    """Summed GPU kernel time per call and the ten most expensive kernels (``torch.profiler``)."""
    if device.type != "cuda":
        return {}
    from torch.profiler import ProfilerActivity, profile

    states = [setup() for _ in range(repeats)]
    sync(device)
    with profile(activities=[ProfilerActivity.CUDA]) as prof:
        for state in states:
            fn(state)
        sync(device)
    rows = []
    for event in prof.key_averages():
        total = getattr(event, "device_time_total", None)
        if total is None:
            total = getattr(event, "cuda_time_total", 0.0)
        if total > 0:
            rows.append({"kernel": event.key[:90], "calls": event.count / repeats, "ms": total / 1e3 / repeats})
    rows.sort(key=lambda r: -r["ms"])
    return {"device_ms": sum(r["ms"] for r in rows), "top": rows[:10]}


def stages(scene: dict, repeats: int) -> dict:
    """Each stage of a call alone (synchronised around it)."""
    from monocloth_warp.kernels.splat import _Project, _Rasterize
    from monocloth_warp.kernels.splat_bin import intersect_tiles

    device = scene["means"].device
    s = scene
    w, h = s["width"], s["height"]
    args = (s["means"], s["quats"], s["scales"], s["opacities"], s["viewmats"], s["Ks"], w, h, s["near"], s["far"])
    out = {}
    with torch.no_grad():
        out["project"] = timed(device, lambda _: _Project.apply(*args), repeats)
        m2d, conics, depths, radii, counts, records = _Project.apply(*args)
        out["bin"] = timed(device, lambda _: intersect_tiles(m2d, radii, depths, counts, w, h), repeats)
        isect = intersect_tiles(m2d, radii, depths, counts, w, h)
        raster_args = (m2d, conics, depths, s["opacities"], s["features"], None, records, isect, w, h)
        out["rasterize"] = timed(device, lambda _: _Rasterize.apply(*raster_args), repeats)
    return out


def backward_shapes(device, shapes: list[str], setup_backward, backward, repeats: int) -> list[dict]:
    """The backward timed with other launch shapes, and its gradients against the default shape's."""
    from monocloth_warp.kernels import splat_raster

    if device.type != "cuda" or not shapes:
        return []
    default = splat_raster.BACKWARD_CUDA

    def grads(shape):
        splat_raster.BACKWARD_CUDA = shape
        leaf, loss = setup_backward()
        loss.backward()
        return [leaf[name].grad for name in GRAD_INPUTS]

    rows = []
    try:
        want = grads(default)
        for text in shapes:
            numbers = text.rstrip("nf")
            flags = text[len(numbers) :]
            r, b = (int(v) for v in numbers.split("x"))
            shape = splat_raster.LaunchShape(rows=r, batch=b, native_sums="n" in flags, fast_math="f" in flags)
            got = grads(shape)
            err = max(
                float((g - w).abs().max() / w.abs().max().clamp_min(1e-30)) for g, w in zip(got, want, strict=True)
            )
            t = timed(device, backward, repeats, lambda: (setup_backward()[1],))
            rows.append({"shape": text, "wall_ms": t["wall_ms"], "max_rel_diff_vs_default": err})
    finally:
        splat_raster.BACKWARD_CUDA = default
    return rows


def main() -> None:
    args = parse_args()
    wp.config.log_level = wp.LOG_WARNING
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise SystemExit("--device cuda: torch sees no CUDA device")
    try:
        width, height = (int(v) for v in args.size.lower().split("x"))
    except ValueError:
        raise SystemExit(f"--size: expected WxH such as 1920x1080, got {args.size!r}") from None
    scene = random_scene(args.count, 1, width, height, seed=args.seed, dtype=torch.float32, device=device)
    scene.update(backgrounds=None, near=0.01, far=1e4)
    cot = cotangents(scene, args.seed)

    def forward(_):
        with torch.no_grad():
            rasterize_gaussians(**scene)

    def setup_leaves():
        leaf = leaves(scene)
        render, alpha, _, _ = rasterize_gaussians(**leaf)
        return leaf, (render * cot[0]).sum() + (alpha * cot[1]).sum()

    def setup_backward():
        return (setup_leaves()[1],)

    def backward(state):
        state[0].backward()

    forward(None)  # compile and load the kernels
    setup_backward()[0].backward()
    with torch.no_grad():
        isects = rasterize_gaussians(**scene)[3]["num_intersections"]
    result = {
        "device": torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu",
        "width": width,
        "height": height,
        "gaussians": args.count,
        "intersections": isects,
        "forward": timed(device, forward, args.repeats) | device_kernels(device, forward, args.repeats),
        "backward": timed(device, backward, args.repeats, setup_backward)
        | device_kernels(device, backward, args.repeats, setup_backward),
        "forward_stages": stages(scene, args.repeats),
        "backward_shapes": backward_shapes(device, args.backward_shapes, setup_leaves, backward, args.repeats),
    }
    print(f"{result['device']}  {width}x{height}  N={args.count}  intersections={isects}")
    for side in ("forward", "backward"):
        r = result[side]
        dev = f"  device {r['device_ms']:.3f}" if "device_ms" in r else ""
        print(f"{side:8s} wall {r['wall_ms']:.3f}  host {r['host_ms']:.3f}{dev}  (ms per call)")
        for row in r.get("top", []):
            print(f"    {row['ms']:8.3f} ms  ×{row['calls']:<4.1f} {row['kernel']}")
    for name, r in result["forward_stages"].items():
        print(f"stage {name:10s} wall {r['wall_ms']:.3f}  host {r['host_ms']:.3f}")
    for row in result["backward_shapes"]:
        diff = row["max_rel_diff_vs_default"]
        print(f"backward shape {row['shape']:7s} wall {row['wall_ms']:.3f}  grads vs default {diff:.1e}")
    if args.out:
        atomic_write_bytes(args.out, json.dumps(result, indent=2).encode())


if __name__ == "__main__":
    main()

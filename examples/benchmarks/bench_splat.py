"""Benchmark of ``rasterize_gaussians``: Warp against the torch reference (CPU) or gsplat (CUDA).

Same fixed random scene (``monocloth_warp.kernels.reference.splat.random_scene``) and constants for
both sides, measured side by side in one run; prints a table and writes JSON (``--out``).

CPU (default)::

    python examples/benchmarks/bench_splat.py            # 256², 512² × 10k, 50k Gaussians
    python examples/benchmarks/bench_splat.py --quick    # 128² and 256² × 2k, 10k (a few minutes)

The dense reference costs pixels × visible Gaussians pair evaluations, far too many to run whole at
these sizes on a CPU, so it is timed (best of 3) on a band of middle image rows holding at least
``--ref-pairs`` pairs and scaled by the ratio of pair counts: its cost is linear in them, and at that
size its fixed per-call cost (projecting all Gaussians) is a few percent, which the scaling slightly
overstates. The table marks these times as extrapolated. The band is also rendered by Warp and
compared with the reference (max |Δ| of render and alpha, smallest gradient cosine).

CUDA::

    python examples/benchmarks/bench_splat.py --device cuda --out bench_splat_cuda.json

runs 540×960 and 1080×1920 × 100k and 500k Gaussians against gsplat (``pip install gsplat``; it
JIT-compiles its CUDA sources on first use, which takes minutes) with CUDA-event timing, warm-up runs
and medians, and checks agreement: image PSNR between the two > 50 dB and gradient cosine > 0.99.
Without gsplat it times Warp alone and says so. Both sides render without a background, in float32.
gsplat clamps α at 0.999 where 3DGS and this package use 0.99; the scene's opacities stay below 0.95,
so the clamp never binds and the two renderers compute the same image.

Columns: ``isect`` tile–Gaussian intersections; ``gauss/px`` tile-list entries per pixel
(intersections × 256 / pixels), the number of Gaussians each pixel at most evaluates; times are
medians in ms (forward: one ``rasterize_gaussians`` call, projection and binning included; backward:
``loss.backward()`` alone); ``fwd ×``/``bwd ×`` the other side's time over Warp's (above 1: Warp faster).
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import platform
import statistics
import time
from collections.abc import Callable

import torch
import warp as wp

from monocloth_warp.data.files import atomic_write_bytes
from monocloth_warp.kernels import rasterize_gaussians
from monocloth_warp.kernels import reference as ref
from monocloth_warp.kernels.reference.splat import random_scene

GRAD_INPUTS = ("means", "quats", "scales", "opacities", "features")


def parse_args() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    p.add_argument("--quick", action="store_true", help="smaller CPU workloads (a few minutes in all)")
    p.add_argument("--sizes", nargs="+", default=None, help="image sizes as WxH (default depends on the device)")
    p.add_argument("--counts", nargs="+", type=int, default=None, help="numbers of Gaussians")
    p.add_argument("--cameras", type=int, default=1)
    p.add_argument("--repeats", type=int, default=None, help="timed runs per measurement (median reported)")
    p.add_argument("--warmup", type=int, default=None, help="untimed runs first (default: CPU 1, CUDA 3)")
    p.add_argument("--ref-pairs", type=float, default=8e6, help="CPU: pixel-Gaussian pairs the reference is timed on")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--plain",
        action="store_true",
        help="CUDA: the rasteriser with Warp's tile sums and exact math instead of the defaults' warp "
        "intrinsics and fast math (LaunchShape.native_sums, LaunchShape.fast_math)",
    )
    p.add_argument("--out", default=None, help="write the results as JSON here")
    return p.parse_args()


def defaults(args: argparse.Namespace) -> tuple[list[tuple[int, int]], list[int], int]:
    if args.device == "cuda":
        sizes, counts, repeats = ["960x540", "1920x1080"], [100_000, 500_000], 10
    elif args.quick:
        sizes, counts, repeats = ["128x128", "256x256"], [2_000, 10_000], 1
    else:
        sizes, counts, repeats = ["256x256", "512x512"], [10_000, 50_000], 1
    sizes = [tuple(int(v) for v in s.lower().split("x")) for s in (args.sizes or sizes)]
    return sizes, args.counts or counts, args.repeats or repeats


class Timer:
    """Median (or best) wall time of a callable: CUDA events on the GPU, perf_counter on the CPU."""

    def __init__(self, device: torch.device, warmup: int, repeats: int, reduce=statistics.median) -> None:
        self.cuda = device.type == "cuda"
        self.warmup, self.repeats, self.reduce = warmup, repeats, reduce

    def __call__(self, setup: Callable[[], object], fn: Callable[[object], None]) -> float:
        """Seconds for ``fn(setup())``, setup excluded."""
        times = []
        for i in range(self.warmup + self.repeats):
            state = setup()
            if self.cuda:
                start, end = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
                torch.cuda.synchronize()
                start.record()
                fn(state)
                end.record()
                torch.cuda.synchronize()
                elapsed = start.elapsed_time(end) / 1e3
            else:
                t0 = time.perf_counter()
                fn(state)
                elapsed = time.perf_counter() - t0
            if i >= self.warmup:
                times.append(elapsed)
        return self.reduce(times)


def leaves(scene: dict) -> dict:
    out = dict(scene)
    for name in GRAD_INPUTS:
        out[name] = scene[name].detach().clone().requires_grad_()
    return out


def cotangents(scene: dict, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    c, h, w, d = scene["viewmats"].shape[0], scene["height"], scene["width"], scene["features"].shape[1]
    dev = scene["means"].device
    return (
        torch.randn(c, h, w, d, generator=gen).to(dev, scene["means"].dtype),
        torch.randn(c, h, w, 1, generator=gen).to(dev, scene["means"].dtype),
    )


def measure(render: Callable[[dict], tuple], scene: dict, cot, timer: Timer) -> dict:
    """Forward and backward medians of ``render(args) -> (image, alpha)``, plus one run's outputs and grads."""

    def forward(_):
        with torch.no_grad():
            render(scene)

    def setup_backward():
        args = leaves(scene)
        image, alpha = render(args)
        return args, (image * cot[0]).sum() + (alpha * cot[1]).sum()

    t_fwd = timer(lambda: None, forward)
    t_bwd = timer(setup_backward, lambda state: state[1].backward())
    args, loss = setup_backward()
    loss.backward()
    with torch.no_grad():
        image, alpha = render(scene)
    return {
        "forward_s": t_fwd,
        "backward_s": t_bwd,
        "image": image,
        "alpha": alpha,
        "grads": {k: args[k].grad for k in GRAD_INPUTS},
    }


def warp_render(args: dict) -> tuple[torch.Tensor, torch.Tensor]:
    render, alpha, _, _ = rasterize_gaussians(**args)
    return render, alpha


def reference_render(args: dict) -> tuple[torch.Tensor, torch.Tensor]:
    render, alpha, _, _ = ref.rasterize_gaussians(**args)
    return render, alpha


def gsplat_render(args: dict) -> tuple[torch.Tensor, torch.Tensor]:
    import gsplat

    render, alpha, _ = gsplat.rasterization(
        args["means"],
        args["quats"],
        args["scales"],
        args["opacities"],
        args["features"],
        args["viewmats"],
        args["Ks"],
        args["width"],
        args["height"],
        near_plane=args["near"],
        far_plane=args["far"],
        eps2d=0.3,
        packed=False,
        tile_size=16,
        rasterize_mode="classic",
        render_mode="RGB",
    )
    return render, alpha


def psnr(a: torch.Tensor, b: torch.Tensor) -> float:
    mse = float(((a.double() - b.double()) ** 2).mean())
    return 999.0 if mse == 0 else 10 * math.log10(1.0 / mse)  # 999: identical images


def cosine(a: torch.Tensor, b: torch.Tensor) -> float:
    a, b = a.double().flatten(), b.double().flatten()
    return float(torch.dot(a, b) / (a.norm() * b.norm()).clamp_min(1e-300))


def band(scene: dict, rows: int) -> dict:
    """The scene seen through the middle ``rows`` image rows (same cameras, cropped intrinsics)."""
    out = dict(scene)
    y0 = (scene["height"] - rows) // 2
    out["Ks"] = scene["Ks"].clone()
    out["Ks"][:, 1, 2] -= y0
    out["height"] = rows
    return out


def visible_pairs(scene: dict) -> int:
    """Pixel–Gaussian pairs the dense reference evaluates for ``scene``."""
    with torch.no_grad():
        _, _, _, meta = rasterize_gaussians(**scene)
    visible = int((meta["radii"] > 0).any(-1).sum())
    return visible * scene["height"] * scene["width"]


def band_rows(scene: dict, pairs: int) -> int:
    """The fewest middle rows (doubling) whose band makes the reference evaluate at least ``pairs`` pairs."""
    rows = 1
    while rows < scene["height"] and visible_pairs(band(scene, rows)) < pairs:
        rows *= 2
    return min(rows, scene["height"])


def cpu_row(scene: dict, timer: Timer, ref_pairs: int, seed: int) -> dict:
    cot = cotangents(scene, seed)
    warp = measure(warp_render, scene, cot, timer)
    full = visible_pairs(scene)
    rows = band_rows(scene, ref_pairs)
    crop = band(scene, rows)
    crop_cot = (cot[0][:, :rows].contiguous(), cot[1][:, :rows].contiguous())
    # best of 3 for the reference: on a shared machine this favours it, so the speed-up is a lower bound
    reference = measure(reference_render, crop, crop_cot, Timer(scene["means"].device, 1, 3, min))
    warp_crop = measure(warp_render, crop, crop_cot, Timer(scene["means"].device, 0, 1))
    pairs = visible_pairs(crop)
    return {
        "warp_forward_ms": 1e3 * warp["forward_s"],
        "warp_backward_ms": 1e3 * warp["backward_s"],
        "other": "torch reference" if rows == scene["height"] else "torch reference (extrapolated)",
        "other_forward_ms": 1e3 * reference["forward_s"] * full / pairs,
        "other_backward_ms": 1e3 * reference["backward_s"] * full / pairs,
        "reference_band": {
            "rows": rows,
            "pairs": pairs,
            "forward_ms": 1e3 * reference["forward_s"],
            "backward_ms": 1e3 * reference["backward_s"],
        },
        "reference_pairs_full": full,
        "check": {
            "max_abs_render": float((warp_crop["image"] - reference["image"]).abs().max()),
            "max_abs_alpha": float((warp_crop["alpha"] - reference["alpha"]).abs().max()),
            "grad_cosine_min": min(cosine(warp_crop["grads"][k], reference["grads"][k]) for k in GRAD_INPUTS),
        },
    }


def cuda_row(scene: dict, timer: Timer, seed: int, have_gsplat: bool) -> dict:
    cot = cotangents(scene, seed)
    warp = measure(warp_render, scene, cot, timer)
    row = {"warp_forward_ms": 1e3 * warp["forward_s"], "warp_backward_ms": 1e3 * warp["backward_s"]}
    if not have_gsplat:
        return row | {"other": "gsplat not installed"}
    try:
        other = measure(gsplat_render, scene, cot, timer)
    except Exception as error:  # gsplat's JIT build needs nvcc and a matching toolkit; report, go on
        return row | {"other": f"gsplat failed: {type(error).__name__}: {error}"[:300]}
    cosines = {k: cosine(warp["grads"][k], other["grads"][k]) for k in GRAD_INPUTS}
    check = {
        "psnr_render_db": psnr(warp["image"], other["image"]),
        "psnr_alpha_db": psnr(warp["alpha"], other["alpha"]),
        "grad_cosine": cosines,
    }
    check["ok"] = bool(min(check["psnr_render_db"], check["psnr_alpha_db"]) > 50 and min(cosines.values()) > 0.99)
    return row | {
        "other": f"gsplat {__import__('gsplat').__version__}",
        "other_forward_ms": 1e3 * other["forward_s"],
        "other_backward_ms": 1e3 * other["backward_s"],
        "check": check,
    }


def fmt(v, spec=".1f") -> str:
    return "—" if v is None else format(v, spec)


def main() -> None:
    args = parse_args()
    wp.config.log_level = wp.LOG_WARNING
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise SystemExit("--device cuda: torch sees no CUDA device")
    sizes, counts, repeats = defaults(args)
    if args.plain:
        from dataclasses import replace

        from monocloth_warp.kernels import splat_raster

        plain = dict(native_sums=False, fast_math=False)
        splat_raster.FORWARD_CUDA = replace(splat_raster.FORWARD_CUDA, **plain)
        splat_raster.BACKWARD_CUDA = replace(splat_raster.BACKWARD_CUDA, **plain)
    warmup = args.warmup if args.warmup is not None else (3 if device.type == "cuda" else 1)
    timer = Timer(device, warmup, repeats)
    have_gsplat = False
    if device.type == "cuda":
        try:
            import gsplat  # noqa: F401

            have_gsplat = True
        except ImportError:
            print("gsplat is not installed: timing Warp alone (pip install gsplat to compare)")
    rows = []
    for width, height in sizes:
        for count in counts:
            scene = random_scene(count, args.cameras, width, height, seed=args.seed, dtype=torch.float32, device=device)
            scene["backgrounds"] = None
            scene.update(near=0.01, far=1e4)
            with torch.no_grad():
                _, _, _, meta = rasterize_gaussians(**scene)
            pixels = args.cameras * width * height
            row = {
                "width": width,
                "height": height,
                "gaussians": count,
                "cameras": args.cameras,
                "intersections": meta["num_intersections"],
                "gaussians_per_pixel": meta["num_intersections"] * 256 / pixels,
            }
            if device.type == "cuda":
                row |= cuda_row(scene, timer, args.seed, have_gsplat)
            else:
                row |= cpu_row(scene, timer, int(args.ref_pairs), args.seed)
            for side in ("forward", "backward"):
                other = row.get(f"other_{side}_ms")
                row[f"{side}_speedup"] = None if other is None else other / row[f"warp_{side}_ms"]
            rows.append(row)
            print(
                f"{width}x{height} N={count}: warp fwd {row['warp_forward_ms']:.1f} ms, "
                f"bwd {row['warp_backward_ms']:.1f} ms; {row['other']}: fwd {fmt(row.get('other_forward_ms'))} ms, "
                f"bwd {fmt(row.get('other_backward_ms'))} ms; check {row.get('check')}",
                flush=True,
            )
    device_name = torch.cuda.get_device_name(device) if device.type == "cuda" else platform.processor() or "cpu"
    print()
    print(f"rasterize_gaussians, {device_name}, torch {torch.__version__}, warp {wp.__version__}")
    header = (
        "| size | N | isect | gauss/px | warp fwd ms | warp bwd ms | vs | other fwd ms | other bwd ms | fwd × | bwd × |"
    )
    print(header)
    print("|" + "---|" * (header.count("|") - 1))
    for r in rows:
        print(
            f"| {r['width']}×{r['height']} | {r['gaussians']} | {r['intersections']} | {r['gaussians_per_pixel']:.1f} "
            f"| {r['warp_forward_ms']:.1f} | {r['warp_backward_ms']:.1f} | {r['other']} "
            f"| {fmt(r.get('other_forward_ms'))} | {fmt(r.get('other_backward_ms'))} "
            f"| {fmt(r['forward_speedup'], '.2f')} | {fmt(r['backward_speedup'], '.2f')} |"
        )
    if args.out:
        result = {
            "benchmark": "rasterize_gaussians",
            "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "device": device_name,
            "torch": torch.__version__,
            "warp": wp.__version__,
            "repeats": repeats,
            "warmup": warmup,
            "plain": args.plain,
            "rows": rows,
        }
        atomic_write_bytes(args.out, json.dumps(result, indent=2).encode())
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

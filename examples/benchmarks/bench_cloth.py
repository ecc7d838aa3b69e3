"""Cloth benchmark: XPBD solver frames/s for a ~10k-vertex dress, and the cloth energies against torch.

    python examples/benchmarks/bench_cloth.py [--device cpu|cuda] [--frames 30] [--verts 10000]

Part 1 simulates a dress on the walking proxy body (tests/cloth/proxy_body.py) at 30 fps and reports
frames/s and milliseconds per frame and per substep. Part 2 times each differentiable energy (forward
and backward, float32, median of interleaved calls) on the same garment against plain torch, side by
side in this run: the pure-torch reference of the same name, except for the cotangent energy (its
reference is a dense Python-loop oracle; the baseline is the same math with a prebuilt sparse
Laplacian) and collision (the reference is a brute-force oracle over every body face, so it runs on
400 points only).
Prints a table and writes JSON (atomically) to ``--out``.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import platform
import statistics
import sys
import time
from pathlib import Path

import torch
import warp as wp

import monocloth_warp.kernels as K
import monocloth_warp.kernels.reference as R
from monocloth_warp.cloth import ClothSolver, ClothSolverConfig, make_dress
from monocloth_warp.data.files import atomic_write_bytes

ROOT = Path(__file__).resolve().parents[2]


def load_proxy():
    """The procedural test body (until the real body model is wired in)."""
    spec = importlib.util.spec_from_file_location("proxy_body", ROOT / "tests" / "cloth" / "proxy_body.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def dress_with_about(body, verts: int):
    """A dress whose vertex count is close to ``verts`` (the spacing is solved for in two rounds)."""
    spacing = 0.02
    for _ in range(2):
        garment = make_dress(body, spacing=spacing)
        spacing *= (garment.verts.shape[0] / verts) ** 0.5
    return make_dress(body, spacing=spacing), spacing


def bench_solver(garment, body, proxy, device: torch.device, frames: int, config: ClothSolverConfig) -> dict:
    transforms = proxy.walk(frames + 5, fps=config.fps)
    bodies = proxy.pose(body, transforms).to(device)
    targets = garment.pin_targets(transforms).to(device)
    solver = ClothSolver(
        garment.verts.to(device),
        garment.faces.to(device),
        bodies[0],
        body.faces.to(device),
        garment.pinned.to(device),
        targets[0],
        config,
    )
    for t in range(1, 5):  # warm-up: kernel compilation and first-touch allocations
        solver.step(bodies[t], targets[t])
    sync(device)
    start = time.perf_counter()
    for t in range(5, frames + 5):
        out = solver.step(bodies[t], targets[t])
    sync(device)
    elapsed = time.perf_counter() - start
    if not bool(torch.isfinite(out).all()):
        raise RuntimeError("the simulation produced non-finite positions")
    stretch_colours, bend_colours = solver.num_colours
    return {
        "frames": frames,
        "seconds": elapsed,
        "fps": frames / elapsed,
        "ms_per_frame": 1e3 * elapsed / frames,
        "ms_per_substep": 1e3 * elapsed / (frames * config.substeps),
        "stretch_colours": stretch_colours,
        "bend_colours": bend_colours,
    }


def time_pair(fns: dict, device: torch.device, repeats: int) -> dict[str, float]:
    """Median seconds per call of each function, calls interleaved so that load on a shared machine hits both."""
    for fn in fns.values():
        fn()
    samples: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            sync(device)
            start = time.perf_counter()
            fn()
            sync(device)
            samples[name].append(time.perf_counter() - start)
    return {k: statistics.median(v) for k, v in samples.items()}


def bench_energies(garment, body, device: torch.device, repeats: int) -> list[dict]:
    faces = garment.faces.to(device)
    rest = garment.verts.to(device)
    gen = torch.Generator().manual_seed(0)
    x = (garment.verts + 0.01 * torch.randn(garment.verts.shape, generator=gen)).to(device)
    window = torch.stack([x, x + 0.001, x + 0.003])[None]
    probe = x[:: max(1, x.shape[0] // 400)]  # the reference collision is brute force: keep it small
    body_verts, body_faces = body.verts.to(device), body.faces.to(device)

    def x_req() -> torch.Tensor:
        return x.clone().requires_grad_(True)

    cotangent = _sparse_cotangent(faces, rest)
    cases = {
        "stretch_energy": (lambda m: m.stretch_energy(x_req(), faces, rest)),
        "dihedral_bending_energy": (lambda m: m.dihedral_bending_energy(x_req(), faces, rest)),
        # The reference builds a dense V×V Laplacian in Python loops (clarity, tiny meshes); the fair torch
        # baseline is the same energy with a prebuilt sparse Laplacian.
        "cotangent_bending_energy": (
            lambda m: m.cotangent_bending_energy(x_req(), faces, rest) if m is K else cotangent(x_req())
        ),
        "inertia_energy": (lambda m: m.inertia_energy(window.clone().requires_grad_(True), faces, rest, dt=1 / 30)),
        "body_collision_energy (400 pts)": (
            lambda m: m.body_collision_energy(probe.clone().requires_grad_(True), body_verts, body_faces)
        ),
    }
    rows = []
    for name, make in cases.items():
        timings = time_pair(
            {"warp": lambda make=make: make(K).sum().backward(), "torch": lambda make=make: make(R).sum().backward()},
            device,
            repeats,
        )
        rows.append(
            {
                "op": name,
                "warp_ms": 1e3 * timings["warp"],
                "torch_ms": 1e3 * timings["torch"],
                "speedup": timings["torch"] / timings["warp"],
            }
        )
    return rows


def _sparse_cotangent(faces: torch.Tensor, rest: torch.Tensor):
    """``x -> E [V]``: the cotangent bending energy in plain torch with a prebuilt sparse Laplacian."""
    from monocloth_warp.kernels.cloth_rest import cotangent_laplacian_csr, voronoi_areas

    offsets, cols, weights, diag = cotangent_laplacian_csr(faces, rest)
    n = rest.shape[0]
    rows = torch.repeat_interleave(torch.arange(n, device=rest.device), (offsets[1:] - offsets[:-1]).long())
    index = torch.cat([torch.stack([rows, cols.long()]), torch.arange(n, device=rest.device).expand(2, n)], 1)
    lap = torch.sparse_coo_tensor(index, torch.cat([weights, diag]), (n, n), check_invariants=False).coalesce()
    areas = voronoi_areas(faces, rest)
    rest_term = lap @ rest

    def energy(x: torch.Tensor) -> torch.Tensor:
        return 0.5 * (lap @ x - rest_term).square().sum(-1) / areas

    return energy


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu", help="cpu or cuda[:i]")
    parser.add_argument("--frames", type=int, default=30, help="timed frames")
    parser.add_argument("--verts", type=int, default=10000, help="target garment vertex count")
    parser.add_argument("--repeats", type=int, default=7, help="timed calls per energy (the median is reported)")
    parser.add_argument("--out", type=Path, default=None, help="JSON path (default runs/bench_cloth_<device>.json)")
    args = parser.parse_args(argv)
    wp.config.log_level = wp.LOG_WARNING
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        print("CUDA is not available", file=sys.stderr)
        return 2
    torch.manual_seed(0)
    proxy = load_proxy()
    body = proxy.proxy_body(cell=0.012)
    garment, spacing = dress_with_about(body, args.verts)
    config = ClothSolverConfig()
    solver = bench_solver(garment, body, proxy, device, args.frames, config)
    energies = bench_energies(garment, body, device, args.repeats)

    name = torch.cuda.get_device_name(device) if device.type == "cuda" else platform.processor() or platform.machine()
    print(f"device: {device} ({name}), torch {torch.__version__}, warp {wp.__version__}")
    print(
        f"garment: dress, {garment.verts.shape[0]} vertices, {garment.faces.shape[0]} faces, spacing {spacing:.4f} m; "
        f"body: {body.verts.shape[0]} vertices, {body.faces.shape[0]} faces"
    )
    print(
        f"solver: {config.substeps} substeps × {config.iterations} symmetric pass(es) at {config.fps:g} fps, "
        f"{solver['stretch_colours']} + {solver['bend_colours']} constraint colours"
    )
    print(f"\n{'solver':<34} {'frames/s':>10} {'ms/frame':>10} {'ms/substep':>11}")
    print(
        f"{'walk, dress':<34} {solver['fps']:>10.2f} {solver['ms_per_frame']:>10.1f} {solver['ms_per_substep']:>11.2f}"
    )
    print(f"\n{'energy (forward + backward)':<34} {'warp ms':>10} {'torch ms':>10} {'speed-up':>11}")
    for row in energies:
        print(f"{row['op']:<34} {row['warp_ms']:>10.3f} {row['torch_ms']:>10.3f} {row['speedup']:>10.1f}×")
    payload = {
        "benchmark": "bench_cloth",
        "device": str(device),
        "device_name": name,
        "torch": torch.__version__,
        "warp": wp.__version__,
        "garment": {
            "name": "dress",
            "verts": garment.verts.shape[0],
            "faces": garment.faces.shape[0],
            "spacing": spacing,
        },
        "body": {"verts": body.verts.shape[0], "faces": body.faces.shape[0]},
        "config": {k: getattr(config, k) for k in config.__dataclass_fields__},
        "solver": solver,
        "energies": energies,
        "date": time.strftime("%Y-%m-%d"),
    }
    out = args.out or ROOT / "runs" / f"bench_cloth_{device.type}.json"
    atomic_write_bytes(out, json.dumps(payload, indent=2).encode())
    print(f"\nwrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

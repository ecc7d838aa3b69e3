"""Ray-caster throughput and synthetic-subject generation time (monocloth_warp.data).

Renders a ~25k-triangle scene (a textured body-sized tube and a skirt) at 384² with several shading
settings, side by side in one run, and times writing a complete synthetic subject (RGB, masks,
labels, normals, depth, meshes, novel views) to extrapolate the default subject's generation time.
Prints a table and writes JSON.

    python examples/benchmarks/raycast.py [--device cpu|cuda] [--size 384] [--frames 12] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import tempfile
import time
from pathlib import Path

import torch
import warp as wp

from monocloth_warp.data import Body, CameraPath, intrinsics_from_fov, look_at
from monocloth_warp.data.files import atomic_write_bytes
from monocloth_warp.kernels.raycast import RayCaster, RenderMesh, Shading
from monocloth_warp.synth import SynthConfig, SynthMesh, synthesize_subject, textures
from monocloth_warp.synth.shapes import tube


def scene(frames: int) -> list[SynthMesh]:
    """About 25k triangles: a 1.7 m tube body (16k) and a flaring skirt (9k), turning over ``frames``."""
    heights = torch.linspace(0.0, 1.7, 126)
    radii = 0.13 + 0.03 * torch.sin(heights * 5.0)
    bv, bf, buv, buvf = tube(radii, heights, 64, cap=True)
    gh = torch.linspace(0.45, 1.05, 71)
    gv, gf, guv, guvf = tube(0.34 - 0.3 * (gh - 0.45), gh, 64)
    out = []
    for name, label, v, f, uv, uvf, tex in (
        ("body", "body", bv, bf, buv, buvf, textures.skin((512, 512))),
        ("garment", "full_garment", gv, gf, guv, guvf, textures.floral_print((512, 512))),
    ):
        verts = []
        for i in range(frames):
            a = 2 * math.pi * i / max(frames, 1)
            rot = torch.tensor([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])
            verts.append(v @ rot.T)
        out.append(SynthMesh(name, label, torch.stack(verts), f, tex, uv, uvf))
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--size", type=int, default=384)
    parser.add_argument("--frames", type=int, default=12, help="frames of the timed synthetic subject")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--json", default="raycast_benchmark.json")
    args = parser.parse_args(argv)
    wp.config.log_level = wp.LOG_WARNING
    device = torch.device(args.device)
    meshes = scene(args.frames)
    triangles = sum(int(m.faces.shape[0]) for m in meshes)
    render_meshes = [RenderMesh(m.faces, 1 + k, m.texture, m.uvs, m.uv_faces) for k, m in enumerate(meshes)]
    caster = RayCaster(render_meshes, device)
    caster.set_vertices([m.verts[0] for m in meshes])
    s = args.size
    K, vm = intrinsics_from_fov(40.0, s, s), look_at((0.0, 1.0, 3.2), (0.0, 0.85, 0.0))
    settings = {
        "no shadows": Shading(shadow_samples=0),
        "1 shadow ray": Shading(shadow_samples=1),
        "4 shadow rays": Shading(shadow_samples=4),
        "2x2 supersampling + 1 shadow ray": Shading(shadow_samples=1, supersample=2),
    }
    rows = []
    for name, shading in settings.items():
        caster.render(K, vm, s, s, shading)  # compile / warm up
        if device.type == "cuda":
            torch.cuda.synchronize()
        t = time.perf_counter()
        for _ in range(args.repeats):
            out = caster.render(K, vm, s, s, shading)
        if device.type == "cuda":
            torch.cuda.synchronize()
        seconds = (time.perf_counter() - t) / args.repeats
        rows.append({"setting": name, "ms_per_render": 1e3 * seconds, "renders_per_s": 1.0 / seconds})
    t = time.perf_counter()
    for i in range(args.frames):
        caster.set_vertices([m.verts[i] for m in meshes])
    refit_ms = 1e3 * (time.perf_counter() - t) / args.frames
    coverage = float(out.mask.float().mean())

    config = SynthConfig(width=s, height=s, camera=CameraPath("static", distance=3.2, height=1.0), test_fraction=0.2)
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        synthesize_subject(Path(tmp) / "s", meshes, config, poses={}, body=Body("benchmark"), device=device)
        synth_s = time.perf_counter() - t
    renders = args.frames + config.novel_views * round(config.test_fraction * args.frames)
    per_frame = synth_s / args.frames
    base = rows[0]["ms_per_render"]
    print(f"ray caster on {device} ({platform.processor() or platform.machine()}), {s}x{s}, {triangles} triangles, "
          f"{100 * coverage:.0f}% of pixels covered")  # fmt: skip
    print(f"{'setting':<36}{'ms/render':>12}{'renders/s':>12}{'vs no shadows':>15}")
    for r in rows:
        ratio = r["ms_per_render"] / base
        print(f"{r['setting']:<36}{r['ms_per_render']:>12.1f}{r['renders_per_s']:>12.1f}{ratio:>14.2f}x")
    print(f"BVH refit per frame: {refit_ms:.1f} ms")
    print(f"synthesize_subject: {args.frames} frames + novel views ({renders} renders, PNG/PLY writes included) "
          f"in {synth_s:.1f} s = {per_frame:.2f} s per frame -> 150 frames ~ {150 * per_frame:.0f} s "
          f"(rendering only; the cloth simulation is extra)")  # fmt: skip
    result = {
        "device": str(device),
        "size": s,
        "triangles": triangles,
        "coverage": coverage,
        "settings": rows,
        "refit_ms": refit_ms,
        "synth": {"frames": args.frames, "renders": renders, "seconds": synth_s, "projected_150_s": 150 * per_frame},
        "torch": torch.__version__,
        "warp": wp.__version__,
    }
    atomic_write_bytes(Path(args.json), json.dumps(result, indent=1).encode())
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

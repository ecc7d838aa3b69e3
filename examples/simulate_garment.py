"""Simulate a garment on a moving body with the Warp XPBD solver and save a PNG strip of frames.

    python examples/simulate_garment.py [--garment dress] [--motion walk] [--frames 90] [--panels 6]
                                        [--device cpu|cuda] [--out runs/dress_walk.png] [--save-frames]

The body is the procedural proxy (tests/cloth/proxy_body.py) until the real body model is wired in:
everything the rest of the script needs comes from ``body_and_motion`` — a ``BodyDescription`` in
the project frame and ``[T, J, 4, 4]`` bone transforms — so swapping in another body touches only
that function. With ``--save-frames`` the garment and body vertices of every frame are also written
next to the PNG as ``.npz``.
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import time
from pathlib import Path

import numpy as np
import torch
import warp as wp

from monocloth_warp.atomic import write_npz, write_png
from monocloth_warp.cloth import BodyDescription, ClothSolverConfig, make_garment, simulate
from monocloth_warp.cloth.garments import GARMENTS
from monocloth_warp.kernels import body_signed_distance, skin_points
from monocloth_warp.synth.preview import render_strip

ROOT = Path(__file__).resolve().parents[1]


def body_and_motion(motion: str, frames: int, fps: float) -> tuple[BodyDescription, torch.Tensor]:
    """The body in its canonical pose and its bone transforms per frame (frame 0 should be near rest)."""
    spec = importlib.util.spec_from_file_location("proxy_body", ROOT / "tests" / "cloth" / "proxy_body.py")
    proxy = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(proxy)
    body = proxy.proxy_body(cell=0.015)
    transforms = proxy.walk(frames, fps) if motion == "walk" else proxy.fast_motion(frames, fps)
    return body, transforms


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--garment", default="dress", choices=sorted(GARMENTS))
    parser.add_argument("--motion", default="walk", choices=["walk", "fast"])
    parser.add_argument("--frames", type=int, default=90)
    parser.add_argument("--panels", type=int, default=6, help="frames shown in the strip")
    parser.add_argument("--settle", type=int, default=30, help="frames on the still first pose before the motion")
    parser.add_argument("--spacing", type=float, default=0.015, help="garment edge length, metres")
    parser.add_argument("--device", default="cpu", help="cpu or cuda[:i]")
    parser.add_argument("--out", type=Path, default=None, help="PNG path (default runs/<garment>_<motion>.png)")
    parser.add_argument("--save-frames", action="store_true", help="also write the simulated frames as .npz")
    args = parser.parse_args(argv)
    wp.config.log_level = wp.LOG_WARNING
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        print("CUDA is not available", file=sys.stderr)
        return 2
    if args.frames < 2 or args.panels < 1 or args.settle < 0:
        parser.error("--frames must be at least 2, --panels at least 1 and --settle at least 0")
    config = ClothSolverConfig()
    body, transforms = body_and_motion(args.motion, args.frames, config.fps)
    garment = make_garment(args.garment, body, spacing=args.spacing)
    # Let the garment settle on the still first pose; those frames are simulated but not shown.
    transforms = torch.cat([transforms[:1].expand(args.settle, -1, -1, -1), transforms])
    bodies = skin_points(body.verts, transforms.to(body.verts), body.skin_weights)[0]
    start = time.perf_counter()
    frames = simulate(
        garment.verts.to(device),
        garment.faces.to(device),
        bodies.to(device),
        body.faces.to(device),
        garment.pinned.to(device),
        garment.pin_targets(transforms).to(device),
        config,
    ).cpu()[args.settle :]
    elapsed = time.perf_counter() - start
    bodies = bodies[args.settle :]
    depth = float((-body_signed_distance(frames, bodies, body.faces)).clamp_min(0).max())
    total = args.frames + args.settle - 1
    print(
        f"{args.garment}: {garment.verts.shape[0]} vertices, {total} frames in {elapsed:.1f} s "
        f"({total / elapsed:.1f} frames/s on {device}); deepest penetration {1e3 * depth:.1f} mm"
    )
    shown = np.linspace(0, args.frames - 1, args.panels).round().astype(int)
    strip = render_strip(
        [[(bodies[t], body.faces, (0.86, 0.72, 0.62)), (frames[t], garment.faces, (0.25, 0.42, 0.78))] for t in shown]
    )
    out = args.out or ROOT / "runs" / f"{args.garment}_{args.motion}.png"
    write_png(out, strip)
    print(f"wrote {out} (frames {', '.join(str(t) for t in shown)})")
    if args.save_frames:
        npz = Path(out).with_suffix(".npz")
        arrays = {
            "garment": frames.numpy(),
            "garment_faces": garment.faces.numpy(),
            "body": bodies.numpy(),
            "body_faces": body.faces.numpy(),
            "uvs": garment.uvs.numpy(),
            "uv_faces": garment.uv_faces.numpy(),
        }
        write_npz(npz, arrays, compress=True)
        print(f"wrote {npz}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

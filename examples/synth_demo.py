"""Render a small synthetic subject from procedural shapes and write its contact sheet.

A stand-in figure (tube limbs and torso, a head with painted eyes, brows and lips, hands with
fingernails) wears a flaring striped skirt that sways as the figure turns in front of a static
camera. Everything goes through the same path as the default subject: textures baked by 3D
position, the Warp ray caster, ``synthesize_subject`` and ``load_subject``.

    python examples/synth_demo.py [--out runs/synth_demo] [--size 256] [--frames 40] [--device cpu]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch
import warp as wp

from monocloth_warp.data import Body, CameraPath, contact_sheet, load_subject
from monocloth_warp.kernels.raycast import Shading
from monocloth_warp.kernels.uvbake import uv_positions
from monocloth_warp.synth import SynthConfig, SynthMesh, synthesize_subject, textures
from monocloth_warp.synth.shapes import tube

HEAD_Y, HEAD_R = 1.58, 0.1


def part(radii, heights, segments, offset=(0.0, 0.0, 0.0), cap=True):
    v, f, uv, uvf = tube(radii, heights, segments, cap=cap)
    return v + torch.tensor(offset), f, uv, uvf


def figure():
    """(name, verts, faces, uvs, uv_faces, texture) of each body part, in the rest pose."""
    skin_tex = textures.skin((256, 256), "medium", seed=1)
    parts = []
    for side in (-1.0, 1.0):
        parts.append(
            (f"leg{int(side)}", *part([0.06, 0.075, 0.075], [0.0, 0.45, 0.85], 20, (0.09 * side, 0, 0)), skin_tex)
        )
        parts.append(
            (f"arm{int(side)}", *part([0.035, 0.04, 0.05], [0.72, 1.0, 1.38], 16, (0.3 * side, 0, 0)), skin_tex)
        )
    parts.append(("torso", *part([0.15, 0.14, 0.17, 0.12], [0.8, 1.0, 1.3, 1.42], 32), skin_tex))
    heights = np.linspace(-HEAD_R, HEAD_R, 40)
    radii = np.sqrt(np.maximum(HEAD_R**2 - heights**2, 1e-6)) * (1 - 0.12 * np.clip(-heights / HEAD_R, 0, 1))
    hv, hf, huv, huvf = part(radii, heights + HEAD_Y, 64, cap=False)
    head = textures.HeadFrame(centre=(0.0, HEAD_Y, 0.0), radius=HEAD_R)
    head_tex = textures.body_texture(hv, hf, huv, huvf, head=head, size=(512, 256), seed=1)
    parts.append(("head", hv, hf, huv, huvf, head_tex))
    for side in (-1.0, 1.0):
        v, f, uv, uvf = part([0.02, 0.028, 0.03], [0.58, 0.66, 0.73], 24, (0.3 * side, 0, 0))
        pos, covered = uv_positions(v, f, uv, uvf, (256, 256))
        tips = np.array([[0.3 * side + dx, 0.585, 0.012] for dx in (-0.012, -0.004, 0.004, 0.012)])
        down = np.tile([0.0, -1.0, 0.0], (4, 1))
        tex = textures.skin((256, 256), "medium", seed=2)
        textures.paint_hands(tex, pos, covered, tips, down, np.tile([0.0, 0.0, 1.0], (4, 1)))
        parts.append((f"hand{int(side)}", v, f, uv, uvf, tex))
    return parts


def rotate_y(v: torch.Tensor, angle: float) -> torch.Tensor:
    c, s = math.cos(angle), math.sin(angle)
    return v @ torch.tensor([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]).T


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="runs/synth_demo")
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--frames", type=int, default=40)
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args(argv)
    wp.config.log_level = wp.LOG_WARNING
    n = args.frames
    turn = [1.2 * math.sin(2 * math.pi * i / n) for i in range(n)]
    meshes = []
    for name, v, f, uv, uvf, tex in figure():
        verts = torch.stack([rotate_y(v, a) for a in turn])
        meshes.append(SynthMesh(name, "body", verts, f, tex, uv, uvf, save=False))
    sv, sf, suv, suvf = tube([0.3, 0.22, 0.17], [0.42, 0.8, 1.05], 48, cap=False)
    skirt = []
    for i, a in enumerate(turn):
        # The hem lags the turn and flares with the angular velocity: secondary motion.
        velocity = turn[i] - turn[i - 1] if i else 0.0
        lag = -2.0 * velocity * (1.05 - sv[:, 1:2]) / 0.63
        flare = 1.0 + 0.8 * abs(velocity) * (1.05 - sv[:, 1:2])
        swung = torch.cat([sv[:, :1] * flare, sv[:, 1:2], sv[:, 2:] * flare], 1)
        c, s = torch.cos(lag), torch.sin(lag)
        x, z = swung[:, :1], swung[:, 2:]
        skirt.append(rotate_y(torch.cat([c * x + s * z, swung[:, 1:2], -s * x + c * z], 1), a))
    skirt_tex = textures.stripes((256, 256), colors=((0.55, 0.08, 0.12), (0.95, 0.92, 0.85)), period=32, vertical=True)
    meshes.append(SynthMesh("garment", "full_garment", torch.stack(skirt), sf, skirt_tex, suv, suvf))
    config = SynthConfig(
        width=args.size,
        height=args.size,
        camera=CameraPath("static", distance=2.6, height=1.1, fov_y_deg=45.0),
        shading=Shading(shadow_samples=2, supersample=2),
    )
    poses = {"turn": torch.tensor(turn, dtype=torch.float64)[:, None]}
    start = time.perf_counter()
    path = synthesize_subject(args.out, meshes, config, poses=poses, body=Body("procedural"), overwrite=True,
                              device=args.device)  # fmt: skip
    seconds = time.perf_counter() - start
    subject = load_subject(path)
    sheet = Path(args.out).with_name(Path(args.out).name + "_contact_sheet.png")
    contact_sheet(subject, path=sheet)
    print(
        f"wrote {path} ({n} frames, {len(subject.novel_views)} novel views) in {seconds:.1f} s; contact sheet {sheet}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())

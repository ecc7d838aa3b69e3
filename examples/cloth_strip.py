"""A PNG strip of a simulated dress on the walking Anny body, ray-cast with textures.

The dress is built around the canonical body, simulated by the Warp XPBD solver against the
skinned body along the built-in walk (after a pre-roll that eases the body into the first frame),
and a few frames of one stride are rendered by the independent ray caster from a camera that
follows the walker from the front-left. The script also measures how deep any free cloth vertex
ever got inside the body (signed distance to the posed body mesh).

    python examples/cloth_strip.py [--out runs/cloth_strip.png] [--panels 6] [--size 320] [--device cpu]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import torch
import warp as wp

from monocloth_warp.body import load_body_model
from monocloth_warp.cloth import ClothSolverConfig
from monocloth_warp.data import intrinsics_from_fov, look_at
from monocloth_warp.data.files import write_png
from monocloth_warp.kernels import body_signed_distance
from monocloth_warp.kernels.raycast import RayCaster, RenderMesh, Shading
from monocloth_warp.synth.anny_appearance import anny_appearance
from monocloth_warp.synth.choreography import named_motion
from monocloth_warp.synth.default_subject import DefaultSubjectConfig
from monocloth_warp.synth.dressing import dress, fabric_texture, simulate, skin_texture


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("runs/cloth_strip.png"))
    parser.add_argument("--panels", type=int, default=6, help="frames in the strip (spread over one stride)")
    parser.add_argument("--size", type=int, default=320, help="panel height in pixels (width is 2/3 of it)")
    parser.add_argument("--spacing", type=float, default=0.02, help="garment edge length, metres")
    parser.add_argument("--substeps", type=int, default=10)
    parser.add_argument("--fabric", default="stripes", help="floral, stripes or checks")
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args(argv)
    wp.config.log_level = wp.LOG_WARNING

    subject = DefaultSubjectConfig()  # the default subject's body
    body = load_body_model("anny", phenotype=dict(subject.phenotype))
    fps, seconds = 30.0, 2.2  # the walk eases in over 0.6 s; the strip shows the second stride
    motion = named_motion("walk", body, fps, seconds)
    garment, start = dress(body, "dress", args.spacing)
    cloth = simulate(
        body, garment, start, motion.poses, motion.transl, ClothSolverConfig(fps=fps, substeps=args.substeps),
        device=args.device, log=print,
    )  # fmt: skip
    body_verts = body.forward(motion.poses, transl=motion.transl)[1]

    free = torch.ones(garment.verts.shape[0], dtype=torch.bool)
    free[garment.pinned] = False
    depth = (-body_signed_distance(cloth[:, free], body_verts, body.template.faces)).clamp(min=0.0)
    print(
        f"free cloth vertices inside the body: deepest {1000 * float(depth.max()):.1f} mm, "
        f"{int((depth > 0.002).sum())} vertex-frames deeper than 2 mm of {depth.numel()}"
    )

    appearance = anny_appearance(body)
    caster = RayCaster(
        [
            RenderMesh(body.template.faces, 1, torch.as_tensor(skin_texture(body, appearance, 1024)),
                       torch.as_tensor(appearance.uvs), torch.as_tensor(appearance.uv_faces)),
            RenderMesh(garment.faces, 4, torch.as_tensor(fabric_texture(args.fabric, 512)), garment.uvs,
                       garment.uv_faces),
        ],
        device=args.device,
    )  # fmt: skip
    height, width = args.size, args.size * 2 // 3
    K = intrinsics_from_fov(32.0, width, height)
    frames = np.linspace(round(1.1 * fps), motion.num_frames - 1, args.panels).round().astype(int)
    shading = Shading(supersample=2, light_radius_deg=0.0)  # hard shadows: soft ones are noisy at few rays
    panels = []
    clock = time.perf_counter()
    for i in frames:
        caster.set_vertices([body_verts[i], cloth[i]])
        centre = body_verts[i].mean(0).double()
        eye = centre + torch.tensor([2.4, 0.25, 2.6], dtype=torch.float64)
        out = caster.render(K, look_at(eye, centre), width, height, shading)
        panel = np.ascontiguousarray((out.rgb.cpu().numpy() * 255 + 0.5).astype(np.uint8))
        label = f"t = {i / fps:.2f} s"
        cv2.putText(panel, label, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (30, 30, 30), 1, cv2.LINE_AA)
        panels.append(panel)
    write_png(args.out, np.concatenate(panels, axis=1))
    print(f"wrote {args.out} ({len(panels)} frames, rendered in {time.perf_counter() - clock:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Export a fitted avatar: the standard 3DGS .ply and body and cloth meshes, canonical and posed.

Always writes the canonical avatar (canonical_gaussians.ply, canonical_cloth.*, canonical_body.*,
canonical_body_model.*); --pose adds one posed frame (pose_*), --frames every frame of a motion
(frames/frame_00000_* …, CloSim driven through the motion as in 'monocloth animate'). The .ply
Gaussians are in the Inria layout every splat viewer reads (opacity as a logit, log scales, wxyz
rotations, colours as SH): by default of degree 3, the original 3DGS layout with 45 f_rest
properties, zero since the avatar's colours are degree 0 (the colour is in f_dc_0..2); --sh-degree 0
writes the smaller file without f_rest. Meshes are the Gaussians' centres on the template's
triangles with vertex colours (.ply or .obj). export.json lists the files. Prints the folder.

examples:
  monocloth export runs/fit/avatar.pt --out runs/export
  monocloth export avatar.pt --out runs/export --pose builtin:jumping_jacks:15 --mesh-format obj
  monocloth export avatar.pt --out runs/walk --frames walk --every 5 --sh-degree 0
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from monocloth_warp.errors import UserError

from ._avatar import MOTION_HELP, POSE_HELP, add_device, open_avatar
from ._command import Command, log_to_stderr

# Strings, so that a bad value is reported in one line by run() rather than by argparse's usage message.
SH_DEGREES = ("0", "1", "2", "3")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("avatar", type=Path, help="avatar file (.pt)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="folder for the files")
    p.add_argument("--pose", metavar="SPEC", help=f"also export one pose: {POSE_HELP}")
    p.add_argument("--frames", metavar="MOTION", help=f"also export every frame of a motion: {MOTION_HELP}")
    p.add_argument("--every", type=int, default=1, metavar="K", help="with --frames: every K-th frame (default 1)")
    p.add_argument("--mesh-format", choices=("ply", "obj"), default="ply", help="mesh file format (default ply)")
    p.add_argument(
        "--sh-degree",
        default="3",
        metavar="{0,1,2,3}",
        help="SH degree of the .ply layout (default 3: 45 f_rest, what every 3DGS reader expects; 0: none)",
    )
    add_device(p)


def run(args: argparse.Namespace) -> int:
    if args.every < 1:
        raise UserError(f"--every: expected a positive step, got {args.every}")
    if args.sh_degree not in SH_DEGREES:
        raise UserError(f"--sh-degree: expected one of {', '.join(SH_DEGREES)}, got {args.sh_degree!r}")
    sh_degree = int(args.sh_degree)
    log = log_to_stderr(args.quiet)
    avatar, info, body = open_avatar(args.avatar, args.device, args.out)

    import torch
    from tqdm.auto import tqdm

    from monocloth_warp.avatar.animate import (
        drive_motion,
        motion_from_spec,
        pose_frame,
        pose_from_spec,
    )
    from monocloth_warp.avatar.drive import window_half_width
    from monocloth_warp.data.files import write_json
    from monocloth_warp.export.avatar import canonical_gaussians, write_frame

    out, faces = args.out, body.template.faces

    def write(folder: Path, stem: str, gaussians, body_verts) -> list[Path]:
        return write_frame(folder, stem, gaussians, avatar, body_verts, faces, args.mesh_format, sh_degree=sh_degree)

    files = write(out, "canonical", canonical_gaussians(avatar), body.template.verts)
    manifest = {"avatar": str(args.avatar), "sh_degree": sh_degree, "canonical": [p.name for p in files]}
    if args.pose is not None:
        motion, frame = pose_from_spec(args.pose, body)
        half_width = window_half_width(info["window_seconds"], motion.fps)
        driven = pose_frame(avatar, body, motion, frame, half_width, use_closim=info["closim"])
        files = write(out, "pose", driven.gaussians, driven.body_verts[0])
        manifest["pose"] = {"spec": args.pose, "files": [p.name for p in files]}
    if args.frames is not None:
        motion = motion_from_spec(args.frames, body)
        half_width = window_half_width(info["window_seconds"], motion.fps)
        written = []
        with torch.no_grad():
            frames = drive_motion(
                avatar, body, motion.poses, motion.transl, half_width, use_closim=info["closim"], fps=motion.fps
            )
            for t, driven in enumerate(tqdm(frames, total=motion.num_frames, desc="export", disable=args.quiet)):
                if t % args.every == 0:
                    paths = write(out / "frames", f"frame_{t:05d}", driven.gaussians, driven.body_verts[0])
                    written.append({"frame": t, "files": [p.name for p in paths]})
        manifest["frames"] = {"motion": args.frames, "fps": motion.fps, "every": args.every, "written": written}
    write_json(out / "export.json", manifest)
    log(f"exported {args.avatar.name} to {out}")
    print(out)
    sys.stdout.flush()
    return 0


COMMAND = Command("export", "export an avatar as 3DGS .ply and meshes", add_arguments, run, __doc__, order=70)

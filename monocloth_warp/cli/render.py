"""Render novel views of a fitted avatar in any pose: PNG images, alpha masks and the cameras used.

The pose is the rest pose, the canonical pose, or a frame of a motion (the frame is driven through
the motion up to it, so CloSim's garment is the one the animation shows at that frame). Views are
an orbit of N cameras around the subject (azimuth 0 is its front), a front view, or the cameras
of a file. Writes DIR/view_000.png (RGB on the background), DIR/view_000_alpha.png (8-bit
coverage) … and DIR/cameras.npz (K, viewmats, width, height: a camera file --camera reads back).
Prints the folder.

examples:
  monocloth render runs/fit/avatar.pt --pose rest --camera orbit:8 --out runs/views
  monocloth render avatar.pt --pose builtin:jumping_jacks:20 --camera front --size 512x768 --out runs/jack20
  monocloth render avatar.pt --pose dance.npz:120 --camera runs/views/cameras.npz --out runs/dance120
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ._avatar import BACKGROUNDS, POSE_HELP, add_device, add_view, open_avatar, view_size
from ._command import Command, log_to_stderr, user_input

DEFAULT_VIEWS = 8


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("avatar", type=Path, help="avatar file (.pt)")
    p.add_argument("--pose", default="rest", metavar="SPEC", help=f"{POSE_HELP} (default rest)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="folder for the images")
    add_view(p, f"orbit:{DEFAULT_VIEWS}", f"orbit:N (default orbit:{DEFAULT_VIEWS}), orbit, front, or a cameras .npz")
    add_device(p)


def run(args: argparse.Namespace) -> int:
    log = log_to_stderr(args.quiet)
    avatar, info, body = open_avatar(args.avatar, args.device, args.out)

    import numpy as np

    from monocloth_warp.avatar.animate import (
        framing_points,
        pose_frame,
        pose_from_spec,
        render_views,
        subject_targets,
    )
    from monocloth_warp.avatar.drive import window_half_width
    from monocloth_warp.avatar.views import parse_camera, spec_cameras
    from monocloth_warp.data.files import write_npz, write_png
    from monocloth_warp.export import to_uint8_frame

    size = view_size(args)
    spec = parse_camera(args.camera)
    motion, frame = pose_from_spec(args.pose, body)
    pose, transl = motion.poses[frame : frame + 1], motion.transl[frame : frame + 1]
    target = subject_targets(avatar, body, pose, transl)
    count = 1 if spec.kind == "front" else spec.count or DEFAULT_VIEWS
    reach = framing_points(avatar, body, pose, transl, target)
    with user_input():
        Ks, viewmats, width, height = spec_cameras(spec, reach, target.expand(count, 3), size)
    half_width = window_half_width(info["window_seconds"], motion.fps)
    driven = pose_frame(avatar, body, motion, frame, half_width, use_closim=info["closim"])
    views = render_views(driven.gaussians, Ks, viewmats, width, height, BACKGROUNDS[args.background])
    for i, (rgb, alpha) in enumerate(views):
        write_png(args.out / f"view_{i:03d}.png", to_uint8_frame(rgb))
        write_png(args.out / f"view_{i:03d}_alpha.png", to_uint8_frame(alpha.expand(-1, -1, 3))[..., 0])
    write_npz(
        args.out / "cameras.npz",
        {"K": Ks.numpy(), "viewmats": viewmats.numpy(), "width": np.array(width), "height": np.array(height)},
    )
    log(f"{args.pose}: {len(Ks)} views ({width}×{height}) in {args.out}")
    print(args.out)
    sys.stdout.flush()
    return 0


COMMAND = Command("render", "render novel views of an avatar in any pose", add_arguments, run, __doc__, order=50)

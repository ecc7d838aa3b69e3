"""Animate a fitted avatar with a new motion and write an mp4 (H.264).

CloSim runs on each frame's pose window (its half-width Δt is the one the avatar was fitted with,
kept in seconds at the motion's frame rate) and carries its recurrent state from frame to frame,
so the garment responds to the motion's history. The camera follows the subject: an orbit (one turn
over the video), a front view, or the cameras of a file (one for all frames or one per frame).
Prints the video's path.

examples:
  monocloth animate runs/fit/avatar.pt --motion jumping_jacks --out runs/jacks.mp4
  monocloth animate avatar.pt --motion walk --camera front --size 512x512 --frames-dir runs/walk_png
  monocloth animate avatar.pt --motion dance.npz --fps 30 --camera cameras.npz --out dance.mp4
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from monocloth_warp.errors import UserError

from ._avatar import BACKGROUNDS, MOTION_HELP, add_device, add_view, open_avatar, view_size
from ._command import Command, log_to_stderr, user_input


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("avatar", type=Path, help="avatar file (.pt) written by 'monocloth fit' or 'monocloth transfer'")
    p.add_argument("--motion", required=True, metavar="MOTION", help=MOTION_HELP)
    p.add_argument("--out", type=Path, required=True, metavar="MP4", help="the video to write")
    add_view(p, "orbit", "orbit (default: one turn around the subject), front, or a cameras .npz")
    p.add_argument("--frames-dir", type=Path, metavar="DIR", help="also write every frame as a PNG here")
    p.add_argument("--fps", type=float, help="resample the motion to this frame rate (default: its own)")
    p.add_argument("--max-frames", type=int, metavar="N", help="only the first N frames")
    p.add_argument("--no-closim", action="store_true", help="pose the garment by skinning only (no CloSim)")
    p.add_argument("--no-carry", action="store_true", help="start CloSim's state from zero in every window")
    add_device(p)


def run(args: argparse.Namespace) -> int:
    if args.out.suffix.lower() != ".mp4":
        raise UserError(f"--out: expected an .mp4 file name, got {args.out.name!r}")
    if args.max_frames is not None and args.max_frames < 1:
        raise UserError(f"--max-frames: expected at least 1, got {args.max_frames}")
    if args.fps is not None and not args.fps > 0:
        raise UserError(f"--fps: expected a positive frame rate, got {args.fps}")
    log = log_to_stderr(args.quiet)
    start = time.perf_counter()
    avatar, info, body = open_avatar(args.avatar, args.device, args.out)

    from monocloth_warp.avatar.animate import (
        framing_points,
        motion_from_spec,
        render_motion,
        subject_targets,
        truncate,
    )
    from monocloth_warp.avatar.drive import window_half_width
    from monocloth_warp.avatar.views import parse_camera, spec_cameras
    from monocloth_warp.export import write_video

    size = view_size(args)
    spec = parse_camera(args.camera)
    if spec.count is not None:
        raise UserError(f"--camera: animate takes orbit, front or a camera file, got {args.camera!r}")
    motion = motion_from_spec(args.motion, body, args.fps)
    if args.max_frames is not None:
        motion = truncate(motion, min(args.max_frames, motion.num_frames))
    targets = subject_targets(avatar, body, motion.poses, motion.transl)
    with user_input():
        reach = framing_points(avatar, body, motion.poses, motion.transl, targets)
        Ks, viewmats, width, height = spec_cameras(spec, reach, targets, size)
    if len(Ks) == 1:
        Ks, viewmats = Ks.expand(motion.num_frames, 3, 3), viewmats.expand(motion.num_frames, 4, 4)
    elif len(Ks) != motion.num_frames:
        raise UserError(
            f"--camera {args.camera}: {len(Ks)} cameras for {motion.num_frames} frames; "
            "give one camera or one per frame"
        )
    half_width = window_half_width(info["window_seconds"], motion.fps)
    log(
        f"{args.avatar.name}: {avatar.num_gaussians} Gaussians ({int(avatar.cloth.sum())} cloth); motion "
        f"{motion.name}: {motion.num_frames} frames at {motion.fps:g} fps; CloSim window ±{half_width} frames"
    )
    frames = render_motion(
        avatar,
        body,
        motion,
        Ks,
        viewmats,
        width,
        height,
        half_width,
        background=BACKGROUNDS[args.background],
        use_closim=info["closim"] and not args.no_closim,
        carry_state=not args.no_carry,
    )
    count = write_video(
        args.out,
        (f.rgb for f in frames),
        motion.fps,
        png_dir=args.frames_dir,
        total=motion.num_frames,
        progress=not args.quiet,
    )
    seconds = time.perf_counter() - start
    log(f"wrote {count} frames ({width}×{height}) to {args.out} in {seconds:.1f} s")
    print(args.out)
    sys.stdout.flush()
    return 0


COMMAND = Command(
    "animate", "drive an avatar with a new motion and write a video", add_arguments, run, __doc__, order=40
)

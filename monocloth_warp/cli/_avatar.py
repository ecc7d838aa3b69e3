"""Options and loading shared by the subcommands that use a fitted avatar (animate, render, transfer, export).

Module-level imports stay light (argparse, pathlib) so ``monocloth --help`` does not load torch.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ._command import checked_device, quiet_warp, user_input, writable_output

BACKGROUNDS = {"white": (1.0, 1.0, 1.0), "black": (0.0, 0.0, 0.0)}
POSE_HELP = "rest | canonical | MOTION.npz:FRAME | builtin:NAME:FRAME"
MOTION_HELP = (
    "a motion .npz (project, SMPL-X or AMASS layout) or a built-in motion: walk, turn_and_swing, jumping_jacks"
)


def add_device(p: argparse.ArgumentParser) -> None:
    p.add_argument("--device", default="cpu", help="where to run: cpu (default) or cuda[:i]")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress or logs on stderr")


def add_view(p: argparse.ArgumentParser, camera_default: str, camera_help: str) -> None:
    p.add_argument("--camera", default=camera_default, metavar="SPEC", help=camera_help)
    p.add_argument("--size", metavar="WxH", help="image size (default 384x384, or the camera file's)")
    p.add_argument("--background", choices=sorted(BACKGROUNDS), default="white", help="colour behind the avatar")


def open_avatar(path: Path, device: str, out: Path | None = None):
    """``(avatar, info, body)`` of an avatar file; a bad file or body reference is the user's error.
    The device and the output ``out`` (``--out``, when given) are checked first."""
    checked_device(device)
    writable_output(out)
    quiet_warp()
    from monocloth_warp.avatar.io import load_avatar, load_body_of

    with user_input():
        avatar, info = load_avatar(path, device=device)
    return avatar, info, load_body_of(info, device)


def view_size(args: argparse.Namespace) -> tuple[int, int] | None:
    from monocloth_warp.avatar.views import parse_size

    return None if args.size is None else parse_size(args.size)

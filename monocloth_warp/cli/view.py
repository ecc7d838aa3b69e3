"""Look at an avatar or a subject in the browser (an interactive viser viewer; needs the viewer extra).

An avatar file: the avatar posed as Gaussian splats on a timeline (the subject's frames with
--subject, the built-in motions, --motion), CloSim's cloth motion in every frame, the skeleton,
toggles for body, face, hands and cloth, the cloth probability as a colour map, the project's own
rasteriser's image in place of the browser's splats, with --subject its training cameras and the
video frame beside our render from that frame's camera, and a clothing-transfer preview (another
avatar's garment on this one). A subject folder: its frames with their masks, cameras and posed
body (and a synthetic subject's ground-truth garment), to check it before fitting it. Serves until
Ctrl-C; prints the address. Install the viewer with: pip install -e '.[viewer]'

examples:
  monocloth view runs/anna/avatar.pt --subject "$(monocloth synth -q)"
  monocloth view runs/anna/avatar.pt --motion dance.npz --port 8081
  monocloth view subjects/me
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from monocloth_warp.errors import UserError

from ._avatar import MOTION_HELP, add_device
from ._command import Command, checked_device, log_to_stderr, quiet_warp, user_input


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("path", type=Path, help="an avatar file (.pt) or a subject folder")
    p.add_argument("--subject", type=Path, help="with an avatar: the subject it was fitted to (frames, cameras, video)")
    p.add_argument("--motion", action="append", default=[], metavar="MOTION",
                   help=f"also on the timeline (repeatable): {MOTION_HELP}")  # fmt: skip
    p.add_argument("--max-frames", type=int, metavar="N", help="only the first N frames of each timeline")
    p.add_argument("--host", default="127.0.0.1", help="address to serve on (default 127.0.0.1; 0.0.0.0: all)")
    p.add_argument("--port", type=int, default=8080, help="port (default 8080; the next free one if taken; 0: any)")
    add_device(p)


def run(args: argparse.Namespace) -> int:
    from monocloth_warp.viewer import require_viser

    require_viser()  # the missing extra is the first thing to say
    if not args.path.exists():
        raise FileNotFoundError(f"{args.path}: no such avatar file or subject folder")
    if args.path.is_dir() and (args.subject is not None or args.motion):
        raise UserError(f"{args.path}: a subject folder; --subject and --motion apply to an avatar file")
    if args.subject is not None and not args.subject.is_dir():
        raise NotADirectoryError(f"--subject {args.subject}: no such subject folder")
    if args.max_frames is not None and args.max_frames < 1:
        raise UserError(f"--max-frames: expected at least 1, got {args.max_frames}")
    if not 0 <= args.port < 65536:
        raise UserError(f"--port: expected 0 … 65535, got {args.port}")
    checked_device(args.device)
    quiet_warp()
    log = log_to_stderr(args.quiet)
    from monocloth_warp.viewer import stop_server, view_avatar, view_subject

    with user_input():
        if args.path.is_dir():
            viewer = view_subject(args.path, host=args.host, port=args.port, device=args.device, log=log)
        else:
            viewer = view_avatar(
                args.path, subject_path=args.subject, motions=args.motion, host=args.host, port=args.port,
                device=args.device, max_frames=args.max_frames, log=log,
            )  # fmt: skip
    server = viewer.server
    print(f"http://{server.get_host()}:{server.get_port()}")
    sys.stdout.flush()
    log("serving; Ctrl-C stops")
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        pass
    finally:
        viewer.close()
        stop_server(server)
    return 0


COMMAND = Command("view", "look at an avatar or a subject in the browser (viser)", add_arguments, run, __doc__,
                  order=75)  # fmt: skip

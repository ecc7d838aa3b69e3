"""Evaluate a fitted avatar on a subject's held-out frames and novel views.

Renders every held-out (test) frame and novel view through the avatar's forward pass, and writes
metrics.json (masked white-background PSNR / SSIM / LPIPS, temporal flicker, and on synthetic subjects
the cloth's Chamfer distance to the ground-truth garment and its share inside the body), a GT | ours |
error contact sheet and, when the fit's log.jsonl is found, the training curves. Held-out frames use
the subject's stored poses; --fit-test-poses also fits them to their images (avatar frozen) and
reports every metric both ways. The pose window and whether CloSim drives the cloth are the fit's
when the avatar file records them (else 0.2 s and CloSim). LPIPS needs local weights
(--lpips-backbone/--lpips-linear, or torch hub's cache and the lpips package); without them it is
reported as unavailable. A folder of frames without cameras.npz needs --fov or --focal; without
them, the camera of the fit beside the avatar file (its config.json) is used when that fit's
run.json names the same subject.

examples:
  monocloth eval runs/fit/avatar.pt --subject ~/.cache/monocloth_warp/subjects/default
  monocloth eval avatar.pt --subject data/neuman/bike --fit-test-poses --device cuda --out runs/eval-bike
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from monocloth_warp.errors import UserError

from ._camera import add_camera_arguments, camera_options, check_camera_options, recorded_camera
from ._command import Command, checked_device, log_to_stderr, quiet_warp, user_input


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("avatar", type=Path, help="avatar file written by a fit (avatar.pt)")
    p.add_argument("--subject", type=Path, required=True, help="subject folder (any supported layout)")
    add_camera_arguments(p)
    p.add_argument("--out", type=Path, help="output folder (default: runs/eval/<avatar file name>)")
    p.add_argument("--fit-test-poses", action="store_true", help="also fit the held-out frames' poses to their images")
    p.add_argument("--pose-fit-steps", type=int, metavar="N", help="Adam steps of that fit (default 100)")
    p.add_argument("--window-seconds", type=float, metavar="S",
                   help="Δt of CloSim's pose window (default: the fit's window, else 0.2 s)")  # fmt: skip
    p.add_argument("--no-closim", action="store_true", help="drive the cloth by skinning only (an LBS-only avatar)")
    p.add_argument("--log", type=Path, metavar="JSONL", help="the fit's log.jsonl (default: beside the avatar file)")
    p.add_argument("--device", default="cpu", help="cpu (default) or cuda[:i]")
    p.add_argument("--lpips-backbone", type=Path, metavar="FILE", help="torchvision AlexNet weights")
    p.add_argument("--lpips-linear", type=Path, metavar="FILE", help="LPIPS v0.1 linear layers (alex.pth)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")


def _history(path: Path) -> list[dict]:
    """The rows of a fit's ``log.jsonl`` (one JSON object per line)."""
    rows = []
    for number, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError as err:
            raise UserError(f"--log {path}: line {number} is not JSON ({err.msg})") from None
    return rows


def run(args: argparse.Namespace) -> int:
    quiet_warp()
    import dataclasses

    from monocloth_warp.avatar.io import load_avatar
    from monocloth_warp.body import load_body_model
    from monocloth_warp.body.refine import PoseFitConfig
    from monocloth_warp.data import load_subject
    from monocloth_warp.evaluation.protocol import EvalConfig, evaluate, evaluation_poses
    from monocloth_warp.evaluation.report import summary_table
    from monocloth_warp.training.retarget import subject_for_avatar

    log = log_to_stderr(args.quiet)
    if args.window_seconds is not None and not args.window_seconds >= 0:
        raise UserError(f"--window-seconds: expected ≥ 0 seconds, got {args.window_seconds}")
    with user_input():
        device = checked_device(args.device)
        avatar, info = load_avatar(args.avatar, device)
        camera = camera_options(args) or recorded_camera(args.avatar.parent, args.subject)
        check_camera_options(camera, args.subject)
        # A SMPL subject fitted on Anny is read as the fit saw it (its retarget.npz beside the avatar).
        subject = subject_for_avatar(load_subject(args.subject, **camera), info["body"]["model"], args.avatar.parent)
        body = load_body_model(info["body"]["model"], **{**info["body"]["options"], "device": device})
        evaluation_poses(subject, body)  # the subject's poses must be for this body model
        # What the fit recorded about itself (load_avatar resolves files that predate it: 0.2 s, CloSim).
        config = EvalConfig(
            window_seconds=info["window_seconds"] if args.window_seconds is None else args.window_seconds,
            pose_smoothing=info["pose_smoothing"],
            closim=not args.no_closim and info["closim"],
            fit_test_poses=args.fit_test_poses,
            lpips_backbone=None if args.lpips_backbone is None else str(args.lpips_backbone),
            lpips_linear=None if args.lpips_linear is None else str(args.lpips_linear),
        )
        if args.pose_fit_steps is not None:
            config = dataclasses.replace(config, pose_fit=PoseFitConfig(steps=args.pose_fit_steps))
        log_path = args.log if args.log is not None else args.avatar.parent / "log.jsonl"
        if args.log is not None and not log_path.is_file():
            raise FileNotFoundError(f"--log: no such file: {log_path}")
        history = _history(log_path) if log_path.is_file() else None
    out = args.out if args.out is not None else Path("runs") / "eval" / args.avatar.stem
    metrics = evaluate(avatar.eval(), body, subject, out, config, history=history, log=log)
    print(summary_table(metrics))
    print(out / "metrics.json")
    return 0


COMMAND = Command("eval", "evaluate a fitted avatar (held-out frames, novel views, cloth geometry)", add_arguments,
                  run, __doc__, order=30)  # fmt: skip

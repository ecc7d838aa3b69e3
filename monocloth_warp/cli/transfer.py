"""Dress one avatar in another's garment: A's cloth Gaussians and CloSim on B's body, as a new avatar file.

Both avatars must come from the same body model and template (same mesh: Gaussian n of A is on
vertex n of B). A's garment is bound to B's body in local surface frames, B's body is pushed out of
it (collision penalty + the garment's stretch and bending energies), and the garment–body attachment
is refitted briefly over a few poses where the posed garment still touches the body. The result is
an ordinary avatar file for animate, render and export. Prints its path.

examples:
  monocloth transfer --cloth-from runs/anna/avatar.pt --body-from runs/ben/avatar.pt --out runs/ben_in_dress.pt
  monocloth transfer --cloth-from a.pt --body-from b.pt --out c.pt --offset-scaling normal --refit-steps 0
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from monocloth_warp.errors import UserError

from ._avatar import add_device, open_avatar
from ._command import Command, log_to_stderr, user_input

SCALINGS = ("none", "normal", "all")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--cloth-from", type=Path, required=True, metavar="A.pt", help="the avatar whose garment moves")
    p.add_argument("--body-from", type=Path, required=True, metavar="B.pt", help="the avatar who gets it")
    p.add_argument("--out", type=Path, required=True, metavar="C.pt", help="the new avatar file")
    p.add_argument(
        "--offset-scaling",
        choices=SCALINGS,
        default="none",
        help="scale the garment's offsets from the body by B's local size over A's: none (default), "
        "along the normal (looser/tighter fit), or all",
    )
    p.add_argument("--margin", type=float, default=0.005, metavar="M", help="clearance from B's skin (metres)")
    p.add_argument("--refit-steps", type=int, default=20, metavar="N", help="posed refit steps (0: none)")
    p.add_argument("--overwrite", action="store_true", help="replace --out if it exists")
    add_device(p)


def run(args: argparse.Namespace) -> int:
    if args.out.exists() and not args.overwrite:
        raise FileExistsError(f"--out: {args.out} exists (pass --overwrite to replace it)")
    if args.out.suffix != ".pt":
        raise UserError(f"--out: expected a .pt avatar file name, got {args.out.name!r}")
    log = log_to_stderr(args.quiet)
    start = time.perf_counter()
    a, info_a, _ = open_avatar(args.cloth_from, args.device, args.out)
    b, info_b, body_b = open_avatar(args.body_from, args.device)
    if info_a["body"]["model"] != info_b["body"]["model"]:
        raise UserError(
            f"incompatible avatars: {args.cloth_from} uses body model {info_a['body']['model']!r}, "
            f"{args.body_from} {info_b['body']['model']!r}; clothing transfer needs the same body model"
        )

    from monocloth_warp.avatar.cloth_binding import TransferConfig
    from monocloth_warp.avatar.clothing_transfer import RefitConfig, refit_attachment, transfer_avatar
    from monocloth_warp.avatar.io import avatar_file, save_avatar

    with user_input():
        config = TransferConfig(offset_scaling=args.offset_scaling, margin=args.margin)
        refit = RefitConfig(steps=args.refit_steps)
    c, result = transfer_avatar(a, b, config)
    r = result.report
    log(
        f"garment: {len(result.indices)} Gaussians; inside B's body {r.inside_before:.2%} → {r.inside_after:.2%}, "
        f"within {args.margin * 1000:g} mm {r.within_margin_before:.2%} → {r.within_margin_after:.2%}, "
        f"largest move {r.max_displacement * 1000:.1f} mm"
    )
    window = info_a["window_seconds"]
    fit = refit_attachment(c, body_b, window, refit, use_closim=info_a["closim"])
    if fit.steps:
        log(
            f"refit ({fit.steps} steps over {refit.poses} poses of {refit.motion}): posed cloth within "
            f"{refit.margin * 1000:g} mm {fit.within_margin_before:.2%} → {fit.within_margin_after:.2%}, inside "
            f"{fit.inside_before:.2%} → {fit.inside_after:.2%}, largest move {fit.max_displacement * 1000:.1f} mm"
        )
    else:
        log("refit: not needed (the posed garment clears the body)" if refit.steps else "refit: skipped")
    subject = {
        "name": f"{info_b['subject'].get('name', args.body_from.stem)} wearing "
        f"{info_a['subject'].get('name', args.cloth_from.stem)}'s garment",
        "fps": info_b["subject"].get("fps"),
        "cloth_from": str(args.cloth_from),
        "body_from": str(args.body_from),
    }
    body_ref = info_b["body"]
    save_avatar(args.out, avatar_file(c, body_ref["model"], body_ref["options"], subject, window, info_a["closim"]))
    log(f"wrote {args.out} in {time.perf_counter() - start:.1f} s")
    print(args.out)
    sys.stdout.flush()
    return 0


COMMAND = Command(
    "transfer", "move one avatar's garment onto another avatar's body", add_arguments, run, __doc__, order=60
)

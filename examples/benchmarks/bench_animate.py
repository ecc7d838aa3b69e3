"""Benchmark using an avatar: animation frames (CloSim + skinning, then splatting), clothing transfer.

Avatars at the base (13,718 Gaussians) and upsampled (54,848) Anny templates with the paper's
CloSim sizes and a garment on the lower body (timings do not depend on fitted values, so the
avatars are freshly initialised). Per template, side by side in one run:

* drive: ms per frame of :func:`monocloth_warp.avatar.animate.drive_motion` (CloSim over the
  frame's window with the state carried, body offsets, LBS), and the same with ``carry_state=False``
  (the ratio should be ~1: carrying the state costs nothing);
* render: ms per frame of splatting the driven frame at ``--size``; the share of a frame spent in drive;
* transfer: seconds of :func:`~monocloth_warp.avatar.clothing_transfer.transfer_avatar` onto a heavier body
  and per step of :func:`~monocloth_warp.avatar.clothing_transfer.refit_attachment` (4 poses).

    python examples/benchmarks/bench_animate.py [--device cpu|cuda] [--frames 20] [--size 512] [--json PATH]

Prints a table and writes JSON (workload, device, versions, numbers).
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import torch
import warp as wp

from monocloth_warp.avatar import AvatarConfig, GaussianAvatar, template_from_body
from monocloth_warp.avatar.animate import drive_motion, framing_points, render_views, subject_targets, truncate
from monocloth_warp.avatar.clothing_transfer import RefitConfig, refit_attachment, transfer_avatar
from monocloth_warp.avatar.views import CameraSpec, spec_cameras
from monocloth_warp.body import builtin_motion, load_body_model
from monocloth_warp.data.files import atomic_write_bytes

HEAVY = {"weight": 0.9, "muscle": 0.8}


def synchronize(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def timed(fn, device: torch.device):
    synchronize(device)
    start = time.perf_counter()
    out = fn()
    synchronize(device)
    return out, time.perf_counter() - start


def avatar_on(body, upsampled: bool, device: torch.device) -> GaussianAvatar:
    torch.manual_seed(0)
    avatar = GaussianAvatar(template_from_body(body, upsampled=upsampled), AvatarConfig())
    y = avatar.t_verts[:, 1]
    avatar.set_cloth((y < 0.1) & (y > -0.7) & (avatar.t_parts == 0))
    return avatar.to(device)


def rows_for(upsampled: bool, body, heavy, args, device: torch.device) -> dict:
    avatar = avatar_on(body, upsampled, device)
    motion = truncate(builtin_motion("turn_and_swing", body), args.frames + 1)
    targets = subject_targets(avatar, body, motion.poses, motion.transl)
    reach = framing_points(avatar, body, motion.poses, motion.transl, targets)
    Ks, viewmats, w, h = spec_cameras(CameraSpec("orbit"), reach, targets, (args.size, args.size))

    def drive(carry: bool):
        with torch.no_grad():
            return list(drive_motion(avatar, body, motion.poses, motion.transl, 6, carry_state=carry))

    frames = drive(True)  # warm-up: Warp modules, caches
    _, carried = timed(lambda: drive(True), device)
    _, fresh = timed(lambda: drive(False), device)
    list(render_views(frames[0].gaussians, Ks[:1], viewmats[:1], w, h))
    _, render_s = timed(
        lambda: [
            list(render_views(f.gaussians, Ks[i : i + 1], viewmats[i : i + 1], w, h)) for i, f in enumerate(frames)
        ],
        device,
    )
    n = len(frames)
    b = avatar_on(heavy, upsampled, device)
    (c, result), transfer_s = timed(lambda: transfer_avatar(avatar, b), device)
    steps = 3
    report, refit_s = timed(lambda: refit_attachment(c, heavy, 0.2, RefitConfig(steps=steps, poses=4)), device)
    return {
        "template": "upsampled" if upsampled else "base",
        "gaussians": avatar.num_gaussians,
        "cloth": int(avatar.cloth.sum()),
        "frames": n,
        "size": args.size,
        "drive_ms": 1e3 * carried / n,
        "drive_fresh_ms": 1e3 * fresh / n,
        "carry_ratio": carried / fresh,
        "render_ms": 1e3 * render_s / n,
        "drive_share": carried / (carried + render_s),
        "transfer_s": transfer_s,
        "refit_s_per_step": refit_s / max(report.steps, 1),
        "refit_steps": report.steps,
        "transfer_report": {k: getattr(result.report, k) for k in result.report.__dataclass_fields__},
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu", help="torch device: cpu or cuda[:i]")
    parser.add_argument("--frames", type=int, default=20, help="animation frames timed per template")
    parser.add_argument("--size", type=int, default=512, help="rendered image side (pixels)")
    parser.add_argument("--base-only", action="store_true", help="skip the upsampled template")
    parser.add_argument("--json", type=Path, default=None, help="output (default runs/bench_animate_<device>.json)")
    args = parser.parse_args(argv)
    wp.config.log_level = wp.LOG_WARNING
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        print("CUDA is not available", file=sys.stderr)
        return 1
    body = load_body_model("anny", device=device)
    heavy = load_body_model("anny", device=device, phenotype=HEAVY)
    rows = [rows_for(up, body, heavy, args, device) for up in ((False,) if args.base_only else (False, True))]

    print(f"using an avatar on {device} ({args.size}² renders, {args.frames} frames of turn_and_swing)")
    print(
        f"{'template':>9} {'gaussians':>9} {'cloth':>6} {'drive ms':>9} {'no-carry ms':>12} {'ratio':>6} "
        f"{'render ms':>10} {'drive share':>12} {'transfer s':>11} {'refit s/step':>13}"
    )
    for r in rows:
        print(
            f"{r['template']:>9} {r['gaussians']:>9} {r['cloth']:>6} {r['drive_ms']:>9.1f} "
            f"{r['drive_fresh_ms']:>12.1f} {r['carry_ratio']:>6.2f} {r['render_ms']:>10.1f} "
            f"{r['drive_share']:>12.2f} {r['transfer_s']:>11.2f} {r['refit_s_per_step']:>13.2f}"
        )
    result = {
        "workload": "drive_motion + splatting per animation frame; transfer_avatar and refit_attachment steps",
        "device": str(device),
        "device_name": torch.cuda.get_device_name(device) if device.type == "cuda" else platform.processor(),
        "threads": torch.get_num_threads(),
        "versions": {"torch": torch.__version__, "warp": wp.__version__, "python": platform.python_version()},
        "rows": rows,
    }
    path = args.json or Path("runs") / f"bench_animate_{device.type}.json"
    atomic_write_bytes(path, json.dumps(result, indent=2).encode())
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

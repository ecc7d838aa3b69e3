"""Where a fitted avatar's error is: skin, garment and the rest of the person, on held-out and training frames.

Renders a fit's frames as the evaluation does (stored poses; on training frames the fit's learned
pose corrections, read from its last checkpoint), composites prediction and ground truth on white
with the ground-truth mask, and splits the squared error by the subject's ground-truth labels:
*rim* (the person's pixels within 2 px of its silhouette), *skin* (the body label, eroded by 2 px,
off the rim), *garment* (the cloth classes, off the rim), *other* (the person's remaining pixels:
hair, eyes, the seams between labels) — RMSE and share of the
error per region, and the PSNR of the whole image. Ground truth (labels) is read for this analysis
only, never by the fit.

    python examples/benchmarks/error_split.py RUN_DIR SUBJECT [--downscale 2] [--json RUN_DIR/error_split.json]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np
import torch

from monocloth_warp.avatar import render
from monocloth_warp.avatar.drive import drive_frame, window_half_width, window_indices, window_position
from monocloth_warp.avatar.io import load_avatar, load_body_of
from monocloth_warp.body.refine import PoseCorrections
from monocloth_warp.data import load_subject
from monocloth_warp.data.files import atomic_write_bytes
from monocloth_warp.evaluation.protocol import evaluation_poses
from monocloth_warp.metrics import on_background
from monocloth_warp.training.checkpoint import latest_checkpoint, load_checkpoint

REGIONS = ("rim", "skin", "garment", "other")


def regions(subject, labels: torch.Tensor, mask: torch.Tensor) -> dict[str, np.ndarray]:
    """``[H, W]`` bool masks of :data:`REGIONS` for one frame's labels and person mask."""
    person = mask.numpy()
    rim = person & ~cv2.erode(person.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    body = (labels == subject.label_map["body"]).numpy().astype(np.uint8)
    skin = cv2.erode(body, np.ones((5, 5), np.uint8)).astype(bool) & ~rim
    garment = subject.cloth_mask(labels).numpy() & person & ~rim
    return {"rim": rim, "skin": skin, "garment": garment, "other": person & ~rim & ~skin & ~garment}


@torch.no_grad()
def split(avatar, body, subject, pose, transl, frames: list[int], half: int, closim: bool) -> dict:
    views, white = subject.frames, torch.ones(3)
    sums = dict.fromkeys(REGIONS, 0.0)
    counts = dict.fromkeys(REGIONS, 0)
    total, psnrs = 0.0, []
    features = avatar.canonical_features()
    for f in frames:
        window = window_indices(f, half, len(subject))
        driven = drive_frame(avatar, body, pose[window], pose[f : f + 1], transl[f : f + 1],
                             window_position(window, f), use_closim=closim, features=features,
                             window_transl=transl[window])  # fmt: skip
        out = render(driven.gaussians, views.viewmats[f : f + 1].float(), views.Ks[f : f + 1].float(),
                     views.width, views.height, white, channels="rgb")  # fmt: skip
        mask = views.masks[f]
        gt = on_background(views.images[f : f + 1].float() / 255.0, mask[None])[0]
        pred = on_background(out.rgb, mask[None])[0].clamp(0, 1)
        err = (pred - gt).square().sum(-1).numpy()  # [H, W]
        for name, where in regions(subject, views.labels[f], mask).items():
            sums[name] += float(err[where].sum())
            counts[name] += int(where.sum())
        total += float(err.sum())
        psnrs.append(float(-10 * np.log10(err.mean() / 3)))
    return {
        "frames": len(frames),
        "psnr": float(np.mean(psnrs)),
        **{
            name: {"rmse": float(np.sqrt(sums[name] / max(1, 3 * counts[name]))), "share": sums[name] / total}
            for name in REGIONS
        },
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, help="a fit's folder (avatar.pt, checkpoints/)")
    parser.add_argument("subject", type=Path, help="the subject it was fitted to")
    parser.add_argument("--downscale", type=int, default=1, help="as the fit loaded it")
    parser.add_argument("--train-frames", type=int, default=12, help="training frames to render, evenly spaced")
    parser.add_argument("--json", type=Path, help="default: RUN/error_split.json")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    avatar, info = load_avatar(args.run / "avatar.pt")
    body = load_body_of(info)
    subject = load_subject(args.subject, downscale=args.downscale)
    if subject.frames.labels is None:
        raise SystemExit(f"error: {subject.name} has no labels, so skin and garment pixels are unknown")
    corrections = PoseCorrections.for_body(body, *evaluation_poses(subject, body))
    checkpoint = latest_checkpoint(args.run / "checkpoints")
    if checkpoint is not None:
        corrections.load_state_dict(load_checkpoint(checkpoint)["corrections"])
    pose, transl = evaluation_poses(subject, body, corrections=corrections)
    half = window_half_width(info["window_seconds"], subject.fps)
    train = subject.splits["train"]
    picked = train[torch.linspace(0, len(train) - 1, min(args.train_frames, len(train))).long()].tolist()
    report = {
        "run": str(args.run),
        "subject": subject.name,
        "heldout": split(avatar, body, subject, pose, transl, subject.splits["test"].tolist(), half, info["closim"]),
        "train": split(avatar, body, subject, pose, transl, picked, half, info["closim"]),
    }
    print(f"{'frames':<10} {'PSNR':>6} " + " ".join(f"{r + ' RMSE':>13} {'share':>6}" for r in REGIONS))
    for name in ("heldout", "train"):
        row = report[name]
        cells = " ".join(f"{row[r]['rmse']:13.4f} {row[r]['share']:6.1%}" for r in REGIONS)
        print(f"{name:<10} {row['psnr']:6.2f} {cells}")
    path = args.json or args.run / "error_split.json"
    atomic_write_bytes(path, (json.dumps(report, indent=2) + "\n").encode())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

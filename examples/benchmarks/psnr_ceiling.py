"""How sharp and how well placed must the garment be for a held-out PSNR target? A ceiling, from ground truth.

Takes the ground-truth held-out frames of a subject (default: the embedded default subject), on the
evaluation's white background, and degrades only the garment pixels (the subject's cloth labels) of an
otherwise perfect image: a Gaussian blur of σ px, a shift of d px (the garment's print moved inside
its own silhouette, as when a print slides relative to where a model puts it), or the garment's mean
colour. The PSNR of each against the untouched frame is what a model would score if it got the body,
the background and the garment's silhouette exactly right and the garment only as right as that,
over the whole image and over the person's pixels (the evaluation's ``psnr_masked``).

    python examples/benchmarks/psnr_ceiling.py [SUBJECT] [--split test] [--json runs/psnr_ceiling.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from datetime import date
from pathlib import Path

import cv2
import numpy as np
import torch

from monocloth_warp.data import load_subject
from monocloth_warp.data.files import atomic_write_bytes
from monocloth_warp.metrics.image import psnr
from monocloth_warp.synth import default_subject_path

BLURS = (1.0, 2.0, 3.0, 5.0)
SHIFTS = (1, 2, 3)


def degrade(image: np.ndarray, cloth: np.ndarray, kind: str, amount: float) -> np.ndarray:
    """``image`` [H, W, 3] float in [0, 1] with its garment pixels (``cloth`` [H, W] bool) degraded."""
    if kind == "blur":
        changed = cv2.GaussianBlur(image, (0, 0), amount)
        where = cloth
    elif kind == "shift":
        changed = np.roll(image, int(amount), axis=0)
        where = cloth & np.roll(cloth, int(amount), axis=0)  # print moved, silhouette kept
    elif kind == "mean":
        changed = np.broadcast_to(image[cloth].mean(0), image.shape)
        where = cloth
    else:
        raise ValueError(f"kind: expected 'blur', 'shift' or 'mean', got {kind!r}")
    return np.where(where[..., None], changed, image)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("subject", nargs="?", type=Path, help="subject folder (default: the embedded default)")
    parser.add_argument("--split", default="test", help="which frames (default: the held-out ones)")
    parser.add_argument("--json", type=Path, default=Path("runs/psnr_ceiling.json"))
    args = parser.parse_args(argv)
    subject = load_subject(args.subject if args.subject is not None else default_subject_path())
    views = subject.split(args.split)
    if views.labels is None:
        print(f"error: {subject.name} has no cloth labels, so its garment pixels are unknown", file=sys.stderr)
        return 2
    masks = views.masks.numpy()
    white = views.images.numpy().astype(np.float32) / 255.0 * masks[..., None] + (~masks[..., None])
    cloth = subject.cloth_mask(views.labels).numpy() & masks
    cases = [("blur", s) for s in BLURS] + [("shift", d) for d in SHIFTS] + [("mean", 0)]
    rows = []
    print(
        f"subject {subject.name}, split {args.split!r}: {len(views)} views, garment = "
        f"{cloth.sum() / masks.sum():.0%} of person pixels"
    )
    print(f"{'garment degraded by':<28} {'PSNR dB':>8} {'on the person':>14}")
    for kind, amount in cases:
        degraded = np.stack([degrade(white[i], cloth[i], kind, amount) for i in range(len(views))])
        pair = torch.from_numpy(degraded), torch.from_numpy(white)
        value = float(psnr(*pair).mean())
        person = float(psnr(*pair, torch.from_numpy(masks)).mean())  # the evaluation's psnr_masked
        label = {"blur": f"blur sigma {amount:g} px", "shift": f"shift {amount} px", "mean": "its mean colour"}[kind]
        print(f"{label:<28} {value:8.2f} {person:14.2f}")
        rows.append({"kind": kind, "amount": amount, "psnr": value, "psnr_masked": person})
    report = {
        "subject": subject.name,
        "split": args.split,
        "date": str(date.today()),
        "garment_share_of_person": float(cloth.sum() / masks.sum()),
        "rows": rows,
    }
    atomic_write_bytes(args.json, json.dumps(report, indent=2).encode())
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

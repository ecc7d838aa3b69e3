"""Prepare's body fit (stage 5) alone, re-run on prepared subjects and compared with the truth.

Each SUBJECT is a synthetic subject folder (`monocloth synth --preset NAME`); `--prepared DIR` holds
what `bench_prepare.py --keep DIR` made from its video (DIR/<subject folder name>). The fit reads
only what prepare saved from the video — `prepare/landmarks.npz`, `masks/` and `cameras.npz` —
and runs `fit_body` with the default `BodyFitConfig` or the fields given by `--set NAME=VALUE`.
Reported per subject:

* **2D vertex displacement** (px, at the prepared resolution): every Anny vertex of the fitted body
  projected with prepare's cameras against the same vertex of the true body (the subject's
  `pose_gt`/`transl_gt` and phenotype) projected with the true cameras; median and 90th
  percentile over all frames and vertices, and the median over the training frames alone;
* the joint errors `bench_prepare.py` reports (PA-frame, PA-seq, cm);
* the fitted phenotype, and the fit's seconds.

The ground truth is read for the evaluation only.

    python examples/benchmarks/bench_bodyfit.py SUBJECT [SUBJECT ...] --prepared runs/prepared \
        [--set iterations=300 --set refine_iterations=0 ...] [--label NAME] [--json out.json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import imageio.v3 as iio
import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_prepare import camera_joints, cpu_name, similarity


def parse_config(items: list[str]):
    """A :class:`BodyFitConfig` with ``NAME=VALUE`` fields replaced (each parsed as its field's type)."""
    from monocloth_warp.prepare.bodyfit import BodyFitConfig

    base = BodyFitConfig()
    kinds = {f.name: type(getattr(base, f.name)) for f in dataclasses.fields(base)}
    changes = {}
    for item in items:
        name, _, value = item.partition("=")
        if name not in kinds:
            raise SystemExit(f"--set {item}: unknown BodyFitConfig field; expected one of {sorted(kinds)}")
        kind = kinds[name]
        changes[name] = value.lower() in ("1", "true", "yes") if kind is bool else kind(value)
    return dataclasses.replace(base, **changes)


def project(verts: np.ndarray, K: np.ndarray, viewmats: np.ndarray) -> np.ndarray:
    """``[N, V, 2]`` pixels of world points ``verts [N, V, 3]``, as prepare projects its body."""
    from monocloth_warp.prepare.pipeline import _project

    return _project(verts, SimpleNamespace(K=K, viewmats=viewmats))[0]


def posed_verts(body, pose: np.ndarray, transl: np.ndarray, phenotype) -> np.ndarray:
    """``[N, V, 3]`` the body's vertices posed in every frame (prepare's own posing)."""
    from monocloth_warp.prepare.pipeline import _posed_body

    shape = torch.as_tensor(np.asarray(phenotype), dtype=torch.float32)[None]
    return _posed_body(body, np.asarray(pose, np.float32), np.asarray(transl, np.float32), shape)


def evaluate(subject: Path, prepared: Path, body, config) -> dict:
    from monocloth_warp.prepare.bodyfit import fit_body
    from monocloth_warp.prepare.detect import Landmarks

    meta = json.loads((subject / "subject.json").read_text())
    prep = json.loads((prepared / "subject.json").read_text())
    n = len(prep["frames"])
    landmarks = Landmarks.load(prepared / "prepare" / "landmarks.npz", n)
    masks = np.stack([iio.imread(prepared / "masks" / f"{name}.png") >= 128 for name in prep["frames"]])
    cams = np.load(prepared / "cameras.npz")
    garment = prep["metadata"].get("garment", {}).get("name", "separates")
    start = time.perf_counter()
    fit = fit_body(body, landmarks, masks, cams["K"], cams["viewmats"], config)
    seconds = time.perf_counter() - start
    # 2D displacement of every vertex.
    true_cams, poses = np.load(subject / "cameras.npz"), np.load(subject / "poses.npz")
    true_phenotype = meta["body"]["shape"]["phenotype"]
    mine = project(posed_verts(body, fit.pose, fit.transl, fit.phenotype), cams["K"], cams["viewmats"])
    truth = project(
        posed_verts(body, poses["pose_gt"][:n], poses["transl_gt"][:n], true_phenotype),
        true_cams["K"][:n],
        true_cams["viewmats"][:n],
    )
    shift = np.linalg.norm(mine - truth, axis=-1)
    train = [prep["frames"].index(name) for name in prep["splits"]["train"]]
    # Joints, as bench_prepare.
    shape = torch.as_tensor(fit.phenotype, dtype=torch.float32)[None]
    mj = camera_joints(body, fit.pose, fit.transl, shape, cams["viewmats"])
    true_shape = torch.as_tensor(true_phenotype, dtype=torch.float32)[None]
    gj = camera_joints(body, poses["pose_gt"][:n], poses["transl_gt"][:n], true_shape, true_cams["viewmats"][:n])
    per_frame = np.array([np.linalg.norm(similarity(m, g) - g, axis=1).mean() for m, g in zip(mj, gj, strict=True)])
    whole = np.linalg.norm(similarity(mj.reshape(-1, 3), gj.reshape(-1, 3)).reshape(gj.shape) - gj, axis=-1).mean()
    return {
        "subject": subject.name,
        "preset": meta["metadata"].get("default_subject", {}).get("config", {}).get("garment"),
        "garment": garment,
        "frames": n,
        "size": [prep["image_size"]["width"], prep["image_size"]["height"]],
        "px_median": float(np.median(shift)),
        "px_p90": float(np.percentile(shift, 90)),
        "px_median_train": float(np.median(shift[train])),
        "joint_error_cm_pa_frame": float(per_frame.mean() * 100),
        "joint_error_cm_pa_sequence": float(whole * 100),
        "phenotype_fitted": [round(float(v), 3) for v in fit.phenotype],
        "phenotype_true": true_phenotype,
        "losses": fit.losses,
        "fit_seconds": seconds,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("subjects", nargs="+", type=Path)
    p.add_argument("--prepared", type=Path, required=True, help="folder of bench_prepare.py --keep")
    p.add_argument("--set", dest="changes", action="append", default=[], metavar="NAME=VALUE")
    p.add_argument("--label", default="", help="name of this variant in the table")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--json", type=Path)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    import warp as wp

    from monocloth_warp.body import load_body_model

    wp.config.log_level = wp.LOG_WARNING
    config = parse_config(args.changes)
    body = load_body_model("anny", upsample_vertices=0)
    rows = [evaluate(s, args.prepared / s.name, body, config) for s in args.subjects]
    label = args.label or (" ".join(args.changes) or "default")
    print("| variant | subject | px median / p90 (train median) | joint PA-frame / PA-seq cm | phenotype | fit s |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {label} | {r['subject']} ({r['garment']}) | {r['px_median']:.2f} / {r['px_p90']:.2f} "
            f"({r['px_median_train']:.2f}) | {r['joint_error_cm_pa_frame']:.2f} / "
            f"{r['joint_error_cm_pa_sequence']:.2f} | {r['phenotype_fitted']} | {r['fit_seconds']:.0f} |"
        )
    if args.json:
        doc = {
            "device": f"CPU ({cpu_name()}, {os.cpu_count()} cores), {args.threads} torch thread(s)",
            "config": dataclasses.asdict(config),
            "label": label,
            "rows": rows,
        }
        args.json.write_text(json.dumps(doc, indent=1))


if __name__ == "__main__":
    main()

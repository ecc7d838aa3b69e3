"""`monocloth prepare` against known truth: synthetic subjects rendered to mp4, prepared, compared.

For each subject (a cached synthetic subject folder, e.g. from `monocloth synth --preset NAME`):
its images are encoded to an H.264 mp4 (imageio-ffmpeg), `prepare_subject` runs on the video with
the subject's true focal length given as --focal (or the phone default with --no-focal), and:

* mask IoU of the prepared person masks vs the ground-truth masks (mean, min);
* joint error (cm): the 22 semantic joints of the prepared Anny body vs the ground-truth Anny
  joints (poses.npz pose_gt/transl_gt with the subject's phenotype), both in camera coordinates,
  after a per-frame similarity (Procrustes with scale) alignment — "PA-MPJPE"; and the same after
  one similarity for the whole sequence;
* cloth-mask IoU (cloth vs not, within the true person mask), and prepare's seconds per stage.

    python examples/benchmarks/bench_prepare.py SUBJECT [SUBJECT ...] [--frames 150] [--json out.json]

The ground truth is read for the evaluation only.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import imageio.v2 as iio2
import imageio.v3 as iio
import numpy as np
import torch


def cpu_name() -> str:
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
        return next(line.split(":", 1)[1].strip() for line in lines if line.startswith("model name"))
    except (OSError, StopIteration):
        return platform.processor() or platform.machine()


def encode_mp4(subject: Path, names: list[str], path: Path, fps: float) -> None:
    with iio2.get_writer(path, format="FFMPEG", fps=fps, codec="libx264", quality=9, macro_block_size=1) as w:
        for name in names:
            w.append_data(iio.imread(subject / "images" / f"{name}.png")[..., :3])


def similarity(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a [P, 3]`` moved onto ``b [P, 3]`` by the best similarity (Umeyama)."""
    ma, mb = a.mean(0), b.mean(0)
    A, B = a - ma, b - mb
    U, s, Vt = np.linalg.svd(B.T @ A)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    scale = (s * np.diag(D)).sum() / (A**2).sum()
    return scale * A @ R.T + mb


def camera_joints(body, pose, transl, shape, viewmats) -> np.ndarray:
    from monocloth_warp.body.rig import SEMANTIC_JOINTS

    idx = [body.data.bone(j, "drive") for j in SEMANTIC_JOINTS]
    with torch.no_grad():
        joints = body.joints(
            torch.as_tensor(pose, dtype=torch.float32), shape, torch.as_tensor(transl, dtype=torch.float32)
        )
    joints = joints[:, idx].double().numpy()
    return np.einsum("nij,nkj->nki", viewmats[:, :3, :3], joints) + viewmats[:, None, :3, 3]


def evaluate(subject: Path, frames: int, use_focal: bool, work: Path) -> dict:
    from monocloth_warp.body import load_body_model
    from monocloth_warp.body.anny_model import PHENOTYPES
    from monocloth_warp.prepare import PrepareOptions, prepare_subject

    meta = json.loads((subject / "subject.json").read_text())
    names = meta["frames"][:frames]
    config = meta["metadata"].get("default_subject", {}).get("config", {})
    video = work / f"{subject.name}.mp4"
    encode_mp4(subject, names, video, meta["fps"])
    cams = np.load(subject / "cameras.npz")
    focal = float(cams["K"][0, 0, 0]) if use_focal else None
    garment = {"dress": "dress", "skirt": "skirt"}.get(config.get("garment", ""), "separates")
    options = PrepareOptions(size=None, focal_px=focal, garment=garment)
    start = time.perf_counter()
    out = prepare_subject(video, work / subject.name, options, log=lambda line: print("  " + line, file=sys.stderr))
    seconds = time.perf_counter() - start
    prepared = json.loads((out / "subject.json").read_text())
    masks = np.stack([iio.imread(out / "masks" / f"{i:06d}.png") >= 128 for i in range(len(names))])
    truth = np.stack([iio.imread(subject / "masks" / f"{n}.png") >= 128 for n in names])
    iou = (masks & truth).sum((1, 2)) / (masks | truth).sum((1, 2))
    cloth_ids = [meta["labels"]["map"][c] for c in meta["labels"]["cloth"]]
    labels = np.stack([iio.imread(out / "labels" / f"{i:06d}.png") for i in range(len(names))])
    true_labels = np.stack([iio.imread(subject / "labels" / f"{n}.png") for n in names])
    cloth, true_cloth = np.isin(labels, cloth_ids) & truth, np.isin(true_labels, cloth_ids) & truth
    cloth_iou = float((cloth & true_cloth).sum() / max((cloth | true_cloth).sum(), 1))
    # Joints.
    body = load_body_model("anny", upsample_vertices=0)
    truth_body = load_body_model(
        "anny", phenotype=dict(zip(PHENOTYPES, meta["body"]["shape"]["phenotype"], strict=True)), upsample_vertices=0
    )
    poses, fitted = np.load(subject / "poses.npz"), np.load(out / "poses.npz")
    ours_cams = np.load(out / "cameras.npz")["viewmats"]
    phenotype = torch.as_tensor(prepared["body"]["shape"]["phenotype"], dtype=torch.float32)[None]
    mine = camera_joints(body, fitted["pose"], fitted["transl"], phenotype, ours_cams)
    gt = camera_joints(
        truth_body,
        poses["pose_gt"][: len(names)],
        poses["transl_gt"][: len(names)],
        None,
        cams["viewmats"][: len(names)],
    )
    per_frame = np.array([np.linalg.norm(similarity(m, g) - g, axis=1).mean() for m, g in zip(mine, gt, strict=True)])
    whole = np.linalg.norm(similarity(mine.reshape(-1, 3), gt.reshape(-1, 3)).reshape(gt.shape) - gt, axis=-1).mean()
    return {
        "subject": subject.name,
        "garment": config.get("garment"),
        "skin_tone": config.get("skin_tone"),
        "camera": config.get("camera"),
        "motion": config.get("motion"),
        "frames": len(names),
        "size": [prepared["image_size"]["width"], prepared["image_size"]["height"]],
        "focal": "true focal (--focal)" if use_focal else "phone default",
        "mask_iou_mean": float(iou.mean()),
        "mask_iou_min": float(iou.min()),
        "cloth_iou": cloth_iou,
        "joint_error_cm_pa_frame": float(per_frame.mean() * 100),
        "joint_error_cm_pa_sequence": float(whole * 100),
        "seconds": seconds,
        "stage_seconds": prepared["metadata"]["seconds"],
        "phenotype_fitted": prepared["body"]["shape"]["phenotype"],
        "phenotype_true": meta["body"]["shape"]["phenotype"],
        "prepared": str(out),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("subjects", nargs="+", type=Path)
    p.add_argument("--frames", type=int, default=150)
    p.add_argument("--no-focal", action="store_true", help="use the phone-default focal length, not the true one")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--keep", type=Path, help="keep the prepared subjects in this folder")
    p.add_argument("--json", type=Path)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        work = args.keep or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        for subject in args.subjects:
            rows.append(evaluate(subject, args.frames, not args.no_focal, work))
    header = ("subject", "garment / skin / camera", "frames", "mask IoU mean (min)", "cloth IoU",
              "joint err PA-frame / PA-seq (cm)", "seconds")  # fmt: skip
    print("| " + " | ".join(header) + " |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        cells = (
            f"{r['subject']} | {r['garment']} / {r['skin_tone']} / {r['camera']} | {r['frames']}",
            f"{r['mask_iou_mean']:.3f} ({r['mask_iou_min']:.3f}) | {r['cloth_iou']:.3f}",
            f"{r['joint_error_cm_pa_frame']:.1f} / {r['joint_error_cm_pa_sequence']:.1f} | {r['seconds']:.0f}",
        )
        print("| " + " | ".join(cells) + " |")
    if args.json:
        doc = {
            "device": f"CPU ({cpu_name()}, {os.cpu_count()} cores), {args.threads} torch thread(s)",
            "rows": rows,
        }
        args.json.write_text(json.dumps(doc, indent=1))


if __name__ == "__main__":
    main()

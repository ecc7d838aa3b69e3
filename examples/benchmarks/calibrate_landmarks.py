"""Where MediaPipe's landmarks sit relative to Anny's joints: the table of `prepare`'s body fit.

`monocloth_warp.prepare.bodyfit.LANDMARK_OFFSETS` holds, per landmark, a fixed offset from the joint it
names, in the canonical frame of the joint's drive bone. This script learns it again from synthetic
subjects whose truth is known, reading what `bench_prepare.py --keep DIR` saved from their videos
(`DIR/<subject>/prepare/landmarks.npz`) and the subjects' true poses, phenotypes and cameras (read
here only, to make the table): least squares of the reprojection error (a soft L1, visibility-
weighted) over every frame of the calibration subjects, the left and right sides averaged with the
right mirrored. It then reports the landmark-to-joint distance in pixels with and without the
offsets on the calibration subjects and on others (`--check`), which should not be the same.

    python examples/benchmarks/bench_prepare.py CAL1 CAL2 CAL3 --keep runs/prepared-cal
    python examples/benchmarks/calibrate_landmarks.py CAL1 CAL2 CAL3 --prepared runs/prepared-cal \\
        --check S1 S2 S3 --check-prepared runs/prepared-bodyfit
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch


def load(body, subject: Path, prepared: Path, bones: list[int], landmarks: list[int]) -> dict:
    meta = json.loads((subject / "subject.json").read_text())
    poses, cams = np.load(subject / "poses.npz"), np.load(subject / "cameras.npz")
    marks = np.load(prepared / subject.name / "prepare" / "landmarks.npz")
    n = marks["points"].shape[0]
    shape = torch.tensor(meta["body"]["shape"]["phenotype"], dtype=torch.float32)[None]
    pose = torch.as_tensor(poses["pose_gt"][:n], dtype=torch.float32)
    with torch.no_grad():
        transforms, joints = body.posed_bones(pose, shape, torch.as_tensor(poses["transl_gt"][:n], dtype=torch.float32))
    weight = marks["visibility"][:, landmarks] * marks["found"][:, None]
    return {
        "joints": joints[:, bones], "rot": transforms[:, bones, :3, :3],
        "points": torch.as_tensor(marks["points"][:, landmarks]),
        "weight": torch.as_tensor(weight, dtype=torch.float32),
        "K": torch.as_tensor(cams["K"][:n], dtype=torch.float32),
        "viewmats": torch.as_tensor(cams["viewmats"][:n], dtype=torch.float32),
    }  # fmt: skip


def project(d: dict, offsets: torch.Tensor) -> torch.Tensor:
    world = d["joints"] + torch.einsum("nkij,kj->nki", d["rot"], offsets)
    cam = world @ d["viewmats"][:, :3, :3].transpose(1, 2) + d["viewmats"][:, None, :3, 3]
    uv = cam[..., :2] / cam[..., 2:3]
    return uv @ d["K"][:, :2, :2].transpose(1, 2) + d["K"][:, None, :2, 2]


def distance(data: list[dict], offsets: torch.Tensor) -> torch.Tensor:
    """``[S, K]`` visibility-weighted mean landmark-to-model distance in pixels per subject and landmark."""
    rows = []
    for d in data:
        r = (project(d, offsets) - d["points"]).norm(dim=-1)
        rows.append((r * d["weight"]).sum(0) / d["weight"].sum(0).clamp_min(1e-9))
    return torch.stack(rows)


def main() -> None:
    from monocloth_warp.body import load_body_model
    from monocloth_warp.prepare.bodyfit import JOINT_LANDMARKS, LANDMARK_OFFSETS, _landmark_index, landmark_offset

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("subjects", nargs="+", type=Path, help="calibration subjects (synthetic, with pose_gt)")
    p.add_argument("--prepared", type=Path, required=True, help="bench_prepare.py --keep folder of the subjects")
    p.add_argument("--check", nargs="*", type=Path, default=[], help="other subjects to report on")
    p.add_argument("--check-prepared", type=Path, help="bench_prepare.py --keep folder of the --check subjects")
    p.add_argument("--steps", type=int, default=400)
    args = p.parse_args()
    torch.set_num_threads(1)
    body = load_body_model("anny", upsample_vertices=0)
    names = list(JOINT_LANDMARKS)
    bones = [body.data.bone(JOINT_LANDMARKS[n], "drive") for n in names]
    marks = [_landmark_index(n) for n in names]
    cal = [load(body, s, args.prepared, bones, marks) for s in args.subjects]
    check = [load(body, s, args.check_prepared or args.prepared, bones, marks) for s in args.check]
    offsets = torch.zeros(len(names), 3, requires_grad=True)
    optimizer = torch.optim.Adam([offsets], lr=2e-3)
    for _ in range(args.steps):
        loss = sum((((project(d, offsets) - d["points"]).square().sum(-1) + 1).sqrt() - 1).mul(d["weight"]).sum()
                   / d["weight"].sum() for d in cal)  # fmt: skip
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    learned = offsets.detach()
    table = {}
    for part in sorted({n.split("_", 1)[1] for n in names}, key=lambda x: names.index(f"left_{x}")):
        left, right = learned[names.index(f"left_{part}")], learned[names.index(f"right_{part}")]
        table[part] = tuple(round(float(v), 3) for v in ((left[0] - right[0]) / 2, (left[1] + right[1]) / 2,
                                                         (left[2] + right[2]) / 2))  # fmt: skip
    print("LANDMARK_OFFSETS learned here (metres, left side; the right mirrored):")
    for part, value in table.items():
        print(f'    "{part}": {value},')
    shipped = torch.tensor([landmark_offset(n) for n in names])
    print(f"shipped table {'equal' if all(table[k] == LANDMARK_OFFSETS[k] for k in table) else 'differs'}")
    zero = torch.zeros_like(shipped)
    print("| subjects | landmark | joint itself px | with the shipped offsets px |")
    print("|---|---|---|---|")
    for label, data in (("calibration", cal), ("check", check)):
        if not data:
            continue
        before, after = distance(data, zero).mean(0), distance(data, shipped).mean(0)
        for k, name in enumerate(names):
            print(f"| {label} | {name} | {before[k]:.2f} | {after[k]:.2f} |")
        print(f"| {label} | **mean** | **{before.mean():.2f}** | **{after.mean():.2f}** |")


if __name__ == "__main__":
    main()

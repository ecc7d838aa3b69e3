"""Benchmark the SMPL → Anny retarget and its silhouette fit on subjects whose Anny motion is known.

Each Anny subject with ground truth is turned into a SMPL-layout subject: its Anny motion is written
as SMPL axis-angle by the inverse map (:meth:`SmplRetarget.from_body`, the *same* semantic-joint
correspondence the retarget uses, so this measures the rest-pose handling, the phenotype and
translation recovery and the fit, not the correspondence), its translation is SMPL's (the pelvis is
placed as if SMPL's rest pelvis were ``--shift`` metres from Anny's default one, which the retarget
does not know), and its phenotype is forgotten (the fit starts from the default). Then
:func:`~monocloth_warp.training.retarget.fit_retarget` runs and the semantic joints' positions are
compared with the ground-truth Anny joints: before the fit (retarget only, default phenotype, no
offset) and after it, in cm, mean and max over the 22 joints and every frame (held-out frames get
interpolated corrections).

Subjects: ``tiny`` (10 frames of Anny turning at 48², body only, rendered here) and ``default`` (the
default synthetic subject, 147 frames at 384², generated on first use and cached), or folders.

    python examples/benchmarks/bench_retarget.py [--subjects tiny default] [--threads 1] [--json PATH]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import sys
import tempfile
import time
from pathlib import Path

import torch

from monocloth_warp.body import builtin_motion, load_body_model
from monocloth_warp.body.anny_model import PHENOTYPES
from monocloth_warp.body.retarget import SmplRetarget
from monocloth_warp.body.rig import SEMANTIC_JOINTS
from monocloth_warp.data import Body, Subject, load_subject
from monocloth_warp.data.files import atomic_write_bytes
from monocloth_warp.training.retarget import RetargetConfig, fit_retarget, initial_poses, smpl_motion


def tiny_subject(folder: Path, body) -> Path:
    """10 frames of ``turn_and_swing`` at 48×48, the body alone, rendered by the ray caster."""
    from monocloth_warp.data.cameras import CameraPath
    from monocloth_warp.synth.scene import SynthConfig, SynthMesh, synthesize_subject

    motion = builtin_motion("turn_and_swing", body, duration=10 / 30)
    pose, transl = motion.poses[:10], motion.transl[:10]
    verts = body.forward(pose, transl=transl).verts
    colours = torch.tensor([0.8, 0.6, 0.5]).expand(body.template.num_verts, 3)
    config = SynthConfig(width=48, height=48, camera=CameraPath("static", distance=2.6, height=0.1))
    meshes = [SynthMesh("body", "body", verts, body.template.faces, vertex_colors=colours)]
    path = folder / "tiny"
    synthesize_subject(
        path, meshes, config, poses={"pose": pose.numpy(), "transl": transl.numpy()}, body=Body("anny", {})
    )
    return path


def as_smpl(subject: Subject, retarget: SmplRetarget, default_pelvis: torch.Tensor, shift: torch.Tensor):
    """The SMPL-layout subject of an Anny subject, and its ground-truth ``(pose, transl, phenotype)``."""
    poses = subject.poses
    pose = poses.get("pose_gt", poses["pose"]).double()
    transl = poses.get("transl_gt", poses["transl"]).double()
    values = subject.body.shape.get("phenotype")
    phenotype = torch.full((6,), 0.5, dtype=torch.float64) if values is None else values.double().reshape(6)
    named = dict(zip(PHENOTYPES, phenotype.tolist(), strict=True))
    body_gt = load_body_model("anny", phenotype=named, upsample_vertices=0, dtype=torch.float64)
    rotvec = retarget.from_body(pose)
    pelvis = body_gt.rest_joints[0] + transl  # Anny's ground-truth pelvis
    smpl_transl = pelvis - (default_pelvis + shift)  # SMPL's, were its rest pelvis default_pelvis + shift
    n = len(subject)
    smpl = dataclasses.replace(
        subject,
        poses={"global_orient": rotvec[:, 0], "body_pose": rotvec[:, 1:].reshape(n, -1), "transl": smpl_transl},
        body=Body("smpl", {"betas": torch.zeros(10, dtype=torch.float64)}),
    )
    return smpl, body_gt.joints(pose, transl=transl), phenotype


def joint_errors(body, drive, pose, transl, phenotype, truth) -> torch.Tensor:
    """``[N, 22]`` distances (cm) of the semantic joints to the ground truth."""
    joints = body.joints(pose.double(), phenotype.double()[None], transl.double())
    return (joints[:, drive] - truth[:, drive]).norm(dim=-1) * 100


def summary(errors: torch.Tensor) -> tuple[float, float]:
    return (float(errors.mean()), float(errors.max())) if errors.numel() else (float("nan"), float("nan"))


def run_one(name: str, path: Path, body, config: RetargetConfig, shift: torch.Tensor) -> dict:
    retarget = SmplRetarget(body)
    body64 = body.to(dtype=torch.float64)
    subject = load_subject(path)
    smpl, truth, phenotype = as_smpl(subject, retarget, body64.rest_joints[0], shift)
    drive = torch.tensor([body.data.bone(j) for j in SEMANTIC_JOINTS])
    pose0, base0 = initial_poses(retarget, body64, smpl_motion(smpl))
    before = joint_errors(body64, drive, pose0, base0, body64.default_shape, truth)
    start = time.perf_counter()
    result = fit_retarget(smpl, body, config)
    seconds = time.perf_counter() - start
    after = joint_errors(body64, drive, result.pose, result.transl, result.phenotype, truth)
    test = subject.splits.get("test", torch.zeros(0, dtype=torch.int64))
    return {
        "subject": name,
        "frames": len(subject),
        "size": f"{subject.frames.width}x{subject.frames.height}",
        "key_frames": int(result.key_frames.numel()),
        "joint_cm_before": summary(before),
        "joint_cm_after": summary(after),
        "joint_cm_after_held_out": summary(after[test]),
        "silhouette_before": result.before,
        "silhouette_after": result.after,
        "pelvis_offset_true": shift.tolist(),
        "pelvis_offset_fit": result.pelvis_offset.tolist(),
        "phenotype_true": dict(zip(PHENOTYPES, phenotype.tolist(), strict=True)),
        "phenotype_fit": dict(zip(PHENOTYPES, result.phenotype.tolist(), strict=True)),
        "seconds": seconds,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--subjects", nargs="+", default=["tiny", "default"], help="tiny, default or folders")
    parser.add_argument("--shift", type=float, nargs=3, default=[0.02, -0.25, 0.03], metavar=("X", "Y", "Z"),
                        help="SMPL's rest pelvis minus Anny's, metres (unknown to the retarget)")  # fmt: skip
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--json", type=Path, help="also write the results here")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    body = load_body_model("anny", upsample_vertices=0)
    config = RetargetConfig()
    shift = torch.tensor(args.shift, dtype=torch.float64)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.subjects:
            if name == "tiny":
                path = tiny_subject(Path(tmp), body)
            elif name == "default":
                from monocloth_warp.synth.default_subject import make_default_subject

                path = make_default_subject(log=lambda s: None)
            else:
                path = Path(name)
            rows.append(run_one(name, path, body, config, shift))
    print("| subject | frames | key | joints before (cm, mean / max) | after | after, held-out frames | silhouette "
          "before → after | δ (m) | s |")  # fmt: skip
    print("|" + "---|" * 9)
    for r in rows:
        b, a, t = r["joint_cm_before"], r["joint_cm_after"], r["joint_cm_after_held_out"]
        offset = ", ".join(f"{v:+.3f}" for v in r["pelvis_offset_fit"])
        print(f"| {r['subject']} | {r['frames']} ({r['size']}) | {r['key_frames']} | {b[0]:.1f} / {b[1]:.1f} | "
              f"{a[0]:.1f} / {a[1]:.1f} | {t[0]:.1f} / {t[1]:.1f} | {r['silhouette_before']:.4f} → "
              f"{r['silhouette_after']:.4f} | ({offset}) | {r['seconds']:.1f} |")  # fmt: skip
        fit = ", ".join(f"{k} {v:.2f}" for k, v in r["phenotype_fit"].items())
        true = ", ".join(f"{k} {v:.2f}" for k, v in r["phenotype_true"].items())
        print(f"  phenotype fit: {fit}\n  phenotype true: {true}")
    if args.json is not None:
        report = {
            "workload": {"shift_m": args.shift, "config": dataclasses.asdict(config), "threads": args.threads},
            "device": {
                "cpu": platform.processor() or platform.machine(),
                "python": sys.version.split()[0],
                "torch": torch.__version__,
            },
            "rows": rows,
        }
        atomic_write_bytes(args.json, (json.dumps(report, indent=1) + "\n").encode())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Benchmark clothing transfer and pose refinement on the upsampled Anny template (the avatar's).

Clothing transfer (``monocloth_warp.avatar.cloth_binding``): a fitted-looking top (torso, shoulders and
upper arms of the default body, 6 mm off the skin with smooth bumps of ±8 mm, so a few patches sit
inside it) moves onto other phenotypes. Per target body: the share of cloth points inside the body
if A's positions were copied as they are, before (after binding) and after the resolution; the
share within the margin; the deepest penetration; the largest move; the times of binding and
resolution; and, side by side in the same run, the time that querying *every* point against the
body at every step would take (the resolution queries only points its Lipschitz bound cannot clear).

Pose refinement (``monocloth_warp.body.refine``): milliseconds per ``fit_poses`` step against the MSE
of posed upsampled vertices, for 1 and 8 frames, and the vertex error before/after 100 steps.

    python examples/benchmarks/bench_transfer_refine.py [--device cpu|cuda] [--json PATH]

Prints two tables and writes JSON (workload, device, versions, numbers).
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import roma
import torch
import warp as wp

from monocloth_warp.avatar.cloth_binding import (
    TransferConfig,
    bind_cloth,
    cloth_faces,
    resolve_penetrations,
    vertex_normals,
)
from monocloth_warp.body import PoseCorrections, PoseFitConfig, fit_poses, load_body_model
from monocloth_warp.body.rig import SEMANTIC_JOINTS
from monocloth_warp.data.files import atomic_write_bytes
from monocloth_warp.kernels import body_signed_distance

TARGETS = {
    "heavier, taller": {"weight": 0.9, "height": 0.8},
    "muscular, heavy": {"muscle": 0.9, "weight": 0.9},
    "thin, short": {"weight": 0.1, "height": 0.2},
    "older man": {"gender": 1.0, "age": 0.9},
}
TOP_BONES = ["root", "pelvis.L", "pelvis.R", "neck01", *(f"spine0{k}" for k in range(1, 6))]
TOP_BONES += [f"{b}.{s}" for b in ("clavicle", "shoulder01", "upperarm01", "upperarm02") for s in "LR"]


def synchronize(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def seconds(fn, device: torch.device):
    synchronize(device)
    start = time.perf_counter()
    out = fn()
    synchronize(device)
    return out, time.perf_counter() - start


def fitted_top(body, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    tpl = body.upsampled
    mask = tpl.bone_region([body.joint_index(b) for b in TOP_BONES]) & tpl.part_mask("body")
    verts = tpl.verts
    centres = verts[mask][torch.randperm(int(mask.sum()), generator=gen)[:12].to(verts.device)]
    heights = (0.016 * (torch.rand(12, generator=gen) - 0.5)).to(verts.device)
    bumps = torch.exp(-(verts[:, None] - centres[None]).square().sum(-1) / (2 * 0.06**2))
    offset = 0.006 + (heights * bumps).sum(1)
    return verts + offset[:, None] * vertex_normals(verts, tpl.faces), mask


def transfer_rows(body, device: torch.device) -> list[dict]:
    gen = torch.Generator().manual_seed(0)
    positions_a, mask = fitted_top(body, gen)
    verts_a, faces = body.upsampled.verts, body.upsampled.faces
    config = TransferConfig()
    garment = cloth_faces(faces, mask)
    rows = []
    for name, phenotype in TARGETS.items():
        verts_b = body.canonical_verts(body.shape_from_named(phenotype), upsampled=True)[0]
        copied = body_signed_distance(positions_a[mask], verts_b, faces)
        bind_cloth(verts_a, verts_b, faces, positions_a, mask)  # warm-up (Warp modules, caches)
        bound, bind_s = seconds(lambda vb=verts_b: bind_cloth(verts_a, vb, faces, positions_a, mask), device)
        resolve = lambda vb=verts_b, x=bound: resolve_penetrations(x, garment, vb, faces, config)  # noqa: E731
        (_, report), resolve_s = seconds(resolve, device)
        full = bound.detach()

        def every_point_every_step(vb=verts_b, x=full):
            for _ in range(config.steps):
                body_signed_distance(x, vb, faces, check_values=False)

        _, full_queries_s = seconds(every_point_every_step, device)
        rows.append(
            {
                "target": name,
                "phenotype": phenotype,
                "cloth_points": int(mask.sum()),
                "inside_if_copied": float((copied < 0).double().mean()),
                **{k: getattr(report, k) for k in report.__dataclass_fields__},
                "bind_s": bind_s,
                "resolve_s": resolve_s,
                "full_queries_s": full_queries_s,
                "query_pruning_ratio": full_queries_s / resolve_s,
            }
        )
    return rows


def refine_rows(body, device: torch.device) -> list[dict]:
    gen = torch.Generator().manual_seed(1)
    joints = [body.data.bone(n) for n in SEMANTIC_JOINTS]
    rows = []
    for frames in (1, 8):
        true = body.identity_pose(frames)
        true[:, joints] = roma.rotvec_to_rotmat(0.3 * torch.randn(frames, len(joints), 3, generator=gen).to(device))
        transl = torch.zeros(frames, 3, device=device)
        noise = roma.rotvec_to_rotmat(0.08 * torch.randn(frames, len(joints), 3, generator=gen).to(device))
        estimate = true.clone()
        estimate[:, joints] = noise @ true[:, joints]
        shifted = transl + 0.03 * torch.randn(frames, 3, generator=gen).to(device)
        with torch.no_grad():
            target = body(true, transl=transl, upsampled=True).verts

        def loss(pose, t, index, target=target):
            verts = body(pose, transl=t, upsampled=True, check_values=False).verts
            return (verts - target[index]).square().sum(-1).mean()

        corrections = PoseCorrections.for_body(body, estimate, shifted)
        with torch.no_grad():
            pose0, transl0 = corrections()
            before = (body(pose0, transl=transl0, upsampled=True).verts - target).norm(dim=-1).mean()
        config = PoseFitConfig(steps=100)
        result, fit_s = seconds(lambda c=corrections, f=loss, k=config: fit_poses(c, f, None, k), device)
        with torch.no_grad():
            after = (body(result.pose, transl=result.transl, upsampled=True).verts - target).norm(dim=-1).mean()
        rows.append(
            {
                "frames": frames,
                "vertices": body.upsampled.num_verts,
                "steps": config.steps,
                "ms_per_step": 1e3 * fit_s / config.steps,
                "vertex_error_before_mm": 1e3 * float(before),
                "vertex_error_after_mm": 1e3 * float(after),
            }
        )
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu", help="torch device: cpu or cuda[:i]")
    parser.add_argument(
        "--json", type=Path, default=None, help="output (default runs/bench_transfer_refine_<device>.json)"
    )
    args = parser.parse_args(argv)
    wp.config.log_level = wp.LOG_WARNING
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        print("CUDA is not available", file=sys.stderr)
        return 1
    body = load_body_model("anny", device=device)

    transfer = transfer_rows(body, device)
    print(
        f"clothing transfer of a fitted top on the upsampled Anny template "
        f"({body.upsampled.num_verts} vertices) on {device}"
    )
    print(
        f"{'target':>16} {'points':>7} {'in,copied':>10} {'in before':>10} {'in after':>9} {'<margin':>16} "
        f"{'depth mm':>13} {'move mm':>8} {'bind s':>7} {'resolve s':>10} {'all-query s':>12} {'ratio':>6}"
    )
    for r in transfer:
        print(
            f"{r['target']:>16} {r['cloth_points']:>7} {r['inside_if_copied']:>10.3f} {r['inside_before']:>10.4f} "
            f"{r['inside_after']:>9.4f} {r['within_margin_before']:>7.3f} -> {r['within_margin_after']:.4f} "
            f"{1e3 * r['max_depth_before']:>5.2f} -> {1e3 * r['max_depth_after']:.2f} "
            f"{1e3 * r['max_displacement']:>8.1f} "
            f"{r['bind_s']:>7.3f} {r['resolve_s']:>10.2f} {r['full_queries_s']:>12.2f} {r['query_pruning_ratio']:>6.1f}"
        )
    refine = refine_rows(body, device)
    print(f"\nfit_poses against posed upsampled vertices on {device}")
    print(f"{'frames':>7} {'ms/step':>8} {'error before mm':>16} {'after 100 steps mm':>19}")
    for r in refine:
        print(
            f"{r['frames']:>7} {r['ms_per_step']:>8.1f} {r['vertex_error_before_mm']:>16.2f} "
            f"{r['vertex_error_after_mm']:>19.3f}"
        )

    result = {
        "workload": "transfer_cloth stages (bind, resolve) of a fitted top onto 4 Anny phenotypes; fit_poses steps",
        "device": str(device),
        "device_name": torch.cuda.get_device_name(device) if device.type == "cuda" else platform.processor(),
        "threads": torch.get_num_threads(),
        "versions": {"torch": torch.__version__, "warp": wp.__version__, "python": platform.python_version()},
        "transfer_config": TransferConfig().__dict__,
        "transfer": transfer,
        "refine": refine,
    }
    path = args.json or Path("runs") / f"bench_transfer_refine_{device.type}.json"
    atomic_write_bytes(path, json.dumps(result, indent=2).encode())
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Benchmark the body model: load times, forward kinematics, and skinning of the upsampled template.

Measured side by side in one run (these machines are noisy), for batch sizes 1 and 16:

* ``forward``: ``body.forward(pose, transl=..., upsampled=True)`` — FK of 104 bones + skinning of
  the ~55k-vertex upsampled Anny template (the avatar's per-step body cost);
* ``forward+backward``: the same with gradients to the pose (rotation vectors) and translation;
* ``skin``: ``skin_points`` on the upsampled template alone, Warp kernel vs the pure-torch reference
  of the same math (``monocloth_warp.kernels.reference``), forward and forward+backward;
* ``fk``: forward kinematics and bone transforms alone;
* load times: cold (empty project cache; Anny's own cache as it is) with ``--cold``, and cached.

    python examples/benchmarks/bench_body.py [--device cpu|cuda] [--cold] [--json PATH]

Prints a table and writes JSON (workload, device, versions, times in ms, ratios, achieved bandwidth).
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

import roma
import torch
import torch.utils.benchmark as tbench
import warp as wp

from monocloth_warp.body import load_body_model
from monocloth_warp.body.kinematics import relative_bone_transforms
from monocloth_warp.data.files import atomic_write_bytes
from monocloth_warp.kernels import reference, skin_points


def timed(fn, min_run_time: float) -> float:
    """Median milliseconds of ``fn()`` (torch's benchmark timer synchronises CUDA)."""
    fn()  # warm-up: Warp module loads, CUDA kernels, caches
    return tbench.Timer(stmt="fn()", globals={"fn": fn}).blocked_autorange(min_run_time=min_run_time).median * 1e3


def load_times(cold: bool) -> dict[str, float]:
    """Seconds for ``load_body_model('anny')``: cold (fresh project cache) if asked, then cached."""
    out = {}
    if cold:
        with tempfile.TemporaryDirectory() as tmp:
            previous = os.environ.get("MONOCLOTH_CACHE_DIR")
            os.environ["MONOCLOTH_CACHE_DIR"] = tmp
            try:
                start = time.perf_counter()
                load_body_model("anny")
                out["cold_s"] = time.perf_counter() - start
            finally:
                if previous is None:
                    os.environ.pop("MONOCLOTH_CACHE_DIR")
                else:
                    os.environ["MONOCLOTH_CACHE_DIR"] = previous
    load_body_model("anny")  # make sure the real cache holds the entry
    start = time.perf_counter()
    load_body_model("anny")
    out["cached_s"] = time.perf_counter() - start
    return out


def skin_bytes(num_points: int, k: int, joints: int, batch: int, itemsize: int) -> int:
    """Bytes a skinning forward must move at least: points, weights, indices, bones, posed, blended."""
    return itemsize * (num_points * 3 + num_points * k + batch * (joints * 16 + num_points * 12)) + 4 * num_points * k


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu", help="torch device: cpu or cuda[:i]")
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 16])
    parser.add_argument("--cold", action="store_true", help="also time a load with an empty project cache")
    parser.add_argument("--min-run-time", type=float, default=1.0, help="seconds of timing per measurement")
    parser.add_argument("--json", type=Path, default=None, help="output (default runs/bench_body_<device>.json)")
    args = parser.parse_args(argv)
    wp.config.log_level = wp.LOG_WARNING
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        print("CUDA is not available", file=sys.stderr)
        return 1

    loads = load_times(args.cold)
    body = load_body_model("anny", device=device)
    tpl = body.upsampled
    rows = []
    g = torch.Generator().manual_seed(0)
    for batch in args.batches:
        rotvec = (0.3 * torch.randn(batch, body.num_joints, 3, generator=g)).to(device)
        transl = torch.randn(batch, 3, generator=g).to(device)
        pose = roma.rotvec_to_rotmat(rotvec)
        bone_transforms, _ = body.forward(pose, transl=transl, upsampled=True)

        def forward(pose=pose, transl=transl):
            return body.forward(pose, transl=transl, upsampled=True, check_values=False)

        def forward_backward(rotvec=rotvec, transl=transl):
            r = rotvec.detach().requires_grad_()
            t = transl.detach().requires_grad_()
            _, verts = body.forward(roma.rotvec_to_rotmat(r), transl=t, upsampled=True, check_values=False)
            verts.sum().backward()

        def fk(pose=pose, transl=transl):
            rot, pos = body.skeleton.forward_kinematics(pose, body.rest_joints, transl)
            return relative_bone_transforms(rot, pos, body.canonical_rotations, body.canonical_joints)

        def skin(op, transforms=bone_transforms, grad=False):
            def run():
                points = tpl.verts.detach().requires_grad_(grad)
                bones = transforms.detach().requires_grad_(grad)
                posed, blended = op(points, bones, tpl.skin_weights, tpl.skin_indices, check_values=False)
                if grad:
                    (posed.sum() + blended.sum()).backward()

            return run

        row = {
            "batch": batch,
            "vertices": tpl.num_verts,
            "bones": body.num_joints,
            "influences": tpl.skin_indices.shape[1],
        }
        row["forward_ms"] = timed(forward, args.min_run_time)
        row["forward_backward_ms"] = timed(forward_backward, args.min_run_time)
        row["fk_ms"] = timed(fk, args.min_run_time)
        row["skin_warp_ms"] = timed(skin(skin_points), args.min_run_time)
        row["skin_torch_ms"] = timed(skin(reference.skin_points), args.min_run_time)
        row["skin_fwd_bwd_warp_ms"] = timed(skin(skin_points, grad=True), args.min_run_time)
        row["skin_fwd_bwd_torch_ms"] = timed(skin(reference.skin_points, grad=True), args.min_run_time)
        row["skin_speedup"] = row["skin_torch_ms"] / row["skin_warp_ms"]
        row["skin_fwd_bwd_speedup"] = row["skin_fwd_bwd_torch_ms"] / row["skin_fwd_bwd_warp_ms"]
        nbytes = skin_bytes(tpl.num_verts, row["influences"], body.num_joints, batch, tpl.verts.element_size())
        row["skin_warp_GBps"] = nbytes / (row["skin_warp_ms"] * 1e-3) / 1e9
        rows.append(row)

    header = f"{'B':>3} {'forward':>9} {'fwd+bwd':>9} {'fk':>8} {'skin warp':>10} {'skin torch':>11} {'ratio':>6}"
    header += f" {'skin f+b warp':>14} {'skin f+b torch':>15} {'ratio':>6} {'GB/s':>7}"
    print(f"body forward + skinning of the upsampled Anny template ({tpl.num_verts} vertices) on {device}; ms (median)")
    print(header)
    for r in rows:
        print(
            f"{r['batch']:>3} {r['forward_ms']:>9.2f} {r['forward_backward_ms']:>9.2f} {r['fk_ms']:>8.2f} "
            f"{r['skin_warp_ms']:>10.2f} {r['skin_torch_ms']:>11.2f} {r['skin_speedup']:>6.2f} "
            f"{r['skin_fwd_bwd_warp_ms']:>14.2f} {r['skin_fwd_bwd_torch_ms']:>15.2f} {r['skin_fwd_bwd_speedup']:>6.2f} "
            f"{r['skin_warp_GBps']:>7.1f}"
        )
    print("load_body_model('anny'): " + ", ".join(f"{k[:-2]} {v:.2f} s" for k, v in loads.items()))

    result = {
        "workload": "load_body_model('anny'); forward (FK + skin_points) of the upsampled template; skin_points alone",
        "device": str(device),
        "device_name": torch.cuda.get_device_name(device) if device.type == "cuda" else platform.processor(),
        "threads": torch.get_num_threads(),
        "versions": {"torch": torch.__version__, "warp": wp.__version__, "python": platform.python_version()},
        "loads": loads,
        "rows": rows,
    }
    path = args.json or Path("runs") / f"bench_body_{device.type}.json"
    atomic_write_bytes(path, json.dumps(result, indent=2).encode())
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

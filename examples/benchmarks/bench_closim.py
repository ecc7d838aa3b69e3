"""CloSim's forward + backward, the formulation as written against the one the fit runs, side by side.

"as written" is :func:`~monocloth_warp.avatar.closim.forward_as_written` (the GraphConv layers on each frame's
concatenated ``[feat_cano ‖ influence ⊗ pose]``, then ``torch.nn.GRU``) with the graph aggregation of the
Warp kernel (``SPMM_LAYOUT="rows"`` on the CPU, ``"features"`` on CUDA): what a training step ran before the
split. "now" is :class:`~monocloth_warp.avatar.closim.CloSim` as the fit calls it, and "now, bfloat16" the
same with ``closim.matmul = "bfloat16"`` (its GRU's and MLP's products from bfloat16 operands; on the CPU
only). All get the same weights, inputs and cotangents (gradients for the parameters, the canonical
features and the pose); the calls alternate, and the table gives median milliseconds and each one's
largest differences from "as written"::

    python examples/benchmarks/bench_closim.py [--nodes 3052] [--threads 1] [--repeats 15] [--json out.json]

The defaults are the default subject's cloth set (3,052 Gaussians, ~2.9 edges each, a window of 3 frames)
and the paper's CloSim sizes.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import statistics
import sys
import time
from pathlib import Path

import torch

from monocloth_warp.avatar.closim import CloSim, CloSimConfig, forward_as_written
from monocloth_warp.kernels import edges_from_faces, graph


def grid_mesh(num_vertices: int) -> tuple[torch.Tensor, torch.Tensor]:
    """A triangulated grid with about ``num_vertices`` vertices and its edges (~3 per vertex, as a garment)."""
    cols = max(2, int(round(num_vertices**0.5)))
    rows = max(2, num_vertices // cols)
    i = torch.arange((rows - 1) * (cols - 1))
    a = (i // (cols - 1)) * cols + i % (cols - 1)
    faces = torch.cat([torch.stack([a, a + 1, a + cols], 1), torch.stack([a + 1, a + cols + 1, a + cols], 1)])
    return faces, edges_from_faces(faces)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--nodes", type=int, default=3052, help="cloth Gaussians")
    p.add_argument("--frames", type=int, default=3, help="window frames")
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", type=int, default=1, help="torch threads")
    p.add_argument("--repeats", type=int, default=15)
    p.add_argument("--root-motion", action="store_true", help="CloSim reads the root's motion")
    p.add_argument("--json", type=Path)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    gen = torch.Generator().manual_seed(0)
    torch.manual_seed(0)
    model = CloSim(CloSimConfig(init_scale=1.0, root_motion=args.root_motion)).to(device)
    _, edges = grid_mesh(args.nodes)
    n = int(edges.max()) + 1
    edges = edges.to(device)
    feat_cano = torch.randn(n, 96, generator=gen).to(device).requires_grad_()
    pose = (0.3 * torch.randn(args.frames, 21, 6, generator=gen)).to(device).requires_grad_()
    influence = torch.zeros(n, 21)
    influence[torch.arange(n), torch.randint(21, (n,), generator=gen)] = 0.7
    influence[torch.arange(n), torch.randint(21, (n,), generator=gen)] += 0.3
    influence = influence.to(device)
    root = torch.randn(args.frames, 9, generator=gen).to(device) if args.root_motion else None
    cotangent = torch.randn(args.frames, n, 7, generator=gen).to(device)
    leaves = [feat_cano, pose, *model.parameters()]
    warp_layout = "rows" if device.type == "cpu" else "features"

    def as_written():
        with _layout(warp_layout):
            offsets, _ = forward_as_written(model, feat_cano, pose, influence, edges, root=root)
            return offsets, torch.autograd.grad(offsets, leaves, cotangent)

    def now():
        offsets, _ = model(feat_cano, pose, influence, edges, root=root)
        return offsets, torch.autograd.grad(offsets, leaves, cotangent)

    def now_bfloat16():
        config = model.config
        model.config = dataclasses.replace(config, matmul="bfloat16")
        try:
            return now()
        finally:
            model.config = config

    def timed(fn):
        if device.type == "cuda":
            torch.cuda.synchronize()
        start = time.perf_counter()
        fn()
        if device.type == "cuda":
            torch.cuda.synchronize()
        return 1e3 * (time.perf_counter() - start)

    variants = [("as written", as_written), ("now", now)]
    if device.type == "cpu":
        variants.append(("now, bfloat16", now_bfloat16))
    times: dict[str, list[float]] = {name: [] for name, _ in variants}
    for i in range(args.repeats + 2):  # two warm-up rounds
        for name, fn in variants if i % 2 else variants[::-1]:
            ms = timed(fn)
            if i >= 2:
                times[name].append(ms)
    old, old_grads = as_written()
    diffs = {}
    for name, fn in variants[1:]:
        new, new_grads = fn()
        pairs = zip(old_grads, new_grads, strict=True)
        diffs[name] = (float((old - new).detach().abs().max() / old.detach().abs().max()),
                       max(float((a - b).abs().max() / b.abs().max().clamp_min(1e-30)) for a, b in pairs))  # fmt: skip
    medians = {k: statistics.median(v) for k, v in times.items()}
    print(" ".join(["python", *sys.argv]))
    print(f"\n{platform.processor() or platform.machine()}, torch {torch.__version__}, {torch.get_num_threads()} "
          f"torch threads, {args.device}; {n} cloth Gaussians, {edges.shape[0]} edges, {args.frames} frames, "
          f"{args.repeats} alternating repeats\n")  # fmt: skip
    print("| CloSim forward + backward | median ms | speed-up |")
    print("|---|---|---|")
    for name, ms in medians.items():
        print(f"| {name} | {ms:.1f} | {medians['as written'] / ms:.2f}× |")
    for name, (out_diff, grad_diff) in diffs.items():
        print(f"\n{name}: largest difference from as written, offsets {out_diff:.2e}, gradients {grad_diff:.2e} "
              "of each one's largest entry")  # fmt: skip
    if args.json:
        record = {"medians_ms": medians, "times_ms": times, "nodes": n, "edges": edges.shape[0],
                  "frames": args.frames, "threads": torch.get_num_threads(), "device": args.device,
                  "max_rel_diffs": diffs, "argv": sys.argv}  # fmt: skip
        args.json.write_text(json.dumps(record, indent=1))
    return 0


class _layout:
    """``graph.SPMM_LAYOUT`` set for the duration of a ``with`` block."""

    def __init__(self, layout: str) -> None:
        self.layout = layout

    def __enter__(self) -> None:
        self.saved, graph.SPMM_LAYOUT = graph.SPMM_LAYOUT, self.layout

    def __exit__(self, *exc) -> None:
        graph.SPMM_LAYOUT = self.saved


if __name__ == "__main__":
    raise SystemExit(main())

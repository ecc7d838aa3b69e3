"""CloSim's forward + backward, the formulation as written against the one the fit runs, side by side.

"as written" is :func:`~monocloth_warp.avatar.closim.forward_as_written` (the GraphConv layers on each frame's
concatenated ``[feat_cano ‖ influence ⊗ pose]``, then ``torch.nn.GRU``) with the graph aggregation of the
Warp kernel (``SPMM_LAYOUT="rows"`` on the CPU, ``"features"`` on CUDA): what a training step ran before the
split. "now" is :class:`~monocloth_warp.avatar.closim.CloSim` as the fit calls it. Both get the same
weights, inputs and cotangents (gradients for the parameters, the canonical features and the pose); the
calls alternate, and the table gives median milliseconds and the largest differences between the two::

    python examples/benchmarks/bench_closim.py [--nodes 3052] [--threads 1] [--repeats 15] [--json out.json]

The defaults are the default subject's cloth set (3,052 Gaussians, ~2.9 edges each, a window of 3 frames)
and the paper's CloSim sizes.
"""

from __future__ import annotations

import argparse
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

    def timed(fn):
        if device.type == "cuda":
            torch.cuda.synchronize()
        start = time.perf_counter()
        fn()
        if device.type == "cuda":
            torch.cuda.synchronize()
        return 1e3 * (time.perf_counter() - start)

    times: dict[str, list[float]] = {"as written": [], "now": []}
    for i in range(args.repeats + 2):  # two warm-up rounds
        order = [("as written", as_written), ("now", now)]
        for name, fn in order if i % 2 else order[::-1]:
            ms = timed(fn)
            if i >= 2:
                times[name].append(ms)
    (old, old_grads), (new, new_grads) = as_written(), now()
    out_diff = float((old - new).detach().abs().max())
    pairs = zip(old_grads, new_grads, strict=True)
    grad_diff = max(float((a - b).abs().max() / b.abs().max().clamp_min(1e-30)) for a, b in pairs)
    medians = {k: statistics.median(v) for k, v in times.items()}
    print(" ".join(["python", *sys.argv]))
    print(f"\n{platform.processor() or platform.machine()}, torch {torch.__version__}, {torch.get_num_threads()} "
          f"torch threads, {args.device}; {n} cloth Gaussians, {edges.shape[0]} edges, {args.frames} frames, "
          f"{args.repeats} alternating repeats\n")  # fmt: skip
    print("| CloSim forward + backward | median ms | speed-up |")
    print("|---|---|---|")
    for name, ms in medians.items():
        print(f"| {name} | {ms:.1f} | {medians['as written'] / ms:.2f}× |")
    print(f"\nlargest difference: offsets {out_diff:.2e}, gradients {grad_diff:.2e} of each one's largest entry")
    if args.json:
        record = {"medians_ms": medians, "times_ms": times, "nodes": n, "edges": edges.shape[0],
                  "frames": args.frames, "threads": torch.get_num_threads(), "device": args.device,
                  "offsets_max_diff": out_diff, "grads_max_rel_diff": grad_diff, "argv": sys.argv}  # fmt: skip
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

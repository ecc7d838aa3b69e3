"""Fit a cloth-decoupled Gaussian avatar to a subject (default: the embedded synthetic subject).

The fitting pipeline is not implemented yet. Until it is, this script runs a short demo of the kernel
toolkit it will stand on: it skins a small procedural mesh with two bones, runs a graph convolution
over the mesh edges, and fits the bone rotation to a target pose by gradient descent through both.

    python examples/fit_subject.py [--device cpu|cuda] [--steps 50]
"""

from __future__ import annotations

import argparse
import math
import sys

import torch
import warp as wp

from monocloth_warp.kernels import GraphConv, edges_from_faces, skin_points


def grid_tube(rings: int = 24, segments: int = 16) -> tuple[torch.Tensor, torch.Tensor]:
    """A vertical tube of ``rings × segments`` vertices from z=0 to z=1, and its triangles."""
    z = torch.linspace(0.0, 1.0, rings)
    a = torch.linspace(0.0, 2 * math.pi, segments + 1)[:-1]
    verts = torch.stack(
        [
            0.1 * torch.cos(a)[None].expand(rings, -1),
            0.1 * torch.sin(a)[None].expand(rings, -1),
            z[:, None].expand(-1, segments),
        ],
        dim=-1,
    ).reshape(-1, 3)
    faces = []
    for r in range(rings - 1):
        for s in range(segments):
            i, j = r * segments + s, r * segments + (s + 1) % segments
            faces += [[i, j, i + segments], [j, j + segments, i + segments]]
    return verts, torch.tensor(faces)


def bend(angle: torch.Tensor) -> torch.Tensor:
    """Two bone transforms [1, 2, 4, 4]: a fixed lower bone and an upper bone rotated about x at z=0.5."""
    c, s = torch.cos(angle), torch.sin(angle)
    one, zero = torch.ones_like(c), torch.zeros_like(c)
    rot = torch.stack([torch.stack([one, zero, zero]), torch.stack([zero, c, -s]), torch.stack([zero, s, c])])
    pivot = torch.tensor([0.0, 0.0, 0.5], dtype=angle.dtype)
    upper = torch.eye(4, dtype=angle.dtype)
    upper = torch.cat([torch.cat([rot, (pivot - rot @ pivot)[:, None]], 1), upper[3:]], 0)
    return torch.stack([torch.eye(4, dtype=angle.dtype), upper])[None]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu", help="torch device: cpu or cuda[:i]")
    parser.add_argument("--steps", type=int, default=50)
    args = parser.parse_args(argv)
    wp.config.log_level = wp.LOG_WARNING  # no greeting or per-module compile messages in the output
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        print("error: --device cuda given, but torch sees no CUDA device", file=sys.stderr)
        return 2

    print("monocloth_warp: the avatar fitting pipeline is not implemented yet; running the kernel demo.")
    verts, faces = grid_tube()
    weights = torch.sigmoid((verts[:, 2:] - 0.5) * 20.0)
    weights = torch.cat([1.0 - weights, weights], dim=1)
    verts, faces, weights = verts.to(device), faces.to(device), weights.to(device)
    edges = edges_from_faces(faces)
    smooth = GraphConv(3, 3).to(device)

    target, _ = skin_points(verts, bend(torch.tensor(0.8)).to(device), weights)
    angle = torch.zeros((), requires_grad=True)
    optimizer = torch.optim.Adam([angle, *smooth.parameters()], lr=0.05)
    for step in range(args.steps):
        posed, _ = skin_points(verts, bend(angle).to(device), weights)
        # The graph convolution predicts a small learned correction on top of skinning.
        posed = posed + 0.01 * smooth(posed[0], edges)[None]
        loss = (posed - target).square().mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        if step % 10 == 0 or step == args.steps - 1:
            print(f"step {step:3d}  loss {loss.item():.3e}  angle {angle.item():.3f} (target 0.800)")
    print(f"{verts.shape[0]} vertices, {edges.shape[0]} edges on {device}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

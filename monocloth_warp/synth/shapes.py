"""Small procedural meshes with UV layouts: tubes (cylinders, cones, skirts) for tests, benchmarks
and stand-in scenes. World frame y-up; UVs wrap once around (u) and run up the tube (v)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch


def tube(
    radii: Sequence[float] | torch.Tensor,
    heights: Sequence[float] | torch.Tensor,
    segments: int = 32,
    *,
    cap: bool = False,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """A surface of revolution about the y axis through rings of ``radii`` at ``heights``.

    Args:
        radii, heights: [R] ring radii and y positions (metres), bottom to top.
        segments: vertices per ring.
        cap: close the top ring with a fan (its UVs map to the top edge).
    Returns:
        verts [V, 3] float32, faces [F, 3] int64 (outward, counter-clockwise), uvs [T, 2] float32 and
        uv_faces [F, 3] int64: the UV seam at u = 0/1 has its own duplicated column of UVs.
    """
    radii = torch.as_tensor(radii, dtype=torch.float32)
    heights = torch.as_tensor(heights, dtype=torch.float32)
    rings = radii.shape[0]
    if rings < 2 or heights.shape != radii.shape or segments < 3:
        raise ValueError("tube: expected at least two rings of equal-length radii/heights and segments >= 3")
    angle = torch.arange(segments, dtype=torch.float32) * (2 * math.pi / segments)
    verts = torch.stack(
        [radii[:, None] * torch.sin(angle), heights[:, None].expand(-1, segments), radii[:, None] * torch.cos(angle)],
        dim=-1,
    ).reshape(-1, 3)
    u = torch.arange(segments + 1, dtype=torch.float32) / segments
    v = (heights - heights[0]) / (heights[-1] - heights[0]).clamp_min(1e-9)
    uvs = torch.stack([u[None].expand(rings, -1), v[:, None].expand(-1, segments + 1)], dim=-1).reshape(-1, 2)
    faces, uv_faces = [], []
    for r in range(rings - 1):
        for s in range(segments):
            a, b = r * segments + s, r * segments + (s + 1) % segments
            c, d = a + segments, b + segments
            ua, ub = r * (segments + 1) + s, r * (segments + 1) + s + 1
            uc, ud = ua + segments + 1, ub + segments + 1
            faces += [[a, b, d], [a, d, c]]
            uv_faces += [[ua, ub, ud], [ua, ud, uc]]
    if cap:
        top = verts.shape[0]
        verts = torch.cat([verts, torch.tensor([[0.0, float(heights[-1]), 0.0]])])
        uvs = torch.cat([uvs, torch.tensor([[0.5, 1.0]])])
        base = (rings - 1) * segments
        ubase = (rings - 1) * (segments + 1)
        for s in range(segments):
            faces.append([base + s, base + (s + 1) % segments, top])
            uv_faces.append([ubase + s, ubase + s + 1, uvs.shape[0] - 1])
    return verts, torch.tensor(faces), uvs, torch.tensor(uv_faces)

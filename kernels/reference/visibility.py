"""Reference ray visibility in plain torch (see ``monocloth_warp.kernels.visibility`` for the contract).

Every ray against every triangle (Möller–Trumbore, in the inputs' dtype, boundaries inclusive, so a
ray through an edge or a vertex hits; rays parallel to a triangle's plane miss it). Dense
O(N·K·F): tiny meshes only.
"""

from __future__ import annotations

import math

import torch


def ray_visibility(
    origins: torch.Tensor,
    directions: torch.Tensor,
    verts: torch.Tensor,
    faces: torch.Tensor,
    *,
    max_distance: float = math.inf,
    check_values: bool = True,
) -> torch.Tensor:
    del check_values  # the reference always computes from scratch
    o = origins.detach()[:, None, None]  # [N, 1, 1, 3]
    d = torch.nn.functional.normalize(directions.detach(), dim=1)[None, :, None]  # [1, K, 1, 3]
    a, b, c = (verts.detach()[faces[:, i].long()][None, None] for i in range(3))  # [1, 1, F, 3]
    e1, e2 = b - a, c - a
    p = torch.linalg.cross(d, e2)  # [1, K, F, 3]
    det = (e1 * p).sum(-1)
    parallel = det.abs() < 1e-12 * e1.norm(dim=-1) * e2.norm(dim=-1)
    inv = 1.0 / torch.where(parallel, torch.ones_like(det), det)
    s = o - a
    u = (s * p).sum(-1) * inv
    q = torch.linalg.cross(s, e1)  # [N, 1, F, 3]
    v = (d * q).sum(-1) * inv
    t = (e2 * q).sum(-1) * inv
    hit = ~parallel & (u >= 0) & (v >= 0) & (u + v <= 1) & (t >= 0) & (t <= max_distance)  # [N, K, F]
    return (~hit.any(-1)).to(origins.dtype).sum(-1) / d.shape[1]

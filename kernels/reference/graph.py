"""Reference mesh-graph ops (see ``monocloth_warp.kernels.graph`` for the contracts)."""

from __future__ import annotations

import torch


def gather_rows(x: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    return x[index.long()]


def scatter_add_rows(src: torch.Tensor, index: torch.Tensor, num_nodes: int) -> torch.Tensor:
    out = torch.zeros((num_nodes, *src.shape[1:]), dtype=src.dtype, device=src.device)
    return out.index_add(0, index.long(), src)


def gcn_aggregate(
    x: torch.Tensor,
    edges: torch.Tensor,
    edge_weight: torch.Tensor | None = None,
    *,
    check_values: bool = True,
) -> torch.Tensor:
    del check_values
    n = x.shape[0]
    rows = x.reshape(n, -1)
    src, dst = edges[:, 0].long(), edges[:, 1].long()
    w = edge_weight if edge_weight is not None else torch.ones(edges.shape[0], dtype=x.dtype, device=x.device)
    degree = torch.ones(n, dtype=x.dtype, device=x.device).index_add(0, src, w).index_add(0, dst, w)
    inv_sqrt = degree.rsqrt()
    coef = (w * inv_sqrt[src] * inv_sqrt[dst])[:, None]
    out = rows / degree[:, None]
    out = out.index_add(0, src, coef * rows[dst]).index_add(0, dst, coef * rows[src])
    return out.reshape(x.shape)


def edges_from_faces(faces: torch.Tensor) -> torch.Tensor:
    pairs = set()
    for a, b, c in faces.tolist():
        for i, j in ((a, b), (b, c), (c, a)):
            if i != j:
                pairs.add((min(i, j), max(i, j)))
    return torch.tensor(sorted(pairs), dtype=torch.int64, device=faces.device).reshape(-1, 2)

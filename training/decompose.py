"""Turn the cloth classifier's per-Gaussian probabilities into a clean cloth set.

The paper's connectivity-based refinement: monocular views leave Gaussians that were occluded or
seen at grazing angles with unreliable labels, so the probabilities are smoothed over the mesh graph,
thresholded, and then made spatially consistent — cloth islands much smaller than the garment are
dropped and small non-cloth holes inside it are filled. Face and hand Gaussians are never cloth (they
are tied to the body model's surface).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import torch
from scipy.sparse.csgraph import connected_components

from monocloth_warp.kernels import gcn_aggregate


def _components(mask: np.ndarray, edges: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Component id per vertex of the subgraph induced by ``mask`` (-1 outside) and component sizes."""
    n = mask.shape[0]
    keep = mask[edges[:, 0]] & mask[edges[:, 1]]
    e = edges[keep]
    graph = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    labels = np.where(mask, labels, -1)
    _, inverse, sizes = np.unique(labels[mask], return_inverse=True, return_counts=True)
    out = np.full(n, -1)
    out[mask] = inverse
    return out, sizes


def refine_cloth_set(
    prob: torch.Tensor,
    edges: torch.Tensor,
    faces: torch.Tensor,
    protected: torch.Tensor,
    *,
    threshold: float = 0.5,
    smoothing_steps: int = 3,
    min_island: float = 0.05,
    max_hole: float = 0.02,
) -> torch.Tensor:
    """``[N]`` bool cloth set from probabilities ``prob [N]`` on the mesh graph ``edges [E, 2]``.

    Every vertex of the result lies in a triangle of ``faces [F, 3]`` whose corners are all cloth, so
    the garment is a proper triangle mesh for the cloth energies.

    Args:
        protected: ``[N]`` bool vertices that are never cloth (face, hands).
        threshold: probability above which a (smoothed) vertex is cloth.
        smoothing_steps: rounds of normalised neighbour averaging before thresholding.
        min_island: cloth components smaller than this fraction of the largest are dropped.
        max_hole: non-cloth components smaller than this fraction of all vertices, touching no protected
            vertex, are filled.
    """
    p = prob.detach().float()[:, None]
    for _ in range(smoothing_steps):
        p = gcn_aggregate(p, edges)
    mask = ((p[:, 0] > threshold) & ~protected).cpu().numpy()
    e = edges.cpu().numpy()
    comp, sizes = _components(mask, e)
    if sizes.size:
        small = np.flatnonzero(sizes < min_island * sizes.max())
        mask &= ~np.isin(comp, small)
    holes, hole_sizes = _components(~mask, e)
    guarded = np.unique(holes[protected.cpu().numpy() & (holes >= 0)])
    fill = np.flatnonzero(hole_sizes < max_hole * mask.shape[0])
    fill = np.setdiff1d(fill, guarded)
    mask |= np.isin(holes, fill)
    f = faces.cpu().numpy()
    while True:  # drop cloth vertices that no all-cloth triangle uses (dangling strips)
        covered = np.zeros_like(mask)
        covered[f[mask[f].all(axis=1)].ravel()] = True
        if not (mask & ~covered).any():
            break
        mask &= covered
    return torch.from_numpy(mask).to(prob.device)

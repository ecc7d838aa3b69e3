"""Midpoint subdivision of the body template, carrying skinning weights and part labels.

Midpoint (not Loop) subdivision keeps the surface exactly where it was: every new vertex is the
midpoint of an edge, so the upsampled template is the base mesh, sampled more densely. The map from
base to upsampled vertices is a fixed sparse matrix, which also carries any other per-vertex data
(the shape basis) without subdividing it again. It is deterministic: edges are numbered in
lexicographic order of their sorted vertex pairs.

* Skinning weights are interpolated like positions, then cut back to the ``K`` largest per vertex
  (ties go to the lower bone index) and renormalised.
* A new vertex takes its two parents' part label when they agree, and the body label otherwise, so
  region borders stay on base-mesh edges.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import scipy.sparse as sp

from .parts import BODY


@dataclasses.dataclass(frozen=True)
class Subdivision:
    """A subdivided template.

    Attributes:
        faces: ``[F', 3]`` int64 triangles of the upsampled mesh (same winding as the base).
        operator: ``[V', V]`` sparse (CSR, float64) map from base to upsampled vertices.
        part_labels: ``[V']`` int64.
        steps: number of midpoint steps taken.
    """

    faces: np.ndarray
    operator: sp.csr_matrix
    part_labels: np.ndarray
    steps: int


def midpoint_step(faces: np.ndarray, num_verts: int) -> tuple[np.ndarray, np.ndarray]:
    """One midpoint step: ``(new_faces [4F, 3], parents [E, 2])``.

    New vertex ``num_verts + e`` is the midpoint of ``parents[e]``; faces split as in
    ``trimesh.remesh.subdivide`` (three corner triangles and the middle one).
    """
    edges = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    parents, inverse = np.unique(edges, axis=0, return_inverse=True)
    mid = inverse.reshape(-1, 3) + num_verts  # midpoints of edges (0,1), (1,2), (2,0)
    a, b, c = faces.T
    m01, m12, m20 = mid.T
    new_faces = np.stack(
        [
            np.stack([a, m01, m20], 1),
            np.stack([m01, b, m12], 1),
            np.stack([m20, m12, c], 1),
            np.stack([m01, m12, m20], 1),
        ],
        1,
    ).reshape(-1, 3)
    return new_faces.astype(np.int64), parents.astype(np.int64)


def steps_for(num_verts: int, faces: np.ndarray, target_verts: int) -> int:
    """The number of midpoint steps whose vertex count is closest to ``target_verts`` (ties: fewer)."""
    if target_verts <= num_verts:
        return 0
    num_edges = len(np.unique(np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1), axis=0))
    counts = [num_verts]
    v, e, f = num_verts, num_edges, len(faces)
    while counts[-1] < target_verts:
        v, e, f = v + e, 2 * e + 3 * f, 4 * f
        counts.append(v)
    above, below = counts[-1] - target_verts, target_verts - counts[-2]
    return len(counts) - 1 if above < below else len(counts) - 2


def subdivide(faces: np.ndarray, num_verts: int, part_labels: np.ndarray, steps: int) -> Subdivision:
    """``steps`` midpoint steps of a triangle mesh with per-vertex part labels."""
    operator = sp.identity(num_verts, format="csr", dtype=np.float64)
    labels = part_labels.astype(np.int64)
    for _ in range(steps):
        faces, parents = midpoint_step(faces, operator.shape[0])
        half = 0.5 * (operator[parents[:, 0]] + operator[parents[:, 1]])
        operator = sp.vstack([operator, half], format="csr")
        first, second = labels[parents[:, 0]], labels[parents[:, 1]]
        labels = np.concatenate([labels, np.where(first == second, first, BODY)])
    return Subdivision(faces=faces, operator=operator, part_labels=labels, steps=steps)


def carry_weights(
    operator: sp.csr_matrix, skin_indices: np.ndarray, skin_weights: np.ndarray, num_joints: int, k: int
) -> tuple[np.ndarray, np.ndarray]:
    """Interpolate sparse skinning weights through ``operator``; keep the top ``k`` and renormalise.

    Returns ``(skin_indices [V', k] int64, skin_weights [V', k] float64)``.
    """
    num_verts, per_vertex = skin_indices.shape
    rows = np.repeat(np.arange(num_verts), per_vertex)
    base = sp.csr_matrix((skin_weights.reshape(-1), (rows, skin_indices.reshape(-1))), shape=(num_verts, num_joints))
    dense = (operator @ base).toarray()
    order = np.argsort(-dense, axis=1, kind="stable")[:, :k]
    weights = np.take_along_axis(dense, order, axis=1)
    weights /= weights.sum(1, keepdims=True)
    return order.astype(np.int64), weights

"""Rest-state quantities of a triangle mesh for the cloth energies, computed once in torch and cached.

Everything here depends only on ``faces`` and ``rest_positions`` — fixed over a training run or a
simulation — so it is built once per (faces, rest) pair and memoised (keyed on both tensors' identity
and version counters, like the index plans in ``_index_plans``). Rest quantities are constants: the
energies are differentiable w.r.t. the deformed positions, not the rest state.

A rest state is either a 3-D rest mesh ``[V, 3]`` or a flat 2-D pattern ``[V, 2]`` (UV or sewing
pattern coordinates, rest curvature zero).

Public: :func:`bending_stencils`, :func:`lumped_masses`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import torch

from . import checks
from ._index_plans import PLANS, checked_index_range


def rest_plan(tag: str, faces: torch.Tensor, rest: torch.Tensor, build: Callable[[], Any]) -> Any:
    """Memoise ``build()`` per (faces, rest) pair; the cached entry keeps ``faces`` alive, so its id is never reused."""

    def build_with_faces() -> tuple[torch.Tensor, Any]:
        with torch.no_grad():
            return faces, build()

    return PLANS.get(tag, rest, (id(faces), faces._version), build_with_faces)[1]


def check_mesh(
    faces: torch.Tensor, rest_positions: torch.Tensor, *, dtypes=checks.FLOATS, shapes: checks.Shapes | None = None
) -> checks.Shapes:
    """Validate ``faces [F, 3]`` and ``rest_positions [V, 3] or [V, 2]``; returns the bound shapes (V, F)."""
    checks.tensor("faces", faces, checks.INTS)
    checks.tensor("rest_positions", rest_positions, dtypes)
    checks.same_device("rest_positions", rest_positions, faces=faces)
    shapes = shapes or checks.Shapes()
    shapes.check("faces", faces, ("F", 3))
    if rest_positions.dim() != 2 or rest_positions.shape[1] not in (2, 3):
        raise ValueError(f"rest_positions: expected shape [V, 3] or [V, 2], got {list(rest_positions.shape)}")
    shapes.check("rest_positions", rest_positions, ("V", None))
    checked_index_range("faces", faces, shapes["V"], "vertices in rest_positions")
    return shapes


def _edge_vectors(faces: torch.Tensor, rest: torch.Tensor) -> torch.Tensor:
    """``[F, 3, D]``: edge c of each face runs from corner c+1 to corner c+2 (opposite corner c)."""
    p = rest[faces.long()]  # [F, 3, D]
    return p[:, [2, 0, 1]] - p[:, [1, 2, 0]]


def _double_areas(edges: torch.Tensor) -> torch.Tensor:
    """Twice the area of each face from its edge vectors ``[F, 3, D]``."""
    a, b = edges[:, 0], edges[:, 1]
    if a.shape[-1] == 2:
        return (a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]).abs()
    return torch.linalg.cross(a, b).norm(dim=-1)


def face_areas(faces: torch.Tensor, rest: torch.Tensor) -> torch.Tensor:
    """``[F]`` rest triangle areas; raises if a triangle is degenerate (it would have no strain frame)."""
    edges = _edge_vectors(faces, rest)
    areas = 0.5 * _double_areas(edges)
    scale = edges.square().sum(-1).amax(-1)  # longest squared edge per face
    bad = torch.nonzero(areas <= 1e-12 * scale.clamp_min(torch.finfo(rest.dtype).tiny)).flatten()
    if bad.numel():
        raise ValueError(
            f"rest_positions: {bad.numel()} faces are degenerate (zero rest area), e.g. face {int(bad[0])}; "
            "remove them before building the cloth energies"
        )
    return areas


def triangle_frames(faces: torch.Tensor, rest: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Inverse rest edge matrices ``Dm⁻¹ [F, 2, 2]`` in each rest triangle's own 2-D frame, and areas ``[F]``.

    ``Dm = [ē1 ē2]`` holds the rest edges ``x̄1 − x̄0`` and ``x̄2 − x̄0`` as columns, in the plane of the rest
    triangle (first axis along ``ē1``); the deformation gradient of a deformed triangle is ``[e1 e2] Dm⁻¹``.
    """
    areas = face_areas(faces, rest)
    p = rest[faces.long()]
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    if rest.shape[1] == 2:
        dm = torch.stack([e1, e2], dim=-1)
    else:
        len1 = e1.norm(dim=-1)
        t = e1 / len1[:, None]
        n = torch.linalg.cross(e1, e2)
        b = torch.linalg.cross(n / n.norm(dim=-1, keepdim=True), t)
        zero = torch.zeros_like(len1)
        dm = torch.stack([torch.stack([len1, (e2 * t).sum(-1)], -1), torch.stack([zero, (e2 * b).sum(-1)], -1)], -2)
    return torch.linalg.inv(dm).contiguous(), areas


def bending_stencils(faces: torch.Tensor) -> torch.Tensor:
    """The interior edges of a triangle mesh with their two opposite vertices, for dihedral bending.

    Each row ``(i, j, k, l)`` has ``i < j``; the face ``(i, j, k)`` lists the edge in the order ``i → j``
    and the face ``(j, i, l)`` in the order ``j → i`` (consistent orientation). Rows are sorted by
    ``(i, j)``; boundary edges have no stencil.

    Args:
        faces: ``[F, 3]`` int32/int64 vertex indices, consistently oriented, each edge shared by at most
            two faces.

    Returns:
        ``[S, 4]`` int64 on the device of ``faces``.

    Raises:
        ValueError: for an edge shared by more than two faces or two faces with opposite orientations.
    """
    checks.tensor("faces", faces, checks.INTS)
    checks.Shapes().check("faces", faces, ("F", 3))
    f = faces.long()
    src = f.reshape(-1)
    dst = f[:, [1, 2, 0]].reshape(-1)
    opposite = f[:, [2, 0, 1]].reshape(-1)
    lo, hi = torch.minimum(src, dst), torch.maximum(src, dst)
    num = int(f.max()) + 1 if f.numel() else 0
    key = lo * num + hi
    order = torch.argsort(key * 2 + (src > dst).long(), stable=True)
    key_sorted = key[order]
    _, counts = torch.unique_consecutive(key_sorted, return_counts=True)
    if counts.numel() and int(counts.max()) > 2:
        where = int(torch.nonzero(counts > 2)[0])
        start = int(counts[:where].sum())
        e = order[start]
        raise ValueError(
            f"faces: edge ({int(lo[e])}, {int(hi[e])}) is shared by {int(counts[where])} faces; "
            "dihedral bending needs a manifold mesh (at most two faces per edge)"
        )
    starts = torch.cumsum(counts, 0) - counts
    pairs = starts[counts == 2]
    first, second = order[pairs], order[pairs + 1]
    if bool((src[first] > dst[first]).any() | (src[second] < dst[second]).any()):
        bad = int(torch.nonzero((src[first] > dst[first]) | (src[second] < dst[second]))[0])
        e = first[bad]
        raise ValueError(
            f"faces: the two faces at edge ({int(lo[e])}, {int(hi[e])}) have opposite orientations; "
            "orient the mesh consistently"
        )
    return torch.stack([src[first], dst[first], opposite[first], opposite[second]], dim=1)


def dihedral_angles(x: torch.Tensor, stencils: torch.Tensor) -> torch.Tensor:
    """Signed dihedral angles ``[..., S]`` of the stencils at positions ``x [..., V, 3]`` (0 when flat)."""
    xi, xj, xk, xl = (x[..., stencils[:, c], :] for c in range(4))
    e = xj - xi
    n_a = torch.linalg.cross(e, xk - xi)
    n_b = torch.linalg.cross(xl - xi, e)
    sin = (torch.linalg.cross(n_a, n_b) * e).sum(-1) / e.norm(dim=-1)
    cos = (n_a * n_b).sum(-1)
    return torch.atan2(sin, cos)


def _sum_into(size: int, index: torch.Tensor, values: torch.Tensor) -> torch.Tensor:
    """``zeros(size).index_add(0, index, values)``, summed on the CPU in index order and moved back.

    On CUDA ``index_add`` adds with atomics in no fixed order, so the rest quantities (and every
    simulation or loss built on them) would differ in their last bits from run to run.
    """
    out = torch.zeros(size, dtype=values.dtype).index_add(0, index.cpu(), values.cpu())
    return out.to(values.device)


def dihedral_rest(stencils: torch.Tensor, rest: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Rest angles ``[S]`` (zero for a flat 2-D rest) and Grinspun weights ``3|ē|² / (Ā₁ + Ā₂)`` ``[S]``."""
    s = stencils
    p = rest
    if rest.shape[1] == 2:
        angles = torch.zeros(s.shape[0], dtype=rest.dtype, device=rest.device)
        pad = torch.zeros((p.shape[0], 1), dtype=rest.dtype, device=rest.device)
        p = torch.cat([p, pad], dim=1)
    else:
        angles = dihedral_angles(p, s)
    ej = p[s[:, 1]] - p[s[:, 0]]
    area_a = torch.linalg.cross(ej, p[s[:, 2]] - p[s[:, 0]]).norm(dim=-1)
    area_b = torch.linalg.cross(ej, p[s[:, 3]] - p[s[:, 0]]).norm(dim=-1)
    weights = 3.0 * ej.square().sum(-1) / (0.5 * (area_a + area_b))
    return angles, weights


def _corner_cotangents(edges: torch.Tensor) -> torch.Tensor:
    """``[F, 3]`` cotangent of the angle at each corner (between the two edges meeting there)."""
    a, b = -edges[:, [2, 0, 1]], edges[:, [1, 2, 0]]  # edges leaving corner c towards c+1 and c+2
    dot = (a * b).sum(-1)
    if edges.shape[-1] == 2:
        cross = (a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]).abs()
    else:
        cross = torch.linalg.cross(a, b).norm(dim=-1)
    return dot / cross


def voronoi_areas(faces: torch.Tensor, rest: torch.Tensor) -> torch.Tensor:
    """``[V]`` mixed Voronoi vertex areas (Meyer et al. 2003), the same as libigl's ``MASSMATRIX_TYPE_VORONOI``.

    Non-obtuse triangles give each corner its Voronoi region; an obtuse triangle gives half its area
    to the obtuse corner and a quarter to each other corner.
    """
    edges = _edge_vectors(faces, rest)
    cot = _corner_cotangents(edges)
    sq = edges.square().sum(-1)  # |edge opposite corner c|²
    area = 0.5 * _double_areas(edges)
    # Corner c touches the edges opposite c+1 and c+2, weighted by the cotangents of those corners.
    voronoi = (sq[:, [1, 2, 0]] * cot[:, [1, 2, 0]] + sq[:, [2, 0, 1]] * cot[:, [2, 0, 1]]) / 8.0
    obtuse = cot < 0
    any_obtuse = obtuse.any(dim=1, keepdim=True)
    mixed = torch.where(any_obtuse, torch.where(obtuse, area[:, None] / 2, area[:, None] / 4), voronoi)
    return _sum_into(rest.shape[0], faces.long().reshape(-1), mixed.reshape(-1))


def cotangent_laplacian_csr(
    faces: torch.Tensor, rest: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """The rest cotangent Laplacian ``L`` (libigl's ``cotmatrix`` convention) in CSR form.

    ``(L u)_i = Σ_j w_ij (u_j − u_i)`` with ``w_ij = ½ (cot α_ij + cot β_ij)`` over the faces at edge ij.

    Returns:
        ``offsets [V+1]`` int32, ``neighbours [N]`` int32 and ``weights [N]`` (row i's off-diagonal entries
        are ``offsets[i]:offsets[i+1]``), and the diagonal ``[V]``.
    """
    num_verts = rest.shape[0]
    cot = _corner_cotangents(_edge_vectors(faces, rest))
    f = faces.long()
    # The cotangent at corner c weights the edge between corners c+1 and c+2, in both directions.
    i = torch.cat([f[:, [1, 2, 0]].reshape(-1), f[:, [2, 0, 1]].reshape(-1)])
    j = torch.cat([f[:, [2, 0, 1]].reshape(-1), f[:, [1, 2, 0]].reshape(-1)])
    w = 0.5 * torch.cat([cot.reshape(-1), cot.reshape(-1)])
    key = i * num_verts + j
    unique, inverse = torch.unique(key, return_inverse=True)
    weights = _sum_into(unique.shape[0], inverse, w)
    rows, cols = unique // num_verts, unique % num_verts
    counts = torch.bincount(rows, minlength=num_verts)
    offsets = torch.zeros(num_verts + 1, dtype=torch.int64, device=rest.device)
    offsets[1:] = torch.cumsum(counts, 0)
    diag = -_sum_into(num_verts, rows, weights)
    return offsets.to(torch.int32), cols.to(torch.int32), weights, diag


def lumped_masses(faces: torch.Tensor, rest_positions: torch.Tensor, density: float = 1.0) -> torch.Tensor:
    """Lumped vertex masses: ``density`` × a third of the rest area of every face at the vertex.

    Args:
        faces: ``[F, 3]`` int32/int64.
        rest_positions: ``[V, 3]`` rest mesh or ``[V, 2]`` flat pattern, float32/float64, metres.
        density: areal density in kg/m² (woven cotton is about 0.1–0.3).

    Returns:
        ``[V]`` masses in kg, same dtype and device as ``rest_positions``; a vertex in no face has mass 0.
    """
    check_mesh(faces, rest_positions)
    check_positive("density", density)
    with torch.no_grad():
        areas = face_areas(faces, rest_positions)
        return (
            _sum_into(rest_positions.shape[0], faces.long().reshape(-1), (areas / 3.0).repeat_interleave(3)) * density
        )


def check_positive(name: str, value: float, *, allow_zero: bool = False) -> float:
    """Require a finite positive (or non-negative) Python number; returns it as a float."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise TypeError(f"{name}: expected a number, got {type(value).__name__}")
    value = float(value)
    if not (value >= 0.0 if allow_zero else value > 0.0) or not math.isfinite(value):
        kind = "non-negative" if allow_zero else "positive"
        raise ValueError(f"{name}: expected a finite {kind} number, got {value}")
    return value


__all__ = ["bending_stencils", "lumped_masses"]

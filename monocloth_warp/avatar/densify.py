"""Growing and shrinking the avatar's template mesh, Gaussians bound to it throughout.

Every Gaussian is a vertex of the template (or garment) mesh, so density is added as mesh
refinement: :func:`split_edges` bisects edges at their midpoints (each face on a split edge becomes
two, so the mesh stays a conforming triangle mesh and the GCN graph, the cloth triangles, the normals
and the visibility kernels keep working on it). The new vertex is a new template row, appended after
the existing ones, with every attribute interpolated from the edge's two ends (its *parents*).
:func:`collapse_rows` undoes such splits: a vertex made by a split whose surroundings are still those
of the split is merged back into its first parent, which restores the faces it was made from.

Rows are ordered template rows, then garment rows; these functions work on avatars without a
garment mesh only (new rows would otherwise land among the garment's).
"""

from __future__ import annotations

import math

import torch
from torch import nn

from .model import GaussianAvatar

# A split shrinks the new Gaussian and both parents by this factor (3DGS divides by 1.6 when it splits
# one Gaussian in two; here three Gaussians share the span two covered, each overlapping the others).
SPLIT_SHRINK = 0.8
ROW_BUFFERS = ("t_verts", "t_skin_indices", "t_skin_weights", "t_parts", "t_feature_influence", "cloth")
ROW_PARAMETERS = ("offset", "color", "log_scale", "rotation", "opacity")


def _check(avatar: GaussianAvatar) -> None:
    if avatar.has_garment:
        raise ValueError("avatar: has a garment mesh; densification works on template rows only")


def _merge_skinning(indices: torch.Tensor, weights: torch.Tensor, a: torch.Tensor, b: torch.Tensor):
    """The top-K bones of the mean of rows ``a`` and ``b``'s sparse skinning, renormalised."""
    k = indices.shape[1]
    bones = int(indices.max()) + 1
    dense = torch.zeros(a.shape[0], bones, dtype=weights.dtype, device=weights.device)
    dense.scatter_add_(1, indices[a], 0.5 * weights[a]).scatter_add_(1, indices[b], 0.5 * weights[b])
    top = dense.topk(k, dim=1)
    return top.indices, top.values / top.values.sum(1, keepdim=True).clamp_min(1e-12)


def _interpolated_rows(avatar: GaussianAvatar, a: torch.Tensor, b: torch.Tensor) -> dict[str, torch.Tensor]:
    """Every row attribute of the midpoints of rows ``a [M]`` and ``b [M]``."""
    av = avatar
    skin_indices, skin_weights = _merge_skinning(av.t_skin_indices, av.t_skin_weights, a, b)
    body = torch.zeros_like(av.t_parts[a])  # PARTS[0]: a split across a part boundary is body
    qa, qb = av.rotation.detach()[a], av.rotation.detach()[b]
    qb = torch.where(((qa * qb).sum(1, keepdim=True) < 0), -qb, qb)
    return {
        "t_verts": 0.5 * (av.t_verts[a] + av.t_verts[b]),
        "t_skin_indices": skin_indices,
        "t_skin_weights": skin_weights,
        "t_parts": torch.where(av.t_parts[a] == av.t_parts[b], av.t_parts[a], body),
        "t_feature_influence": 0.5 * (av.t_feature_influence[a] + av.t_feature_influence[b]),
        "cloth": av.cloth[a] & av.cloth[b],
        "offset": 0.5 * (av.offset.detach()[a] + av.offset.detach()[b]),
        "color": 0.5 * (av.color.detach()[a] + av.color.detach()[b]),
        "log_scale": 0.5 * (av.log_scale.detach()[a] + av.log_scale.detach()[b]) + math.log(SPLIT_SHRINK),
        "rotation": torch.nn.functional.normalize(qa + qb, dim=1),
        "opacity": 0.5 * (av.opacity.detach()[a] + av.opacity.detach()[b]),
    }


def _set_rows(avatar: GaussianAvatar, rows: dict[str, torch.Tensor], faces: torch.Tensor, edges: torch.Tensor) -> None:
    """Replace every per-row tensor of ``avatar`` and its mesh; rebuild the cloth set's graph."""
    for name in ROW_BUFFERS:
        setattr(avatar, name, rows[name])
    for name in ROW_PARAMETERS:
        old = getattr(avatar, name)
        setattr(avatar, name, nn.Parameter(rows[name].contiguous(), requires_grad=old.requires_grad))
    avatar.t_faces, avatar.t_edges = faces, edges
    avatar.garment_start = torch.tensor(avatar.num_gaussians, dtype=torch.int64, device=faces.device)
    avatar.set_cloth(rows["cloth"])
    avatar._derive_garment()


def _current_rows(avatar: GaussianAvatar) -> dict[str, torch.Tensor]:
    return {name: getattr(avatar, name).detach() for name in (*ROW_BUFFERS, *ROW_PARAMETERS)}


def face_edge_keys(faces: torch.Tensor, stride: int) -> torch.Tensor:
    """``[F, 3]`` int64 key ``min·stride + max`` of each face's edge ``(f[i], f[i+1])``."""
    u, v = faces, faces.roll(-1, dims=1)
    return torch.minimum(u, v) * stride + torch.maximum(u, v)


def independent_edges(faces: torch.Tensor, edges: torch.Tensor, score: torch.Tensor) -> torch.Tensor:
    """``[E]`` bool: the edges that score highest in every face they belong to (so no face holds two
    chosen edges and each can be split once). ``edges [E, 2]`` sorted pairs as
    :func:`~monocloth_warp.kernels.edges_from_faces` gives them; ``score [E]``, -inf for none."""
    stride = int(faces.max()) + 1
    keys = edges[:, 0] * stride + edges[:, 1]
    order = torch.argsort(keys)
    slot = order[torch.searchsorted(keys[order], face_edge_keys(faces, stride))]  # [F, 3] edge ids
    best = slot.gather(1, score[slot].argmax(1, keepdim=True))  # [F, 1]
    chosen = torch.isfinite(score).clone()
    chosen[slot[slot != best]] = False
    return chosen


def split_edges(avatar: GaussianAvatar, edges: torch.Tensor) -> torch.Tensor:
    """Bisect ``edges [M, 2]`` (int64 rows ``a < b``, edges of ``avatar.t_edges``, no two in one face:
    :func:`independent_edges`) at their midpoints, in place.

    The new vertex of edge ``j`` is row ``N + j`` (``N`` the rows before); each face ``(a, b, c)`` on it
    becomes ``(a, m, c)`` (in its place) and ``(m, b, c)`` (appended), same orientation. The new rows'
    attributes are interpolated from ``a`` and ``b`` (:func:`_interpolated_rows`); the new Gaussian and
    both parents are shrunk by :data:`SPLIT_SHRINK`. Parameters are new tensors (rebuild any optimiser).
    Returns the parents ``[M, 2]`` of the new rows.
    """
    _check(avatar)
    av, n, m = avatar, avatar.num_gaussians, edges.shape[0]
    dev = av.t_faces.device
    edges = edges.to(dev, torch.int64)
    if m == 0:
        return edges.reshape(0, 2)
    a, b = edges[:, 0], edges[:, 1]
    new = n + torch.arange(m, device=dev)
    stride = n
    keys = a * stride + b
    order = torch.argsort(keys)
    face_keys = face_edge_keys(av.t_faces, stride)  # [F, 3]
    pos = torch.searchsorted(keys[order], face_keys).clamp_max(m - 1)
    hit = keys[order][pos] == face_keys  # [F, 3]
    if bool((hit.sum(1) > 1).any()):
        raise ValueError("edges: two edges of one face are to be split; choose them with independent_edges")
    face, corner = torch.nonzero(hit, as_tuple=True)
    mid = new[order[pos[face, corner]]]
    f = av.t_faces
    u, v, w = f[face, corner], f[face, (corner + 1) % 3], f[face, (corner + 2) % 3]
    faces = f.clone()
    faces[face] = torch.stack([u, mid, w], dim=1)
    faces = torch.cat([faces, torch.stack([mid, v, w], dim=1)])
    edge_keys = av.t_edges[:, 0] * stride + av.t_edges[:, 1]
    kept = av.t_edges[~torch.isin(edge_keys, keys)]
    added = torch.cat([torch.stack([a, new], 1), torch.stack([b, new], 1), torch.stack([w, mid], 1)])
    rows = _current_rows(av)
    extra = _interpolated_rows(av, a, b)
    shrunk = torch.zeros(n, dtype=torch.bool, device=dev)
    shrunk[a] = shrunk[b] = True
    rows["log_scale"] = rows["log_scale"] + math.log(SPLIT_SHRINK) * shrunk[:, None]
    rows = {name: torch.cat([value, extra[name].to(value.dtype)]) for name, value in rows.items()}
    _set_rows(av, rows, faces, torch.cat([kept, added]))
    return edges


def collapsible(faces: torch.Tensor, rows: torch.Tensor, parents: torch.Tensor) -> torch.Tensor:
    """``[R]`` bool: which of ``rows [R]`` (made by splitting edges ``parents [R, 2]``) still sit in the
    faces of their split: each of their faces holds exactly one parent, and each other neighbour shares
    one face with each parent. Merging such a row into a parent restores a valid mesh."""
    ok = torch.zeros(rows.shape[0], dtype=torch.bool)
    incident = torch.nonzero(torch.isin(faces, rows), as_tuple=True)[0].unique()
    around = faces[incident].cpu()
    for i, (r, (a, b)) in enumerate(zip(rows.tolist(), parents.tolist(), strict=True)):
        mine = around[(around == r).any(1)]
        has_a, has_b = (mine == a).any(1), (mine == b).any(1)
        others = (mine != r) & (mine != a) & (mine != b)
        if mine.shape[0] == 0 or bool((has_a == has_b).any()) or not bool((others.sum(1) == 1).all()):
            continue
        third = mine[others]  # one per face, in face order
        ok[i] = torch.equal(third[has_a].sort().values, third[has_b].sort().values)
    return ok.to(rows.device)


def renumbering(keep: torch.Tensor, n: int) -> torch.Tensor:
    """``[n]`` int64: the new index of each of ``n`` old rows when only ``keep`` (old indices, in their new
    order) remain; -1 for a removed row."""
    new_index = torch.full((n,), -1, dtype=torch.int64, device=keep.device)
    new_index[keep] = torch.arange(keep.shape[0], device=keep.device)
    return new_index


def collapse_rows(avatar: GaussianAvatar, rows: torch.Tensor, parents: torch.Tensor) -> torch.Tensor:
    """Merge ``rows [R]`` into their first parent (``parents [R, 2]``), in place: their faces holding both
    the row and that parent vanish, the others take the parent instead, the parents' edge comes back
    and the rows' Gaussians are removed. The rows must be :func:`collapsible` and no two adjacent.

    Returns ``[N']`` int64: the old index of every row now in the avatar (in its order).
    """
    _check(avatar)
    av, n = avatar, avatar.num_gaussians
    dev = av.t_faces.device
    rows, parents = rows.to(dev), parents.to(dev)
    target = torch.arange(n, device=dev)
    target[rows] = parents[:, 0]
    faces = target[av.t_faces]
    faces = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 2] != faces[:, 0])]
    gone = torch.zeros(n, dtype=torch.bool, device=dev)
    gone[rows] = True
    edges = torch.cat([av.t_edges[~gone[av.t_edges].any(1)], parents.sort(1).values])
    keep = torch.nonzero(~gone)[:, 0]
    new_index = renumbering(keep, n)
    current = _current_rows(av)
    _set_rows(av, {name: value[keep] for name, value in current.items()}, new_index[faces], new_index[edges])
    return keep


__all__ = ["SPLIT_SHRINK", "collapse_rows", "collapsible", "independent_edges", "renumbering", "split_edges"]

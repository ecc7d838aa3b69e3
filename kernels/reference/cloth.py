"""Reference cloth energies (see ``monocloth_warp.kernels.cloth`` and ``cloth_collision`` for the contracts).

Each is computed from scratch, by a different route where one exists, so that the tests check the
rest-state precomputation too: stretch through Gram matrices (no 2-D frames), the Laplacian as a dense
matrix with libigl's circumcentre form of the Voronoi areas, signed distances by brute force over every
body face with an exact winding number. Dense and O(V·F): tiny meshes only.
"""

from __future__ import annotations

import math

import torch


def bending_stencils(faces: torch.Tensor) -> torch.Tensor:
    directed: dict[tuple[int, int], int] = {}
    for a, b, c in faces.tolist():
        for i, j, k in ((a, b, c), (b, c, a), (c, a, b)):
            directed[(i, j)] = k
    rows = [(i, j, k, directed[(j, i)]) for (i, j), k in sorted(directed.items()) if i < j and (j, i) in directed]
    return torch.tensor(rows, dtype=torch.int64, device=faces.device).reshape(-1, 4)


def _lift(rest: torch.Tensor) -> torch.Tensor:
    return torch.cat([rest, torch.zeros_like(rest[:, :1])], dim=1) if rest.shape[1] == 2 else rest


def _face_areas(faces: torch.Tensor, rest: torch.Tensor) -> torch.Tensor:
    p = _lift(rest)[faces.long()]
    return 0.5 * torch.linalg.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]).norm(dim=-1)


def lumped_masses(faces: torch.Tensor, rest_positions: torch.Tensor, density: float = 1.0) -> torch.Tensor:
    masses = torch.zeros(rest_positions.shape[0], dtype=rest_positions.dtype, device=rest_positions.device)
    areas = _face_areas(faces, rest_positions)
    for c in range(3):
        masses = masses.index_add(0, faces[:, c].long(), areas / 3.0)
    return masses * density


def stretch_energy(positions, faces, rest_positions, *, mu: float = 1.0, lam: float = 0.0) -> torch.Tensor:
    f = faces.long()
    p, q = _lift(rest_positions)[f], positions[..., f, :]
    rest_edges = torch.stack([p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]], dim=-1)  # [F, 3, 2]
    edges = torch.stack([q[..., 1, :] - q[..., 0, :], q[..., 2, :] - q[..., 0, :]], dim=-1)
    rest_gram = rest_edges.transpose(-1, -2) @ rest_edges
    c = (edges.transpose(-1, -2) @ edges) @ torch.linalg.inv(rest_gram)  # similar to FᵀF
    tr_c = c.diagonal(dim1=-2, dim2=-1).sum(-1)
    tr_c2 = (c @ c).diagonal(dim1=-2, dim2=-1).sum(-1)
    green_sq = 0.25 * (tr_c2 - 2.0 * tr_c + 2.0)
    green_tr = 0.5 * (tr_c - 2.0)
    return _face_areas(faces, rest_positions) * (mu * green_sq + 0.5 * lam * green_tr**2)


def _dihedral(x: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
    xi, xj, xk, xl = (x[..., s[:, c], :] for c in range(4))
    e = xj - xi
    n_a = torch.nn.functional.normalize(torch.linalg.cross(e, xk - xi), dim=-1)
    n_b = torch.nn.functional.normalize(torch.linalg.cross(xl - xi, e), dim=-1)
    e_hat = torch.nn.functional.normalize(e, dim=-1)
    return torch.atan2((torch.linalg.cross(n_a, n_b) * e_hat).sum(-1), (n_a * n_b).sum(-1))


def dihedral_bending_energy(positions, faces, rest_positions, *, stiffness: float = 1.0) -> torch.Tensor:
    s = bending_stencils(faces).to(faces.device)
    rest = _lift(rest_positions)
    rest_angle = _dihedral(rest, s)
    e = rest[s[:, 1]] - rest[s[:, 0]]
    area_a = 0.5 * torch.linalg.cross(e, rest[s[:, 2]] - rest[s[:, 0]]).norm(dim=-1)
    area_b = 0.5 * torch.linalg.cross(e, rest[s[:, 3]] - rest[s[:, 0]]).norm(dim=-1)
    weight = 3.0 * e.square().sum(-1) / (area_a + area_b)
    return 0.5 * stiffness * weight * (_dihedral(positions, s) - rest_angle) ** 2


def _cotangent_operators(faces: torch.Tensor, rest: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Dense cotangent Laplacian and Voronoi areas, libigl-style (edge lengths, circumcentre barycentrics)."""
    rest = _lift(rest)
    n = rest.shape[0]
    lap = torch.zeros((n, n), dtype=rest.dtype, device=rest.device)
    areas = torch.zeros(n, dtype=rest.dtype, device=rest.device)
    for tri in faces.long().tolist():
        p = rest[tri]
        lengths = torch.stack([(p[(c + 1) % 3] - p[(c + 2) % 3]).norm() for c in range(3)])  # opposite corner c
        cosines = torch.stack(
            [
                (lengths[(c + 1) % 3] ** 2 + lengths[(c + 2) % 3] ** 2 - lengths[c] ** 2)
                / (2 * lengths[(c + 1) % 3] * lengths[(c + 2) % 3])
                for c in range(3)
            ]
        )
        sines = (1 - cosines**2).clamp_min(0).sqrt()
        for c in range(3):
            i, j = tri[(c + 1) % 3], tri[(c + 2) % 3]
            w = 0.5 * cosines[c] / sines[c]
            lap[i, j] += w
            lap[j, i] += w
            lap[i, i] -= w
            lap[j, j] -= w
        area = 0.5 * torch.linalg.cross(p[1] - p[0], p[2] - p[0]).norm()
        if bool((cosines < 0).any()):
            corner = torch.where(cosines < 0, area / 2, area / 4)
        else:
            bary = cosines * lengths
            partial = bary / bary.sum() * area
            corner = torch.stack([(partial[(c + 1) % 3] + partial[(c + 2) % 3]) / 2 for c in range(3)])
        for c in range(3):
            areas[tri[c]] += corner[c]
    return lap, areas


def cotangent_bending_energy(positions, faces, rest_positions, *, stiffness: float = 1.0) -> torch.Tensor:
    lap, areas = _cotangent_operators(faces, rest_positions)
    u = positions - _lift(rest_positions)
    lu = torch.einsum("ij,...jk->...ik", lap, u)
    return 0.5 * stiffness * lu.square().sum(-1) / areas


def inertia_energy(
    positions, faces, rest_positions, *, dt: float, gravity=(0.0, -9.81, 0.0), density: float = 1.0
) -> torch.Tensor:
    g = torch.tensor(gravity, dtype=positions.dtype, device=positions.device)
    masses = lumped_masses(faces, rest_positions, density)
    r = positions[..., 2:, :, :] - 2 * positions[..., 1:-1, :, :] + positions[..., :-2, :, :] - dt * dt * g
    return masses / (2 * dt * dt) * r.square().sum(-1)


def _closest_distances(points: torch.Tensor, tri: torch.Tensor) -> torch.Tensor:
    """``[N, F]`` distances from points ``[N, 3]`` to triangles ``[F, 3, 3]``: plane projection or an edge."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    n = torch.nn.functional.normalize(torch.linalg.cross(b - a, c - a), dim=-1)
    rel = points[:, None] - a[None]
    height = (rel * n).sum(-1)
    proj = points[:, None] - height[..., None] * n[None]
    inside = torch.ones_like(height, dtype=torch.bool)
    for p0, p1 in ((a, b), (b, c), (c, a)):
        inside &= (torch.linalg.cross((p1 - p0)[None], proj - p0[None]) * n[None]).sum(-1) >= 0
    best = torch.where(inside, height.abs(), torch.full_like(height, math.inf))
    for p0, p1 in ((a, b), (b, c), (c, a)):
        e = p1 - p0
        t = ((points[:, None] - p0[None]) * e).sum(-1) / e.square().sum(-1)
        q = p0[None] + t.clamp(0, 1)[..., None] * e[None]
        best = torch.minimum(best, (points[:, None] - q).norm(dim=-1))
    return best


def _winding_numbers(points: torch.Tensor, tri: torch.Tensor) -> torch.Tensor:
    """Exact generalised winding numbers (Van Oosterom–Strackee solid angles) of points ``[N, 3]``."""
    r = tri[None] - points[:, None, None]  # [N, F, 3, 3]
    a, b, c = r[..., 0, :], r[..., 1, :], r[..., 2, :]
    la, lb, lc = a.norm(dim=-1), b.norm(dim=-1), c.norm(dim=-1)
    numerator = (a * torch.linalg.cross(b, c)).sum(-1)
    denominator = la * lb * lc + (a * b).sum(-1) * lc + (b * c).sum(-1) * la + (c * a).sum(-1) * lb
    return (2 * torch.atan2(numerator, denominator)).sum(-1) / (4 * math.pi)


def body_signed_distance(positions, body_verts, body_faces, *, check_values: bool = True) -> torch.Tensor:
    del check_values
    x = positions if positions.dim() == 3 else positions[None]
    body = body_verts if body_verts.dim() == 3 else body_verts[None].expand(x.shape[0], -1, -1)
    out = []
    for b in range(x.shape[0]):
        tri = body[b][body_faces.long()]
        dist = _closest_distances(x[b], tri).amin(dim=1)
        inside = _winding_numbers(x[b], tri) > 0.5
        out.append(torch.where(inside, -dist, dist))
    result = torch.stack(out)
    return result if positions.dim() == 3 else result[0]


def body_collision_energy(
    positions, body_verts, body_faces, *, margin: float = 0.005, stiffness: float = 1.0, check_values: bool = True
) -> torch.Tensor:
    d = body_signed_distance(positions, body_verts, body_faces, check_values=check_values)
    return 0.5 * stiffness * (margin - d).clamp_min(0) ** 2

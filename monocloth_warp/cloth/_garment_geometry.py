"""Geometry for the garment builders: ring tubes and seams, body cross sections, fitting to the body.

Private to :mod:`monocloth_warp.cloth.garments`. Garments are tubes of rings (closed loops of vertex
indices); ``Builder.tube`` joins consecutive rings with quad strips and lays out one UV chart per tube,
``split`` divides a loop along a seam into two loops with consistent orientation, ``grow_tube``
continues a tube from such a loop along the body. Ring shapes are support curves of body cross
sections; ``fit`` relaxes a garment against the body's signed distance.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import torch
from scipy.spatial import cKDTree

from monocloth_warp.kernels import body_signed_distance, edges_from_faces

if TYPE_CHECKING:
    from .garments import BodyDescription

# ---------------------------------------------------------------------------------------------
# Mesh assembly: rings of vertex indices, strips between rings, splits along seams.


@dataclass
class Builder:
    verts: list[np.ndarray] = field(default_factory=list)
    faces: list[np.ndarray] = field(default_factory=list)
    uvs: list[np.ndarray] = field(default_factory=list)
    uv_faces: list[np.ndarray] = field(default_factory=list)
    count: int = 0
    uv_count: int = 0

    def add(self, points: np.ndarray) -> np.ndarray:
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        self.verts.append(points)
        idx = np.arange(self.count, self.count + len(points))
        self.count += len(points)
        return idx

    def positions(self) -> np.ndarray:
        return np.concatenate(self.verts)

    def tube(self, rings: list[np.ndarray], chart: int) -> None:
        """Quad strips between consecutive rings (closed loops of equal length), with one UV chart.

        Chart ``c`` spans ``u ∈ [c, c+1]`` around the rings (the seam column is duplicated) and
        ``v ∈ [0, 1]`` along the tube by mean ring spacing; ``_finish`` rescales u to [0, 1].
        """
        pos = self.positions()
        steps = [np.linalg.norm(pos[b] - pos[a], axis=1).mean() for a, b in itertools.pairwise(rings)]
        v = np.concatenate([[0.0], np.cumsum(steps)]) / max(float(np.sum(steps)), 1e-9)
        m = len(rings[0])
        u = chart + np.arange(m + 1) / m
        rows = []
        for v_ring in v:
            self.uvs.append(np.stack([u, np.full(m + 1, v_ring)], axis=1))
            rows.append(np.arange(self.uv_count, self.uv_count + m + 1))
            self.uv_count += m + 1
        k = np.arange(m)
        k1 = (k + 1) % m
        for i in range(len(rings) - 1):
            a, b, ua, ub = rings[i], rings[i + 1], rows[i], rows[i + 1]
            self.faces.append(np.concatenate([np.stack([a[k], a[k1], b[k]], 1), np.stack([a[k1], b[k1], b[k]], 1)]))
            self.uv_faces.append(
                np.concatenate([np.stack([ua[k], ua[k + 1], ub[k]], 1), np.stack([ua[k + 1], ub[k + 1], ub[k]], 1)])
            )


def split(ring: np.ndarray, i_a: int, i_b: int, seam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split a loop along a seam from ``ring[i_a]`` to ``ring[i_b]`` (``i_a < i_b``) into two loops.

    The first loop is ``ring[i_a..i_b]`` closed by the seam backwards, the second the rest of the ring
    closed by the seam forwards; both keep the ring's direction, so orientation stays consistent.
    """
    first = np.concatenate([ring[i_a : i_b + 1], seam[::-1]])
    second = np.concatenate([ring[i_b:], ring[: i_a + 1], seam])
    return first, second


# ---------------------------------------------------------------------------------------------
# Body cross sections.


def frame(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors ``(u, w)`` spanning the plane ⊥ ``axis``; for a vertical axis u = +z (front), w = +x."""
    axis = axis / np.linalg.norm(axis)
    ref = np.array([0.0, 0.0, 1.0]) if abs(axis[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = ref - axis * (ref @ axis)
    u /= np.linalg.norm(u)
    return u, np.cross(axis, u)


def support_radii(points: np.ndarray, centre: np.ndarray, axis: np.ndarray, angles: np.ndarray, slab: float):
    """Extent of the body points within ``slab`` of the plane through ``centre`` ⊥ ``axis``, per direction.

    The support function ``h(φ) = max_p (p − c)·d(φ)`` of the section: rings at ``c + h(φ) d(φ)`` enclose
    the section's convex hull. Returns None when the slab holds too few points.
    """
    u, w = frame(axis)
    rel = points - centre
    near = np.abs(rel @ (axis / np.linalg.norm(axis))) < slab
    if near.sum() < 3:
        return None
    q = rel[near]
    dirs = np.cos(angles)[:, None] * u + np.sin(angles)[:, None] * w
    return np.maximum((dirs @ q.T).max(axis=1), 0.01)


def ring(centre: np.ndarray, axis: np.ndarray, angles: np.ndarray, radii: np.ndarray) -> np.ndarray:
    u, w = frame(axis)
    return centre + radii[:, None] * (np.cos(angles)[:, None] * u + np.sin(angles)[:, None] * w)


def smooth_circular(values: np.ndarray, passes: int = 2) -> np.ndarray:
    for _ in range(passes):
        values = 0.25 * np.roll(values, 1) + 0.5 * values + 0.25 * np.roll(values, -1)
    return values


def loop_angles(points: np.ndarray, centre: np.ndarray, axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unwrapped angles of a loop's points about an axis, and as many evenly spaced angles turning the same way."""
    u, w = frame(axis)
    rel = points - centre
    angles = np.unwrap(np.arctan2(rel @ w, rel @ u))
    turn = 1.0 if angles[-1] >= angles[0] else -1.0
    return angles, angles[0] + turn * 2 * np.pi * np.arange(len(points)) / len(points)


def grow_tube(
    builder: Builder,
    loop: np.ndarray,
    centres: np.ndarray,
    axis: np.ndarray,
    points: np.ndarray,
    *,
    ease: float,
    slab: float,
    chart: int,
    settle: int = 3,
    fallback: float = 0.06,
) -> None:
    """Continue a tube from an existing loop through rings centred at ``centres`` (⊥ ``axis``).

    The first rings keep the loop's own angular spacing (a seam makes it uneven) and relax to even
    spacing over ``settle`` rings; each ring follows the body section of ``points`` plus ``ease``.
    """
    base, uniform = loop_angles(builder.positions()[loop], centres[0], axis)
    rings, previous = [loop], None
    for j, c in enumerate(centres[1:]):
        blend = min(1.0, (j + 1) / settle)
        angles = (1 - blend) * base + blend * uniform
        r = support_radii(points, c, axis, angles, slab)
        if r is None:
            r = previous if previous is not None else np.full(len(loop), fallback)
        else:
            r = smooth_circular(r + ease)
        previous = r
        rings.append(builder.add(ring(c, axis, angles, r)))
    builder.tube(rings, chart=chart)


def distance_to_segment(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    t = np.clip((points - a) @ ab / (ab @ ab), 0.0, 1.0)
    return np.linalg.norm(points - (a + t[:, None] * ab), axis=1)


class BodySections:
    """Numpy view of a :class:`BodyDescription` with region masks for cross sections."""

    def __init__(self, body: BodyDescription) -> None:
        self.desc = body
        self.verts = body.verts.detach().cpu().double().numpy()
        self.lm = body.landmarks
        arm = np.zeros(len(self.verts), dtype=bool)
        for side in ("left", "right"):
            s, e, w = self.lm[f"shoulder_{side}"], self.lm[f"elbow_{side}"], self.lm[f"wrist_{side}"]
            hand = w + 0.2 * (w - e) / np.linalg.norm(w - e)
            radius = 0.35 * np.linalg.norm(e - s)
            for a, b in ((s + 0.25 * (e - s), e), (e, w), (w, hand)):
                arm |= distance_to_segment(self.verts, a, b) < radius
        self.arm = arm
        self.hip_centre = 0.5 * (self.lm["hip_left"] + self.lm["hip_right"])

    def arm_points(self, side: str) -> np.ndarray:
        s, e = self.lm[f"shoulder_{side}"], self.lm[f"elbow_{side}"]
        near = distance_to_segment(self.verts, s, e) < 0.4 * np.linalg.norm(e - s)
        return self.verts[near]

    def torso_and_legs(self) -> np.ndarray:
        return self.verts[~self.arm]

    def leg_points(self, side: str) -> np.ndarray:
        pts = self.verts[~self.arm]
        sign = 1.0 if side == "left" else -1.0
        return pts[sign * (pts[:, 0] - self.hip_centre[0]) > 0]


# ---------------------------------------------------------------------------------------------
# Fitting against the body.


def fit(
    body: BodyDescription,
    verts: np.ndarray,
    faces: np.ndarray,
    *,
    clearance: float,
    target: float | None,
    iterations: int,
    fixed: np.ndarray | None = None,
) -> np.ndarray:
    """Smooth the garment while keeping it at least ``clearance`` (or exactly ``target``) from the body.

    Loose garments (``target=None``) use Taubin smoothing (no shrinkage) and only push out; fitted ones
    use Laplacian smoothing and move every vertex toward the distance ``target``. Boundary vertices are
    smoothed along their boundary only, so hems stay level. The last step is a push-out.
    """
    x = torch.tensor(verts, dtype=torch.float64)
    bverts = body.verts.detach().cpu().double()
    bfaces = body.faces.detach().cpu()
    f = torch.as_tensor(faces)
    edges = edges_from_faces(f)
    boundary = boundary_edges(faces)
    on_boundary = np.zeros(len(verts), dtype=bool)
    on_boundary[boundary.reshape(-1)] = True
    inner = edges[~(torch.as_tensor(on_boundary)[edges[:, 0]] ^ torch.as_tensor(on_boundary)[edges[:, 1]])]
    inner = inner[~(torch.as_tensor(on_boundary)[inner[:, 0]] & torch.as_tensor(on_boundary)[inner[:, 1]])]
    links = torch.cat([inner, torch.as_tensor(boundary)])
    degree = torch.zeros(len(verts), dtype=torch.float64).index_add(
        0, links.reshape(-1), torch.ones(links.numel(), dtype=torch.float64)
    )
    frozen = torch.zeros(len(verts), dtype=torch.bool)
    if fixed is not None:
        frozen[torch.as_tensor(fixed)] = True

    def laplacian(p: torch.Tensor) -> torch.Tensor:
        acc = torch.zeros_like(p)
        acc.index_add_(0, links[:, 0], p[links[:, 1]]).index_add_(0, links[:, 1], p[links[:, 0]])
        return torch.where(degree[:, None] > 0, acc / degree.clamp_min(1)[:, None] - p, 0.0)

    def distance_and_normal(p: torch.Tensor):
        p = p.detach().requires_grad_(True)
        d = body_signed_distance(p, bverts, bfaces, check_values=False)
        (n,) = torch.autograd.grad(d.sum(), p)
        return d.detach(), torch.nn.functional.normalize(n, dim=1)

    def step(p: torch.Tensor, amount: torch.Tensor) -> torch.Tensor:
        return torch.where(frozen[:, None], p, p + amount)

    for _ in range(iterations):
        if target is None:
            x = step(x, 0.5 * laplacian(x))
            x = step(x, -0.53 * laplacian(x))
            d, n = distance_and_normal(x)
            x = step(x, (clearance - d).clamp_min(0)[:, None] * n)
        else:
            x = step(x, 0.5 * laplacian(x))
            d, n = distance_and_normal(x)
            x = step(x, 0.5 * (max(target, clearance) - d)[:, None] * n)
    for _ in range(3):
        d, n = distance_and_normal(x)
        x = step(x, (clearance - d).clamp_min(0)[:, None] * n * 1.05)
    return x.numpy()


def boundary_edges(faces: np.ndarray) -> np.ndarray:
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    uniq, counts = np.unique(e, axis=0, return_counts=True)
    return uniq[counts == 1]


def borrow_weights(body: BodyDescription, verts: np.ndarray, k: int) -> torch.Tensor:
    """Inverse-distance blend of the skinning weights of the ``k`` nearest body vertices."""
    bverts = body.verts.detach().cpu().double().numpy()
    dist, idx = cKDTree(bverts).query(verts, k=k)
    w = 1.0 / np.maximum(dist, 1e-6)
    w /= w.sum(axis=1, keepdims=True)
    sw = body.skin_weights.detach().cpu().double().numpy()
    out = np.einsum("vk,vkj->vj", w, sw[idx])
    return torch.tensor(out / out.sum(axis=1, keepdims=True), dtype=torch.float32)


def count(length: float, spacing: float, minimum: int = 2) -> int:
    return max(minimum, int(np.ceil(length / spacing)) + 1)


def vertical_sections(
    points: np.ndarray, centre_at: Callable[[float], np.ndarray], heights: np.ndarray, angles: np.ndarray, slab: float
) -> list[np.ndarray | None]:
    up = np.array([0.0, 1.0, 0.0])
    return [support_radii(points, centre_at(y), up, angles, slab) for y in heights]


def hanging_radii(
    sections: list, heights: np.ndarray, *, ease: float, fitted_above: float, flare: float, flare_below: float
) -> list[np.ndarray]:
    """Ring radii from body sections (top to bottom) for fabric hanging from its widest section.

    Above ``fitted_above`` the rings follow the body (plus ``ease``); below it they never move inward
    going down, and below ``flare_below`` they also widen by ``flare`` per metre of drop.
    """
    out: list[np.ndarray] = []
    for i, (y, r) in enumerate(zip(heights, fill(sections), strict=True)):
        r = r + ease
        if out and y < fitted_above:
            drop = heights[i - 1] - y
            r = np.maximum(r, out[-1] + (flare * drop if y < flare_below else 0.0))
        out.append(smooth_circular(r))
    return out


def fill(sections: list) -> list[np.ndarray]:
    """Replace missing sections (too few body points) with the nearest one above or below."""
    known = [i for i, r in enumerate(sections) if r is not None]
    if not known:
        raise ValueError("body: no body vertices found around the garment's rings; check the landmarks")
    return [sections[min(known, key=lambda k: abs(k - i))] for i in range(len(sections))]

"""Procedural garments built around a canonical body: skirt, dress, shorts, trousers and T-shirt.

A garment is assembled from tubes of rings (structured quad strips, split into triangles): a skirt
or dress is one tube; trousers split the hip tube into two legs along a crotch seam; a T-shirt
splits the torso tube into two armholes and a neck opening along shoulder seams, then grows sleeves
and a yoke. Ring shapes come from the body: each ring is the support curve of the body's cross
section (its extent in every direction, so concavities are bridged as fabric does) plus an ease.
Loose garments hang from their widest section outward with a flare; fitted ones are then
shrink-wrapped to the ease distance with smoothing. Every garment ends with a push-out pass against
the body's signed distance, so no vertex starts closer to the skin than the clearance.

The body is described by :class:`BodyDescription`, in the project frame (y up, facing +z, x toward
the body's left, metres), canonical pose (A- or T-pose). Garment vertices borrow skinning weights
from their nearest body vertices, which drive the attachment (pinned) vertices and can initialise a
posed garment.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch
from scipy.spatial import cKDTree

from monocloth_warp.kernels import bending_stencils, body_signed_distance, edges_from_faces, skin_points

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class BodyLandmarks:
    """Joint positions of the canonical body (project frame, metres); ``*_left`` is at +x."""

    neck: Vec3
    shoulder_left: Vec3
    shoulder_right: Vec3
    elbow_left: Vec3
    elbow_right: Vec3
    wrist_left: Vec3
    wrist_right: Vec3
    waist: Vec3
    hip_left: Vec3
    hip_right: Vec3
    knee_left: Vec3
    knee_right: Vec3
    ankle_left: Vec3
    ankle_right: Vec3

    def __getitem__(self, name: str) -> np.ndarray:
        return np.asarray(getattr(self, name), dtype=np.float64)


@dataclass(frozen=True, eq=False)
class BodyDescription:
    """What the garment builders need to know about a body.

    Attributes:
        verts: ``[Vb, 3]`` canonical body vertices (project frame, metres).
        faces: ``[Fb, 3]`` outward-oriented triangles.
        skin_weights: ``[Vb, J]`` dense skinning weights (rows sum to 1).
        landmarks: joint positions.
    """

    verts: torch.Tensor
    faces: torch.Tensor
    skin_weights: torch.Tensor
    landmarks: BodyLandmarks


@dataclass(frozen=True, eq=False)
class Garment:
    """A garment template in its rest state on the canonical body.

    Attributes:
        name: e.g. ``"dress"``.
        verts: ``[V, 3]`` float32 rest positions (also the initial state), metres.
        faces: ``[F, 3]`` int64 triangles, consistently oriented outward, manifold.
        uvs: ``[Vt, 2]`` float32 texture coordinates in [0, 1]; one chart per tube.
        uv_faces: ``[F, 3]`` int64 indices into ``uvs`` (face-varying, as in OBJ files).
        skin_weights: ``[V, J]`` float32 weights borrowed from the nearest body vertices.
        pinned: ``[P]`` int64 vertices attached to the body (they follow their skinned positions).
        attachment: how the pinned vertices attach, in words.
    """

    name: str
    verts: torch.Tensor
    faces: torch.Tensor
    uvs: torch.Tensor
    uv_faces: torch.Tensor
    skin_weights: torch.Tensor
    pinned: torch.Tensor
    attachment: str = ""

    def skinned(self, bone_transforms: torch.Tensor, vertices: torch.Tensor | None = None) -> torch.Tensor:
        """Garment (or ``vertices`` subset) positions ``[T, V', 3]`` under LBS with the borrowed weights.

        Args:
            bone_transforms: ``[T, J, 4, 4]`` canonical → posed bone transforms of the body.
            vertices: optional ``[V']`` indices (e.g. :attr:`pinned`); default all vertices.
        """
        idx = slice(None) if vertices is None else vertices
        verts = self.verts.to(bone_transforms)[idx]
        weights = self.skin_weights.to(bone_transforms)[idx]
        return skin_points(verts, bone_transforms, weights)[0]

    def pin_targets(self, bone_transforms: torch.Tensor) -> torch.Tensor:
        """``[T, P, 3]`` positions of the pinned vertices at each frame (the solver's attachment input)."""
        return self.skinned(bone_transforms, self.pinned.to(bone_transforms.device))


# ---------------------------------------------------------------------------------------------
# Mesh assembly: rings of vertex indices, strips between rings, splits along seams.


@dataclass
class _Builder:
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


def _split(ring: np.ndarray, i_a: int, i_b: int, seam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split a loop along a seam from ``ring[i_a]`` to ``ring[i_b]`` (``i_a < i_b``) into two loops.

    The first loop is ``ring[i_a..i_b]`` closed by the seam backwards, the second the rest of the ring
    closed by the seam forwards; both keep the ring's direction, so orientation stays consistent.
    """
    first = np.concatenate([ring[i_a : i_b + 1], seam[::-1]])
    second = np.concatenate([ring[i_b:], ring[: i_a + 1], seam])
    return first, second


# ---------------------------------------------------------------------------------------------
# Body cross sections.


def _frame(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors ``(u, w)`` spanning the plane ⊥ ``axis``; for a vertical axis u = +z (front), w = +x."""
    axis = axis / np.linalg.norm(axis)
    ref = np.array([0.0, 0.0, 1.0]) if abs(axis[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = ref - axis * (ref @ axis)
    u /= np.linalg.norm(u)
    return u, np.cross(axis, u)


def _support_radii(points: np.ndarray, centre: np.ndarray, axis: np.ndarray, angles: np.ndarray, slab: float):
    """Extent of the body points within ``slab`` of the plane through ``centre`` ⊥ ``axis``, per direction.

    The support function ``h(φ) = max_p (p − c)·d(φ)`` of the section: rings at ``c + h(φ) d(φ)`` enclose
    the section's convex hull. Returns None when the slab holds too few points.
    """
    u, w = _frame(axis)
    rel = points - centre
    near = np.abs(rel @ (axis / np.linalg.norm(axis))) < slab
    if near.sum() < 3:
        return None
    q = rel[near]
    dirs = np.cos(angles)[:, None] * u + np.sin(angles)[:, None] * w
    return np.maximum((dirs @ q.T).max(axis=1), 0.01)


def _ring(centre: np.ndarray, axis: np.ndarray, angles: np.ndarray, radii: np.ndarray) -> np.ndarray:
    u, w = _frame(axis)
    return centre + radii[:, None] * (np.cos(angles)[:, None] * u + np.sin(angles)[:, None] * w)


def _smooth_circular(values: np.ndarray, passes: int = 2) -> np.ndarray:
    for _ in range(passes):
        values = 0.25 * np.roll(values, 1) + 0.5 * values + 0.25 * np.roll(values, -1)
    return values


def _angles_about(points: np.ndarray, centre: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Unwrapped angles of points about an axis, made increasing (the loop's own direction)."""
    u, w = _frame(axis)
    rel = points - centre
    ang = np.unwrap(np.arctan2(rel @ w, rel @ u))
    return ang if ang[-1] >= ang[0] else None


def _distance_to_segment(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    t = np.clip((points - a) @ ab / (ab @ ab), 0.0, 1.0)
    return np.linalg.norm(points - (a + t[:, None] * ab), axis=1)


class _Body:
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
                arm |= _distance_to_segment(self.verts, a, b) < radius
        self.arm = arm
        self.hip_centre = 0.5 * (self.lm["hip_left"] + self.lm["hip_right"])

    def arm_points(self, side: str) -> np.ndarray:
        s, e = self.lm[f"shoulder_{side}"], self.lm[f"elbow_{side}"]
        near = _distance_to_segment(self.verts, s, e) < 0.4 * np.linalg.norm(e - s)
        return self.verts[near]

    def torso_and_legs(self) -> np.ndarray:
        return self.verts[~self.arm]

    def leg_points(self, side: str) -> np.ndarray:
        pts = self.verts[~self.arm]
        sign = 1.0 if side == "left" else -1.0
        return pts[sign * (pts[:, 0] - self.hip_centre[0]) > 0]


# ---------------------------------------------------------------------------------------------
# Fitting against the body.


def _fit(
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
    boundary = _boundary_edges(faces)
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


def _boundary_edges(faces: np.ndarray) -> np.ndarray:
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    uniq, counts = np.unique(e, axis=0, return_counts=True)
    return uniq[counts == 1]


def _finish(
    name: str,
    body: BodyDescription,
    builder: _Builder,
    pinned: np.ndarray,
    attachment: str,
    *,
    clearance: float,
    target: float | None,
    iterations: int,
    neighbours: int = 4,
) -> Garment:
    faces = np.concatenate(builder.faces).astype(np.int64)
    verts = builder.positions()
    # Orient outward: most faces should point away from the body centre line at their height.
    tri = verts[faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    centre = tri.mean(axis=1)
    axis_point = np.stack(
        [np.full(len(centre), body.landmarks.waist[0]), centre[:, 1], np.full(len(centre), body.landmarks.waist[2])],
        axis=1,
    )
    uv_faces = np.concatenate(builder.uv_faces).astype(np.int64)
    if np.mean(np.sum(normal * (centre - axis_point), axis=1) > 0) < 0.5:
        faces = faces[:, [0, 2, 1]]
        uv_faces = uv_faces[:, [0, 2, 1]]
    bending_stencils(torch.as_tensor(faces))  # raises unless manifold and consistently oriented
    verts = _fit(body, verts, faces, clearance=clearance, target=target, iterations=iterations)
    uvs = np.concatenate(builder.uvs)
    uvs[:, 0] /= max(uvs[:, 0].max(), 1e-9)
    weights = _borrow_weights(body, verts, neighbours)
    return Garment(
        name=name,
        verts=torch.tensor(verts, dtype=torch.float32),
        faces=torch.tensor(faces),
        uvs=torch.tensor(uvs, dtype=torch.float32),
        uv_faces=torch.tensor(uv_faces),
        skin_weights=weights,
        pinned=torch.tensor(np.unique(pinned), dtype=torch.int64),
        attachment=attachment,
    )


def _borrow_weights(body: BodyDescription, verts: np.ndarray, k: int) -> torch.Tensor:
    """Inverse-distance blend of the skinning weights of the ``k`` nearest body vertices."""
    bverts = body.verts.detach().cpu().double().numpy()
    dist, idx = cKDTree(bverts).query(verts, k=k)
    w = 1.0 / np.maximum(dist, 1e-6)
    w /= w.sum(axis=1, keepdims=True)
    sw = body.skin_weights.detach().cpu().double().numpy()
    out = np.einsum("vk,vkj->vj", w, sw[idx])
    return torch.tensor(out / out.sum(axis=1, keepdims=True), dtype=torch.float32)


def _count(length: float, spacing: float, minimum: int = 2) -> int:
    return max(minimum, int(np.ceil(length / spacing)) + 1)


def _vertical_sections(
    points: np.ndarray, centre_at: Callable[[float], np.ndarray], heights: np.ndarray, angles: np.ndarray, slab: float
) -> list[np.ndarray | None]:
    up = np.array([0.0, 1.0, 0.0])
    return [_support_radii(points, centre_at(y), up, angles, slab) for y in heights]


def _hanging_radii(
    sections: list, heights: np.ndarray, *, ease: float, fitted_above: float, flare: float, flare_below: float
) -> list[np.ndarray]:
    """Ring radii from body sections (top to bottom) for fabric hanging from its widest section.

    Above ``fitted_above`` the rings follow the body (plus ``ease``); below it they never move inward
    going down, and below ``flare_below`` they also widen by ``flare`` per metre of drop.
    """
    out: list[np.ndarray] = []
    for i, (y, r) in enumerate(zip(heights, _fill(sections), strict=True)):
        r = r + ease
        if out and y < fitted_above:
            drop = heights[i - 1] - y
            r = np.maximum(r, out[-1] + (flare * drop if y < flare_below else 0.0))
        out.append(_smooth_circular(r))
    return out


# ---------------------------------------------------------------------------------------------
# Garments.


def _skirt_like(
    name: str,
    body: BodyDescription,
    top: float,
    hem: float,
    *,
    ease: float,
    fitted_above: float,
    flare: float,
    spacing: float,
    pin_above: float,
    attachment: str,
) -> Garment:
    b = _Body(body)
    lm = b.lm
    up = np.array([0.0, 1.0, 0.0])
    heights = np.linspace(top, hem, _count(top - hem, spacing))
    hem_radius = 0.3 + flare * (b.hip_centre[1] - hem)
    segments = max(16, int(round(2 * np.pi * hem_radius / spacing / 4)) * 4)
    angles = 2 * np.pi * np.arange(segments) / segments
    centre = lambda y: np.array([lm.waist[0], y, lm.waist[2]])  # noqa: E731
    sections = _vertical_sections(b.torso_and_legs(), centre, heights, angles, slab=max(spacing, 0.015))
    radii = _hanging_radii(
        sections, heights, ease=ease, fitted_above=fitted_above, flare=flare, flare_below=b.hip_centre[1]
    )
    builder = _Builder()
    rings = [builder.add(_ring(centre(y), up, angles, r)) for y, r in zip(heights, radii, strict=True)]
    builder.tube(rings, chart=0)
    pinned = np.concatenate([ring for ring, y in zip(rings, heights, strict=True) if y >= pin_above - 1e-9])
    return _finish(name, body, builder, pinned, attachment, clearance=ease * 0.5, target=None, iterations=10)


def make_skirt(
    body: BodyDescription, *, length: float = 0.55, flare: float = 0.35, ease: float = 0.015, spacing: float = 0.02
) -> Garment:
    """A flared skirt from the waist; the waistband (top two rings) is pinned.

    Args:
        body: the canonical body.
        length: hem position as a fraction of the waist-to-ankle height (0.55 is about knee length).
        flare: how much the radius grows per metre of length below the hips.
        ease: clearance from the body at the waist and hips, metres.
        spacing: target edge length, metres.
    """
    lm = _Body(body).lm
    ankle = 0.5 * (lm["ankle_left"][1] + lm["ankle_right"][1])
    top = lm.waist[1]
    hem = top - length * (top - ankle)
    return _skirt_like(
        "skirt",
        body,
        top,
        hem,
        ease=ease,
        fitted_above=top,
        flare=flare,
        spacing=spacing,
        pin_above=top - 1.5 * spacing,
        attachment="waistband (top two rings) skinned to the body",
    )


def make_dress(
    body: BodyDescription, *, length: float = 0.65, flare: float = 0.45, ease: float = 0.015, spacing: float = 0.02
) -> Garment:
    """A strapless dress with a fitted bodice and a loose flared skirt; the bodice is pinned.

    The bodice (from under the arms to the waist) follows the body by skinning; everything below the
    waist is free and shows the secondary motion.

    Args:
        body: the canonical body.
        length: hem position as a fraction of the waist-to-ankle height below the waist.
        flare: radius growth per metre below the waist.
        ease: clearance from the body along the bodice, metres.
        spacing: target edge length, metres (0.01 gives about 10k vertices on an adult body).
    """
    lm = _Body(body).lm
    ankle = 0.5 * (lm["ankle_left"][1] + lm["ankle_right"][1])
    waist = lm.waist[1]
    shoulder = 0.5 * (lm["shoulder_left"][1] + lm["shoulder_right"][1])
    top = shoulder - 0.35 * (shoulder - waist)
    hem = waist - length * (waist - ankle)
    return _skirt_like(
        "dress",
        body,
        top,
        hem,
        ease=ease,
        fitted_above=waist,
        flare=flare,
        spacing=spacing,
        pin_above=waist,
        attachment="bodice (underarm to waist) skinned to the body",
    )


def make_trousers(
    body: BodyDescription, *, length: float = 0.95, ease: float = 0.02, spacing: float = 0.02, name: str = "trousers"
) -> Garment:
    """Trousers from the waist, split into two legs at a crotch seam; the waistband is pinned.

    Args:
        body: the canonical body.
        length: hem position as a fraction of the crotch-to-ankle height (0.3 gives shorts).
        ease: clearance from the body, metres.
        spacing: target edge length, metres.
    """
    b = _Body(body)
    lm = b.lm
    up = np.array([0.0, 1.0, 0.0])
    top = lm.waist[1]
    crotch = b.hip_centre[1] - 0.35 * np.linalg.norm(lm["hip_left"] - lm["hip_right"])
    segments = max(16, int(round(2 * np.pi * 0.2 / spacing / 4)) * 4)
    angles = 2 * np.pi * np.arange(segments) / segments  # 0: front centre, N/4: left side, N/2: back
    heights = np.linspace(top, crotch, _count(top - crotch, spacing))
    centre = lambda y: np.array([lm.waist[0], y, lm.waist[2]])  # noqa: E731
    sections = _vertical_sections(b.torso_and_legs(), centre, heights, angles, slab=max(spacing, 0.015))
    radii = _hanging_radii(sections, heights, ease=ease, fitted_above=top, flare=0.0, flare_below=crotch)
    builder = _Builder()
    hip_rings = [builder.add(_ring(centre(y), up, angles, r)) for y, r in zip(heights, radii, strict=True)]
    builder.tube(hip_rings, chart=0)
    last = hip_rings[-1]
    pos = builder.positions()
    front, back = pos[last[0]], pos[last[segments // 2]]
    gap = 0.5 * np.linalg.norm(lm["hip_left"] - lm["hip_right"])
    t = np.linspace(0, 1, max(3, int(np.ceil(np.linalg.norm(front - back) / spacing))) + 1)[1:-1]
    seam_pts = front + t[:, None] * (back - front) - np.sin(np.pi * t)[:, None] * up * 0.4 * gap
    seam = builder.add(seam_pts)
    left_loop, right_loop = _split(last, 0, segments // 2, seam)
    ankle_y = 0.5 * (lm["ankle_left"][1] + lm["ankle_right"][1])
    hem = crotch - length * (crotch - ankle_y)
    for chart, (side, loop) in enumerate((("left", left_loop), ("right", right_loop)), start=1):
        hip, knee, ankle = lm[f"hip_{side}"], lm[f"knee_{side}"], lm[f"ankle_{side}"]

        def axis_point(y: float, hip=hip, knee=knee, ankle=ankle) -> np.ndarray:
            if y >= knee[1]:
                s = (hip[1] - y) / (hip[1] - knee[1])
                return hip + np.clip(s, 0, 1) * (knee - hip)
            s = (knee[1] - y) / (knee[1] - ankle[1])
            return knee + np.clip(s, 0, 1) * (ankle - knee)

        loop_pts = builder.positions()[loop]
        base = _angles_about(loop_pts, axis_point(crotch), up)
        if base is None:
            loop = loop[::-1][np.r_[-1, : len(loop) - 1]][::-1]
            base = _angles_about(builder.positions()[loop][::-1], axis_point(crotch), up)
        m = len(loop)
        uniform = base[0] + 2 * np.pi * np.arange(m) / m
        leg_heights = np.linspace(crotch, hem, _count(crotch - hem, spacing))[1:]
        points = b.leg_points(side)
        rings = [loop]
        previous = None
        for j, y in enumerate(leg_heights):
            blend = min(1.0, (j + 1) / 4)
            ang = (1 - blend) * base + blend * uniform
            r = _support_radii(points, axis_point(y), up, ang, max(spacing, 0.015))
            r = previous if r is None else _smooth_circular(r + ease)
            previous = r
            rings.append(builder.add(_ring(axis_point(y), up, ang, r)))
        builder.tube(rings, chart=chart)
    pinned = np.concatenate(hip_rings[:2])
    return _finish(
        name,
        body,
        builder,
        pinned,
        "waistband (top two rings) skinned to the body",
        clearance=ease * 0.5,
        target=ease,
        iterations=20,
    )


def make_shorts(body: BodyDescription, *, length: float = 0.3, ease: float = 0.02, spacing: float = 0.02) -> Garment:
    """Shorts: :func:`make_trousers` cut at ``length`` of the crotch-to-ankle height."""
    return make_trousers(body, length=length, ease=ease, spacing=spacing, name="shorts")


def make_tshirt(body: BodyDescription, *, ease: float = 0.02, sleeve: float = 0.45, spacing: float = 0.02) -> Garment:
    """A T-shirt: torso tube from the hips, shoulder seams, short sleeves and a yoke up to the neckline.

    The neckline and the shoulder seams are pinned (the shirt hangs from the shoulders).

    Args:
        body: the canonical body.
        ease: clearance from the body, metres.
        sleeve: sleeve length as a fraction of the shoulder-to-elbow length.
        spacing: target edge length, metres.
    """
    b = _Body(body)
    lm = b.lm
    up = np.array([0.0, 1.0, 0.0])
    shoulder_y = 0.5 * (lm["shoulder_left"][1] + lm["shoulder_right"][1])
    width = np.linalg.norm(lm["shoulder_left"] - lm["shoulder_right"])
    armpit = shoulder_y - 0.3 * width
    hem = b.hip_centre[1]
    segments = max(24, int(round(2 * np.pi * 0.2 / spacing / 8)) * 8)
    angles = 2 * np.pi * np.arange(segments) / segments  # 0 front, N/4 left side, N/2 back, 3N/4 right
    heights = np.linspace(hem, armpit, _count(armpit - hem, spacing))
    centre = lambda y: np.array([lm.waist[0], y, lm.waist[2]])  # noqa: E731
    torso_pts = b.verts[~b.arm]
    sections = _vertical_sections(torso_pts, centre, heights, angles, slab=max(spacing, 0.015))
    radii = [_smooth_circular(r + ease) for r in _fill(sections)]
    builder = _Builder()
    torso = [builder.add(_ring(centre(y), up, angles, r)) for y, r in zip(heights, radii, strict=True)]
    builder.tube(torso, chart=0)
    ring = torso[-1]
    quarter, eighth = segments // 4, segments // 8
    loops = {}
    rest = ring
    for side, at in (("left", quarter), ("right", 3 * quarter)):
        s = lm[f"shoulder_{side}"]
        pos = builder.positions()
        i_a, i_b = int(np.nonzero(rest == ring[at - eighth])[0][0]), int(np.nonzero(rest == ring[at + eighth])[0][0])
        p_a, p_b = pos[rest[i_a]], pos[rest[i_b]]
        top = b.verts[np.linalg.norm((b.verts - s)[:, [0, 2]], axis=1) < 0.06][:, 1].max() + ease
        n = max(3, int(np.ceil(2.2 * np.linalg.norm(p_a - p_b) / spacing)))
        t = np.linspace(0, 1, n + 1)[1:-1]
        bump = np.sin(np.pi * t)[:, None]
        line = p_a + t[:, None] * (p_b - p_a)
        seam_pts = line + bump * (np.array([s[0], top, line[:, 2].mean()]) - line) * np.array([0.6, 1.0, 0.0])
        seam = builder.add(seam_pts)
        loops[side], rest = _split(rest, i_a, i_b, seam)
        loops[f"{side}_seam"] = seam
    for chart, side in enumerate(("left", "right"), start=1):
        s, e = lm[f"shoulder_{side}"], lm[f"elbow_{side}"]
        axis = (e - s) / np.linalg.norm(e - s)
        loop = loops[side]
        loop_pts = builder.positions()[loop]
        start = s + axis * max(0.02, float(((loop_pts - s) @ axis).mean()))
        base = _angles_about(loop_pts, start, axis)
        if base is None:
            base = -_angles_about(loop_pts, start, -axis)
        m = len(loop)
        uniform = base[0] + (base[-1] - base[0]) / abs(base[-1] - base[0]) * 2 * np.pi * np.arange(m) / m
        length = sleeve * np.linalg.norm(e - s)
        offsets = np.linspace((loop_pts - s).dot(axis).mean(), length, _count(length, spacing, 3))[1:]
        rings = [loop]
        points = b.arm_points(side)
        for j, d in enumerate(offsets):
            blend = min(1.0, (j + 1) / 3)
            ang = (1 - blend) * base + blend * uniform
            c = s + axis * d
            r = _support_radii(points, c, axis, ang, max(spacing, 0.015))
            r = np.full(m, 0.06) if r is None else _smooth_circular(r + ease)
            rings.append(builder.add(_ring(c, axis, ang, r)))
        builder.tube(rings, chart=chart)
    neck = lm["neck"]
    neck_pts = builder.positions()[rest]
    base = _angles_about(neck_pts, neck, up)
    neck_r = _support_radii(b.verts, neck + up * 0.02, up, base, 0.02)
    neck_r = np.full(len(rest), 0.07) if neck_r is None else _smooth_circular(neck_r + ease, 4)
    neck_ring = _ring(neck + up * 0.02, up, base, neck_r)
    count = _count(float(np.linalg.norm(neck_pts - neck_ring, axis=1).mean()), spacing, 3)
    rings = [rest] + [builder.add(neck_pts + (neck_ring - neck_pts) * t) for t in np.linspace(0, 1, count)[1:]]
    builder.tube(rings, chart=3)
    pinned = np.concatenate([rings[-1], loops["left_seam"], loops["right_seam"]])
    return _finish(
        "tshirt",
        body,
        builder,
        pinned,
        "neckline and shoulder seams skinned to the body",
        clearance=ease * 0.5,
        target=ease,
        iterations=30,
    )


def _fill(sections: list) -> list[np.ndarray]:
    """Replace missing sections (too few body points) with the nearest one above or below."""
    known = [i for i, r in enumerate(sections) if r is not None]
    if not known:
        raise ValueError("body: no body vertices found around the garment's rings; check the landmarks")
    return [sections[min(known, key=lambda k: abs(k - i))] for i in range(len(sections))]


GARMENTS: dict[str, Callable[..., Garment]] = {
    "skirt": make_skirt,
    "dress": make_dress,
    "shorts": make_shorts,
    "trousers": make_trousers,
    "tshirt": make_tshirt,
}


def make_garment(name: str, body: BodyDescription, **options) -> Garment:
    """Build a garment by name (``skirt``, ``dress``, ``shorts``, ``trousers``, ``tshirt``)."""
    if name not in GARMENTS:
        raise ValueError(f"name: expected one of {sorted(GARMENTS)}, got {name!r}")
    return GARMENTS[name](body, **options)


__all__ = [
    "GARMENTS",
    "BodyDescription",
    "BodyLandmarks",
    "Garment",
    "make_dress",
    "make_garment",
    "make_shorts",
    "make_skirt",
    "make_trousers",
    "make_tshirt",
]

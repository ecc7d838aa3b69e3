"""Cloth points carried from one body to another of the same template: the geometric core of
clothing transfer (:mod:`.clothing_transfer` builds the new avatar with it).

Both avatars carry one Gaussian per template vertex, so cloth Gaussian ``n`` of avatar A and vertex
``n`` of avatar B correspond (direct binding). Transfer runs in canonical space, in two stages:

1. **Binding** (:func:`bind_cloth`). Each cloth Gaussian's offset from its own vertex on A is
   written in that vertex's local frame (unit normal, tangent, bitangent; :func:`vertex_frames`)
   and rebuilt from the same vertex on B in B's frame. The tangent follows a fixed neighbour of the
   vertex, so the frame turns with the surface between the two shapes. Optionally the offsets are
   scaled by the local size ratio of B to A (square root of the one-ring area ratio): only along
   the normal (a looser or tighter fit), or entirely.
2. **Resolution** (:func:`resolve_penetrations`). Where the bound garment ends up inside B's body
   or closer than a margin — B's arms are thicker, a fitted offset was slightly inside the skin —
   a short Adam descent on the cloth positions minimises the body-collision penalty
   ``½ max(0, margin − d)²`` (``d`` the signed distance to B's body from
   :func:`monocloth_warp.kernels.body_signed_distance`, the distance that
   :func:`~monocloth_warp.kernels.body_collision_energy` penalises) plus the StVK stretch and
   cotangent bending energies of the garment (:mod:`monocloth_warp.kernels`) against its bound
   shape, so that the garment moves as a piece rather than point by point. Points still closer
   than the margin afterwards are projected onto it along the distance gradient.

Why the cotangent bending energy rather than the dihedral one: it measures how uneven the
displacement from the bound shape is, which is exactly what the resolution should keep small in
canonical space (the rest frame it is meant for). With the dihedral energy, isolated pushed points
left sharper kinks: on the test's fitted top the largest edge strain was 0.4–0.6, against 0.1–0.2.

Only points that may be within the margin are queried against the body: the signed distance is
1-Lipschitz, so a point whose last measured distance minus how far it has moved since still
exceeds the margin cannot collide and needs no query.

Everything is plain tensors (float32/float64, any device); metres; the project's frame.
"""

from __future__ import annotations

import dataclasses
import math

import torch

from monocloth_warp.kernels import body_signed_distance, checks

from .physics import GarmentPhysics, collision_penalty
from .posing import vertex_normals

OFFSET_SCALINGS = ("none", "normal", "all")


@dataclasses.dataclass(frozen=True)
class TransferConfig:
    """How cloth is bound to the new body and how its penetrations are resolved.

    Attributes:
        offset_scaling: "none" (offsets keep their length), "normal" (the normal component is scaled
            by the local size ratio of B to A) or "all" (the whole offset is).
        margin: clearance (metres) the cloth should keep from B's skin, > 0.
        steps: Adam steps of the resolution (run only if some point is within the margin).
        lr: Adam's learning rate in metres (about the largest move per step), decayed linearly to 0,
            so that a point moves at most about ``lr · steps / 2`` (25 mm by default) before the
            final projection.
        collision_weight / stretch_weight / bending_weight: weights of the three energies, each made
            dimensionless by the garment's mean edge length (see :func:`resolve_penetrations`).
        project: afterwards, project the points still within the margin onto it.
    """

    offset_scaling: str = "none"
    margin: float = 0.005
    steps: int = 100
    lr: float = 5e-4
    collision_weight: float = 300.0
    stretch_weight: float = 1.0
    bending_weight: float = 10.0
    project: bool = True

    def __post_init__(self) -> None:
        if self.offset_scaling not in OFFSET_SCALINGS:
            raise ValueError(f"offset_scaling: expected one of {OFFSET_SCALINGS}, got {self.offset_scaling!r}")
        if not (self.margin > 0 and math.isfinite(self.margin)):
            raise ValueError(f"margin: expected a positive distance in metres, got {self.margin}")
        if self.steps < 0:
            raise ValueError(f"steps: expected a non-negative count, got {self.steps}")
        if not self.lr > 0:
            raise ValueError(f"lr: expected a positive learning rate, got {self.lr}")
        for name in ("collision_weight", "stretch_weight", "bending_weight"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name}: expected a non-negative weight, got {getattr(self, name)}")


@dataclasses.dataclass(frozen=True)
class PenetrationReport:
    """How the cloth sits against B's body before and after the resolution (plain numbers).

    Attributes:
        inside_before / inside_after: share of cloth points inside the body (signed distance < 0).
        within_margin_before / within_margin_after: share closer than the margin (inside included).
        max_depth_before / max_depth_after: deepest penetration in metres (0 when none is inside).
        max_displacement: largest move of a point by the resolution, metres.
        steps: Adam steps run (0 when nothing was within the margin).
        projected: points moved onto the margin by the final projection.
    """

    inside_before: float
    inside_after: float
    within_margin_before: float
    within_margin_after: float
    max_depth_before: float
    max_depth_after: float
    max_displacement: float
    steps: int
    projected: int


@dataclasses.dataclass(frozen=True)
class TransferResult:
    """Cloth of avatar A on avatar B's body.

    Attributes:
        indices: ``[M]`` int64 template vertices of the cloth Gaussians (where ``cloth_mask`` is True).
        positions: ``[M, 3]`` canonical cloth positions on B, after the resolution.
        offsets: ``[M, 3]`` the same as offsets from B's template vertices (``positions − verts_b[indices]``).
        bound: ``[M, 3]`` positions after binding, before the resolution.
        report: :class:`PenetrationReport`.
    """

    indices: torch.Tensor
    positions: torch.Tensor
    offsets: torch.Tensor
    bound: torch.Tensor
    report: PenetrationReport


# ------------------------------------------------------------------------------ surface geometry


def vertex_areas(verts: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """``[V]`` one third of the area of the faces around each vertex (barycentric areas)."""
    a, b, c = (verts[faces[:, k]] for k in range(3))
    third = torch.linalg.cross(b - a, c - a).norm(dim=-1) / 6.0
    areas = torch.zeros(verts.shape[0], dtype=verts.dtype, device=verts.device)
    for k in range(3):
        areas = areas.index_add(0, faces[:, k], third)
    return areas


def reference_neighbours(faces: torch.Tensor, num_verts: int) -> torch.Tensor:
    """``[V]`` int64: for each vertex, the next corner of the first face (lowest index) it belongs to,
    or -1 for a vertex in no face. It depends on the topology only, so every shape of a template
    gets the same tangent reference."""
    corner = torch.arange(faces.numel(), device=faces.device)  # face * 3 + corner
    flat = faces.reshape(-1).long()
    first = torch.full((num_verts,), faces.numel(), dtype=torch.int64, device=faces.device)
    first = first.scatter_reduce(0, flat, corner, reduce="amin")
    valid = first < faces.numel()
    face, k = first.clamp_max(faces.numel() - 1).div(3, rounding_mode="floor"), first % 3
    nxt = faces[face, (k + 1) % 3].long()
    return torch.where(valid, nxt, torch.full_like(nxt, -1))


def vertex_frames(verts: torch.Tensor, faces: torch.Tensor, neighbours: torch.Tensor | None = None) -> torch.Tensor:
    """Local frames ``[..., V, 3, 3]`` whose columns are the unit normal, tangent and bitangent of each vertex.

    The tangent is the edge to :func:`reference_neighbours` projected onto the tangent plane; the
    bitangent is ``normal × tangent`` (right-handed, orthonormal). Vertices in no face get zeros.

    Args:
        verts: ``[..., V, 3]`` float32/float64. faces: ``[F, 3]`` int, outward (counter-clockwise).
        neighbours: ``[V]`` from :func:`reference_neighbours` (computed when None).
    """
    if neighbours is None:
        neighbours = reference_neighbours(faces, verts.shape[-2])
    normal = vertex_normals(verts, faces)
    edge = verts[..., neighbours.clamp_min(0), :] - verts
    tangent = edge - (edge * normal).sum(-1, keepdim=True) * normal
    tangent = torch.nn.functional.normalize(tangent, dim=-1, eps=torch.finfo(verts.dtype).tiny)
    tangent = torch.where((neighbours >= 0)[:, None], tangent, torch.zeros_like(tangent))
    return torch.stack([normal, tangent, torch.linalg.cross(normal, tangent)], dim=-1)


def cloth_faces(faces: torch.Tensor, cloth_mask: torch.Tensor) -> torch.Tensor:
    """``[Fc, 3]`` int64 template faces whose three vertices are cloth, renumbered to index the cloth
    points in vertex order (``cloth_mask.nonzero()``)."""
    inside = cloth_mask[faces].all(dim=1)
    renumber = torch.cumsum(cloth_mask.long(), 0) - 1
    return renumber[faces[inside]]


# ------------------------------------------------------------------------------ binding


def bind_cloth(
    verts_a: torch.Tensor,
    verts_b: torch.Tensor,
    faces: torch.Tensor,
    positions_a: torch.Tensor,
    cloth_mask: torch.Tensor,
    offset_scaling: str = "none",
) -> torch.Tensor:
    """Move A's cloth Gaussians onto B's template by their offsets in the local vertex frames.

    Args:
        verts_a, verts_b: ``[N, 3]`` canonical template vertices of A and B (float32/float64, one device).
        faces: ``[F, 3]`` int, the template's outward triangles (shared by A and B).
        positions_a: ``[N, 3]`` A's canonical Gaussian positions (template vertex + offset); only the
            rows of ``cloth_mask`` are read.
        cloth_mask: ``[N]`` bool, A's cloth Gaussians.
        offset_scaling: see :class:`TransferConfig`.

    Returns:
        ``[M, 3]`` the cloth positions on B, in vertex order (``M = cloth_mask.sum()``); differentiable.
    """
    indices = _check_transfer_inputs(verts_a, verts_b, faces, positions_a, cloth_mask)
    if offset_scaling not in OFFSET_SCALINGS:
        raise ValueError(f"offset_scaling: expected one of {OFFSET_SCALINGS}, got {offset_scaling!r}")
    return bind_points(verts_a, verts_b, faces, positions_a[indices], indices, offset_scaling)


def bind_points(
    verts_a: torch.Tensor,
    verts_b: torch.Tensor,
    faces: torch.Tensor,
    points_a: torch.Tensor,
    anchors: torch.Tensor,
    offset_scaling: str = "none",
) -> torch.Tensor:
    """Points ``points_a [M, 3]`` near A's template, moved onto B's: each keeps its offset from its
    anchor vertex ``anchors [M]`` in that vertex's local frame (:func:`vertex_frames`); ``[M, 3]``,
    differentiable. The other arguments as for :func:`bind_cloth` (which binds a template's own rows)."""
    neighbours = reference_neighbours(faces, verts_a.shape[0])
    frame_a = vertex_frames(verts_a, faces, neighbours)[anchors]
    frame_b = vertex_frames(verts_b, faces, neighbours)[anchors]
    local = (frame_a.transpose(-1, -2) @ (points_a - verts_a[anchors])[..., None])[..., 0]
    if offset_scaling != "none":
        ratio = (vertex_areas(verts_b, faces)[anchors] / vertex_areas(verts_a, faces)[anchors]).sqrt()
        if offset_scaling == "normal":
            local = torch.cat([local[:, :1] * ratio[:, None], local[:, 1:]], dim=1)
        else:
            local = local * ratio[:, None]
    return verts_b[anchors] + (frame_b @ local[..., None])[..., 0]


def _check_transfer_inputs(verts_a, verts_b, faces, positions_a, cloth_mask) -> torch.Tensor:
    """Validate :func:`bind_cloth`'s inputs; returns the cloth vertex indices ``[M]``."""
    for name, t in (("verts_a", verts_a), ("verts_b", verts_b), ("positions_a", positions_a)):
        checks.tensor(name, t, checks.FLOATS)
    checks.tensor("faces", faces, checks.INTS)
    if not isinstance(cloth_mask, torch.Tensor) or cloth_mask.dtype != torch.bool:
        raise TypeError(f"cloth_mask: expected a bool tensor, got {getattr(cloth_mask, 'dtype', type(cloth_mask))}")
    shapes = checks.Shapes()
    shapes.check("verts_a", verts_a, ("N", 3))
    shapes.check("verts_b", verts_b, ("N", 3))
    shapes.check("positions_a", positions_a, ("N", 3))
    shapes.check("cloth_mask", cloth_mask, ("N",))
    shapes.check("faces", faces, ("F", 3))
    checks.same_dtype("verts_a", verts_a, verts_b=verts_b, positions_a=positions_a)
    others = {"verts_b": verts_b, "positions_a": positions_a, "faces": faces, "cloth_mask": cloth_mask}
    checks.same_device("verts_a", verts_a, **others)
    checks.index_range("faces", faces, shapes["N"], "template vertices")
    for name, t in (("verts_a", verts_a), ("verts_b", verts_b), ("positions_a", positions_a)):
        checks.finite(name, t)
    indices = torch.nonzero(cloth_mask).flatten()
    if indices.numel() == 0:
        raise ValueError("cloth_mask: selects no Gaussian; there is no cloth to transfer")
    in_face = torch.zeros_like(cloth_mask).index_fill(0, faces.reshape(-1).long(), True)
    loose = indices[~in_face[indices]]
    if loose.numel():
        raise ValueError(
            f"cloth_mask: {loose.numel()} cloth vertices lie in no face (e.g. vertex {int(loose[0])}), "
            "so they have no local frame to carry their offset"
        )
    return indices


# ------------------------------------------------------------------------------ resolution

# The final projection puts points this far beyond the margin (relative), so that round-off in the
# distance does not leave them counted as within it.
_PROJECTION_SLACK = 1.01
_PROJECTION_ROUNDS = 3


def resolve_penetrations(
    positions: torch.Tensor,
    faces: torch.Tensor,
    body_verts: torch.Tensor,
    body_faces: torch.Tensor,
    config: TransferConfig = TransferConfig(),
) -> tuple[torch.Tensor, PenetrationReport]:
    """Push cloth points out of a body (and off it, by the margin) while keeping the garment's shape.

    Minimises, by ``config.steps`` Adam steps from ``positions`` (its rest shape ``x̄``),

        w_c Σ_i ½ max(0, margin − d(x_i))² / ℓ²  +  w_s Σ_f StVK_f(x; x̄) / ℓ²  +  w_b Σ_i cot_i(x; x̄)

    with ``ℓ`` the garment's mean rest edge length (each term then scales like the squared relative
    displacement, so the weights compare), StVK with ``μ = 1, λ = 0`` and the cotangent energy with
    unit stiffness (over the points that lie in a face). Adam keeps one second-moment scale per
    point (:class:`PointAdam`). Nothing runs when no point is within the margin. Then, with
    ``config.project``, points still within the margin move along the distance gradient to just
    beyond it (points in a crease narrower than twice the margin may stay a little within it).

    Args:
        positions: ``[M, 3]`` cloth points (float32/float64), the rest shape of the garment.
        faces: ``[Fc, 3]`` int triangles over the points (may be empty: the points are then free);
            degenerate ones are ignored.
        body_verts: ``[Vb, 3]`` the body, same dtype and device. body_faces: ``[Fb, 3]`` int, outward.
        config: margin, steps, learning rate, weights.

    Returns:
        ``[M, 3]`` resolved positions (detached) and the :class:`PenetrationReport`.
    """
    checks.tensor("positions", positions, checks.FLOATS)
    checks.tensor("faces", faces, checks.INTS)
    shapes = checks.Shapes()
    shapes.check("positions", positions, ("M", 3))
    shapes.check("faces", faces, ("Fc", 3))
    checks.same_device("positions", positions, faces=faces)
    if shapes["M"] == 0:
        raise ValueError("positions: expected at least one cloth point, got M=0")
    checks.index_range("faces", faces, shapes["M"], "cloth points in positions")
    rest = positions.detach()
    faces = _usable_faces(faces.long(), rest)
    dist_before = body_signed_distance(rest, body_verts, body_faces)  # validates the body
    margin = config.margin
    x, steps = rest, 0
    if config.steps and bool((dist_before < margin).any()):
        x, steps = _descend(rest, dist_before, faces, body_verts, body_faces, config), config.steps
    projected = 0
    dist_after = dist_before if steps == 0 else body_signed_distance(x, body_verts, body_faces, check_values=False)
    if config.project:
        x, dist_after, projected = _project(x, dist_after, body_verts, body_faces, margin)
    report = PenetrationReport(
        inside_before=float((dist_before < 0).double().mean()),
        inside_after=float((dist_after < 0).double().mean()),
        within_margin_before=float((dist_before < margin).double().mean()),
        within_margin_after=float((dist_after < margin).double().mean()),
        max_depth_before=float((-dist_before.min()).clamp_min(0)),
        max_depth_after=float((-dist_after.min()).clamp_min(0)),
        max_displacement=float((x - rest).norm(dim=-1).max()),
        steps=steps,
        projected=projected,
    )
    return x, report


def _usable_faces(faces: torch.Tensor, rest: torch.Tensor) -> torch.Tensor:
    """The faces with a usable rest shape (the strain frame of a sliver is ill-conditioned)."""
    if faces.numel() == 0:
        return faces
    p = rest[faces]
    e1, e2, e3 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0], p[:, 2] - p[:, 1]
    double_area = torch.linalg.cross(e1, e2).norm(dim=-1)
    longest = torch.stack([e1, e2, e3], 1).square().sum(-1).amax(-1)
    return faces[double_area > 1e-6 * longest]


def _descend(rest, dist_rest, faces, body_verts, body_faces, config: TransferConfig) -> torch.Tensor:
    margin = config.margin
    physics = GarmentPhysics(faces, rest)
    if faces.numel():
        inv_sq = physics.inverse_square_edge
        # The cotangent energy needs every point it sees to lie in a face: give it those that do.
        bend_points, bending = physics.in_faces()
    else:
        inv_sq = 1.0 / torch.tensor(margin, dtype=rest.dtype, device=rest.device).square()
    x = rest.clone().requires_grad_(True)
    optimizer = PointAdam(x, config.lr)
    # Each point's last measured distance and where it was measured (the Lipschitz bound's anchor).
    anchor_dist, anchor = dist_rest.clone(), rest.clone()
    for step in range(config.steps):
        x.grad = None
        with torch.no_grad():
            lower_bound = anchor_dist - (x - anchor).norm(dim=-1)
            near = torch.nonzero(lower_bound < margin).flatten()
        terms = []
        if near.numel():
            dist = body_signed_distance(x[near], body_verts, body_faces, check_values=False)
            anchor_dist[near] = dist.detach()
            anchor[near] = x.detach()[near]
            terms.append(config.collision_weight * inv_sq * collision_penalty(dist, margin))
        if faces.numel():
            terms.append(config.stretch_weight * inv_sq * physics.stretch(x))
            terms.append(config.bending_weight * bending.bending(x[bend_points]))
        if not terms:
            break
        sum(terms).backward()
        optimizer.step(1.0 - step / config.steps)
    return x.detach()


class PointAdam:
    """Adam whose second moment is per point (``|g|²`` of its 3-vector), not per coordinate.

    Per-coordinate Adam normalises x, y and z separately, which turns a point's step toward the
    diagonals of the world axes: on a sphere pushed outward its points slid sideways and the
    garment stretched unevenly. One scale per point keeps each step along the point's momentum.
    """

    def __init__(self, x: torch.Tensor, lr: float, betas: tuple[float, float] = (0.9, 0.99), eps: float = 1e-12):
        self.x, self.lr, self.betas, self.eps = x, lr, betas, eps
        self.m = torch.zeros_like(x)
        self.v = torch.zeros_like(x[:, 0])
        self.t = 0

    @torch.no_grad()
    def step(self, lr_factor: float = 1.0) -> None:
        b1, b2 = self.betas
        self.t += 1
        g = self.x.grad
        self.m.mul_(b1).add_(g, alpha=1 - b1)
        self.v.mul_(b2).add_(g.square().sum(-1), alpha=1 - b2)
        m_hat = self.m / (1 - b1**self.t)
        v_hat = self.v / (1 - b2**self.t)
        self.x.sub_(self.lr * lr_factor * m_hat / (v_hat.sqrt() + self.eps)[:, None])


def _project(x, dist, body_verts, body_faces, margin: float) -> tuple[torch.Tensor, torch.Tensor, int]:
    """Move points within the margin along the distance gradient to just beyond it (a few rounds, as
    the closest body face may change on the way); returns positions, their distances and the count."""
    x = x.detach().clone()
    moved = torch.zeros(x.shape[0], dtype=torch.bool, device=x.device)
    for _ in range(_PROJECTION_ROUNDS):
        low = torch.nonzero(dist < margin).flatten()
        if low.numel() == 0:
            break
        point = x[low].requires_grad_(True)
        (direction,) = torch.autograd.grad(
            body_signed_distance(point, body_verts, body_faces, check_values=False).sum(), point
        )
        direction = torch.nn.functional.normalize(direction, dim=-1)
        x[low] = x[low] + (_PROJECTION_SLACK * margin - dist[low])[:, None] * direction
        moved[low] = True
        dist = body_signed_distance(x, body_verts, body_faces, check_values=False)
    return x, dist, int(moved.sum())


def transfer_cloth(
    verts_a: torch.Tensor,
    verts_b: torch.Tensor,
    faces: torch.Tensor,
    positions_a: torch.Tensor,
    cloth_mask: torch.Tensor,
    body_verts_b: torch.Tensor,
    body_faces_b: torch.Tensor,
    config: TransferConfig = TransferConfig(),
) -> TransferResult:
    """Move avatar A's cloth Gaussians onto avatar B's body (module docstring): bind, then resolve.

    Args:
        verts_a, verts_b: ``[N, 3]`` canonical template vertices of A and B (same template, float32/float64).
        faces: ``[F, 3]`` int, the template's outward triangles.
        positions_a: ``[N, 3]`` A's canonical Gaussian positions (template vertex + offset).
        cloth_mask: ``[N]`` bool, A's cloth Gaussians; the garment's faces are the template faces
            with three cloth vertices.
        body_verts_b, body_faces_b: ``[Vb, 3]`` / ``[Fb, 3]`` B's body surface (without cloth) in the
            same canonical space, e.g. B's template itself.
        config: :class:`TransferConfig`.

    Returns:
        :class:`TransferResult` (positions on B, their offsets from B's vertices, the bound positions
        before resolution and the :class:`PenetrationReport`).
    """
    bound = bind_cloth(verts_a, verts_b, faces, positions_a, cloth_mask, config.offset_scaling).detach()
    indices = torch.nonzero(cloth_mask).flatten()
    positions, report = resolve_penetrations(bound, cloth_faces(faces, cloth_mask), body_verts_b, body_faces_b, config)
    return TransferResult(indices, positions, positions - verts_b[indices], bound, report)

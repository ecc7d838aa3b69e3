"""Cloth–body collision: signed distance to a moving body mesh and a penetration penalty.

``d(x)`` is the signed distance from a cloth point to the posed body surface, positive outside. The
closest face comes from a ``wp.Mesh`` BVH query with the winding-number sign (robust to holes, such as
a body model's eye sockets, and to overlapping parts); the closest point on that face is then
recomputed exactly in the working precision, so the distance is differentiable w.r.t. both the cloth
and the body positions (the face choice is piecewise constant; at a switch both faces give the same
distance). Very close to the surface, where the direction to the closest point is lost in rounding,
the distance is measured along the face normal instead.

The BVHs are cached per body-faces tensor and device (:func:`._meshes.cached_meshes`): one ``wp.Mesh``
per batch element, rebuilt when the body positions change (not refit: a refit keeps the first body's
tree, which makes results depend on the history of calls) and kept while the same body tensor comes
back unchanged.

Faces must be oriented outward (counter-clockwise seen from outside), as body models are.
"""

import functools
from typing import Any, NamedTuple

import torch
import warp as wp

from . import checks
from ._autodiff import Arr, Out, launch_autodiff
from ._index_plans import checked_index_range
from ._meshes import cached_meshes
from .bridge import launch_over_rows, per_scalar, warp_scalar
from .cloth_rest import check_positive

# Queries look this far for the closest face, so that points deep inside the body still find it.
_MAX_DIST = 1.0e6
# A CPU query is split over threads from this many points a part (a query costs several µs a point).
_SPLIT_MIN_POINTS = 128


@wp.func
def closest_point_barycentric(a: Any, b: Any, c: Any, p: Any):
    """Barycentric weights of the point of triangle abc closest to p (any Warp float vec3 type).

    Ericson's region tests (Real-Time Collision Detection, 5.1.5).
    """
    zero = a.dtype(0.0)
    one = a.dtype(1.0)
    ab = b - a
    ac = c - a
    ap = p - a
    d1 = wp.dot(ab, ap)
    d2 = wp.dot(ac, ap)
    bp = p - b
    d3 = wp.dot(ab, bp)
    d4 = wp.dot(ac, bp)
    cp = p - c
    d5 = wp.dot(ab, cp)
    d6 = wp.dot(ac, cp)
    vc = d1 * d4 - d3 * d2
    vb = d5 * d2 - d1 * d6
    va = d3 * d6 - d5 * d4
    if d1 <= zero and d2 <= zero:
        return wp.vector(one, zero, zero)
    if d3 >= zero and d4 <= d3:
        return wp.vector(zero, one, zero)
    if vc <= zero and d1 >= zero and d3 <= zero:
        v = d1 / (d1 - d3)
        return wp.vector(one - v, v, zero)
    if d6 >= zero and d5 <= d6:
        return wp.vector(zero, zero, one)
    if vb <= zero and d2 >= zero and d6 <= zero:
        w = d2 / (d2 - d6)
        return wp.vector(one - w, zero, w)
    if va <= zero and (d4 - d3) >= zero and (d5 - d6) >= zero:
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        return wp.vector(zero, one - w, w)
    denom = one / (va + vb + vc)
    v = vb * denom
    w = vc * denom
    return wp.vector(one - v - w, v, w)


@functools.cache
def _query_kernel(s: type, replica: int) -> wp.Kernel:
    """The closest-face query of one scalar type; ``replica`` > 0: made again in a Warp module of its
    own, for a part of a split CPU launch (``bridge.launch_over_rows``)."""
    vec3 = wp.types.vector(3, s)

    @wp.kernel(enable_backward=False, module="unique", name=f"collision_query_part{replica}" if replica else None)
    def query(
        x: wp.array2d[vec3],  # [B, V]
        mesh_ids: wp.array[wp.uint64],  # [Bm]
        mesh_batched: int,
        max_dist: float,
        face: wp.array2d[wp.int32],  # [B, V]
        sign: wp.array2d[s],  # [B, V]
    ):
        b, v = wp.tid()
        q = wp.mesh_query_point_sign_winding_number(mesh_ids[b * mesh_batched], wp.vec3(x[b, v]), max_dist, 2.0, 0.5)
        if q.result:
            face[b, v] = q.face
            sign[b, v] = s(q.sign)
        else:
            face[b, v] = -1
            sign[b, v] = s(1.0)

    return query


class _CollisionKernels(NamedTuple):
    """The signed-distance kernel of one scalar type (the closest-face query: :func:`_query_kernel`)."""

    vec3: type
    distance: wp.Kernel


def _make_kernels(s: type) -> _CollisionKernels:
    vec3 = wp.types.vector(3, s)
    zero = s(0.0)
    half = s(0.5)
    # Below this squared distance (relative to the face's squared size) the normal gives the direction.
    eps = s(1e-8) if s == wp.float32 else s(1e-16)

    @wp.kernel(module="unique")
    def distance(
        x: wp.array2d[vec3],  # [B, V]
        body: wp.array2d[vec3],  # [Bb, Vb]
        body_batched: int,
        body_faces: wp.array2d[wp.int32],  # [Fb, 3]
        face: wp.array2d[wp.int32],  # [B, V]
        sign: wp.array2d[s],  # [B, V]
        far: s,
        margin: s,
        stiffness: s,
        dist_out: wp.array2d[s],  # [B, V]
        energy_out: wp.array2d[s],  # [B, V]
    ):
        b, v = wp.tid()
        f = face[b, v]
        d = far
        if f >= 0:
            bb = b * body_batched
            a = body[bb, body_faces[f, 0]]
            ab = body[bb, body_faces[f, 1]]
            ac = body[bb, body_faces[f, 2]]
            p = x[b, v]
            w = closest_point_barycentric(a, ab, ac, p)
            delta = p - (w[0] * a + w[1] * ab + w[2] * ac)
            n = wp.cross(ab - a, ac - a)
            dist_sq = wp.dot(delta, delta)
            if dist_sq > eps * wp.length(n):
                d = sign[b, v] * wp.sqrt(dist_sq)
            else:
                d = wp.dot(delta, wp.normalize(n))
        pen = margin - d
        energy = zero
        if pen > zero:
            energy = half * stiffness * pen * pen
        dist_out[b, v] = d
        energy_out[b, v] = energy

    return _CollisionKernels(vec3=vec3, distance=distance)


_kernels = per_scalar(_make_kernels)


def _collide(positions, body_verts, body_faces, margin, stiffness, check_values):
    checks.tensor("positions", positions, checks.FLOATS)
    checks.tensor("body_verts", body_verts, checks.FLOATS)
    checks.tensor("body_faces", body_faces, checks.INTS)
    checks.same_dtype("positions", positions, body_verts=body_verts)
    checks.same_device("positions", positions, body_verts=body_verts, body_faces=body_faces)
    shapes = checks.Shapes()
    if positions.dim() == 2:
        shapes.check("positions", positions, ("V", 3))
        x = positions.unsqueeze(0)
    else:
        shapes.check("positions", positions, ("B", "V", 3))
        x = positions
    if body_verts.dim() == 2:
        shapes.check("body_verts", body_verts, ("Vb", 3))
        body = body_verts.unsqueeze(0)
    elif positions.dim() == 3:
        shapes.check("body_verts", body_verts, ("B", "Vb", 3))
        body = body_verts
    else:
        raise ValueError(f"body_verts: expected shape [Vb, 3] for unbatched positions, got {list(body_verts.shape)}")
    shapes.check("body_faces", body_faces, ("Fb", 3))
    if shapes["Fb"] == 0:
        raise ValueError("body_faces: expected at least one triangle")
    checked_index_range("body_faces", body_faces, shapes["Vb"], "vertices in body_verts")
    margin = check_positive("margin", margin, allow_zero=True)
    stiffness = check_positive("stiffness", stiffness, allow_zero=True)
    if check_values:
        checks.finite("body_verts", body_verts)
        checks.finite("positions", positions)

    kern = _kernels(x.dtype)
    vec3 = kern.vec3
    batch, num_verts = x.shape[:2]
    meshes = cached_meshes(body_faces, body, body_verts, winding_number=True)
    face = torch.empty((batch, num_verts), dtype=torch.int32, device=x.device)
    sign = torch.empty((batch, num_verts), dtype=x.dtype, device=x.device)
    points, batched = x.detach(), int(body.shape[0] > 1)
    launch_over_rows(
        lambda part: _query_kernel(warp_scalar(x.dtype), part),
        (batch, num_verts),
        lambda lo, hi: [points[:, lo:hi], meshes.ids, batched, _MAX_DIST, face[:, lo:hi], sign[:, lo:hi]],
        x.device,
        min_rows=_SPLIT_MIN_POINTS,
    )
    dist, energy = launch_autodiff(
        kern.distance,
        (batch, num_verts),
        [
            Arr(x, vec3),
            Arr(body, vec3),
            int(body.shape[0] > 1),
            Arr(meshes.faces32),
            Arr(face),
            Arr(sign),
            _MAX_DIST,
            margin,
            stiffness,
        ],
        [Out((batch, num_verts), x.dtype), Out((batch, num_verts), x.dtype)],
    )
    if positions.dim() == 2:
        return dist[0], energy[0]
    return dist, energy


def body_signed_distance(
    positions: torch.Tensor,
    body_verts: torch.Tensor,
    body_faces: torch.Tensor,
    *,
    check_values: bool = True,
) -> torch.Tensor:
    """Signed distance from each cloth point to the body surface (positive outside), differentiable.

    Args:
        positions: ``[V, 3]`` or ``[B, V, 3]`` cloth points, float32/float64.
        body_verts: ``[Vb, 3]`` (shared) or ``[B, Vb, 3]`` (one posed body per batch element), same dtype.
        body_faces: ``[Fb, 3]`` int32/int64 outward-oriented triangles; range checked once per tensor.
        check_values: check that the positions are finite (a device sync); pass False in hot loops.

    Returns:
        ``[V]`` or ``[B, V]`` signed distances in metres, differentiable w.r.t. ``positions`` and
        ``body_verts``.
    """
    return _collide(positions, body_verts, body_faces, 0.0, 0.0, check_values)[0]


def body_collision_energy(
    positions: torch.Tensor,
    body_verts: torch.Tensor,
    body_faces: torch.Tensor,
    *,
    margin: float = 0.005,
    stiffness: float = 1.0,
    check_values: bool = True,
) -> torch.Tensor:
    """Penalty on cloth points closer to the body than ``margin`` or inside it: ``k/2 · max(0, margin − d)²``.

    ``d`` is :func:`body_signed_distance`. The body's BVH is cached per ``body_faces`` tensor and rebuilt
    over ``body_verts`` when they change (about 22 ms for Anny's 27k faces on the CPU).

    Args:
        positions: ``[V, 3]`` or ``[B, V, 3]``, float32/float64.
        body_verts: ``[Vb, 3]`` or ``[B, Vb, 3]``.
        body_faces: ``[Fb, 3]`` outward-oriented.
        margin: clearance in metres that the cloth should keep from the skin, ≥ 0.
        stiffness: ``k`` ≥ 0.
        check_values: check that positions are finite (a device sync); pass False in hot loops.

    Returns:
        ``[V]`` or ``[B, V]`` energies, differentiable w.r.t. ``positions`` and ``body_verts``.
    """
    return _collide(positions, body_verts, body_faces, margin, stiffness, check_values)[1]


__all__ = ["body_collision_energy", "body_signed_distance", "closest_point_barycentric"]

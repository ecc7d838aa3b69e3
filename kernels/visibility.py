"""Visibility by ray casting: which share of a few rays from each point escapes a triangle mesh.

For points ``o_n`` and unit directions ``d_k`` (``k < K``, shared by every point), with a triangle mesh
as the occluder::

    visibility[n] = (1/K) · #{k : the ray o_n + t·d_k, 0 ≤ t ≤ max_distance, hits no triangle}

One ray per (point, direction) through the mesh's ``wp.Mesh`` BVH (``wp.mesh_query_ray_anyhit``,
Warp's watertight ray–triangle test: a ray through a shared edge or vertex hits). The BVH is cached
per faces tensor and refit when the vertices change (:func:`._meshes.cached_meshes`; an any-hit answer does not
depend on the tree's topology, so a refit gives what a fresh build would). Several
directions spread over a cone (:func:`cone_directions`) give a directional light a soft edge.

Not differentiable (a step function of the geometry), so the kernel has no adjoint; the result
carries no gradient. Geometry is queried in float32 (Warp's BVH); float64 inputs give float64
fractions of the same float32 test.
"""

from __future__ import annotations

import functools
import math

import torch
import warp as wp

from . import checks
from ._index_plans import checked_index_range
from ._meshes import cached_meshes
from .bridge import launch_over_rows

# A CPU launch is split over threads from this many points a part (each casts K rays).
_SPLIT_MIN_POINTS = 128


@functools.cache
def _visibility_kernel(replica: int) -> wp.Kernel:
    """The ray-casting kernel; ``replica`` > 0: made again in a Warp module of its own, for a part of
    a split CPU launch (``bridge.launch_over_rows``)."""

    @wp.kernel(enable_backward=False, module="unique", name=f"visibility_part{replica}" if replica else None)
    def _visibility(
        mesh: wp.uint64,
        origins: wp.array[wp.vec3],  # [N]
        directions: wp.array[wp.vec3],  # [K], unit
        max_distance: float,
        escaped: wp.array[wp.int32],  # [N] rays that hit nothing
    ):
        n = wp.tid()
        count = int(0)
        for k in range(directions.shape[0]):
            if not wp.mesh_query_ray_anyhit(mesh, origins[n], directions[k], max_distance):
                count += 1
        escaped[n] = count

    return _visibility


def cone_directions(direction: torch.Tensor, half_angle_deg: float, count: int) -> torch.Tensor:
    """``count`` unit directions spread evenly over a cone of ``half_angle_deg`` around ``direction [3]``.

    A fixed Vogel (sunflower) pattern over the cone's disc — the first at its centre — so that the
    same light gives the same rays every call (no noise from frame to frame). ``count = 1`` or a
    zero angle gives ``direction`` alone (normalised). Differentiable w.r.t. ``direction``.

    Returns:
        ``[count, 3]``, ``direction``'s dtype and device.
    """
    if count < 1:
        raise ValueError(f"count: expected at least one direction, got {count}")
    if not 0 <= half_angle_deg < 90:
        raise ValueError(f"half_angle_deg: expected an angle in [0, 90) degrees, got {half_angle_deg}")
    d = torch.nn.functional.normalize(direction, dim=0)
    if count == 1 or half_angle_deg == 0:
        return d.expand(count, 3)
    axis = [1.0, 0.0, 0.0] if abs(float(d[2])) > 0.9 else [0.0, 0.0, 1.0]  # any axis not along d
    helper = torch.tensor(axis, dtype=d.dtype, device=d.device)
    u = torch.nn.functional.normalize(torch.linalg.cross(d, helper), dim=0)
    v = torch.linalg.cross(d, u)
    i = torch.arange(count, dtype=d.dtype, device=d.device)
    radius = math.tan(math.radians(half_angle_deg)) * torch.sqrt(i / (count - 1))
    angle = i * math.pi * (3.0 - math.sqrt(5.0))  # the golden angle
    rays = d + radius[:, None] * (angle.cos()[:, None] * u + angle.sin()[:, None] * v)
    return torch.nn.functional.normalize(rays, dim=1)


def ray_visibility(
    origins: torch.Tensor,
    directions: torch.Tensor,
    verts: torch.Tensor,
    faces: torch.Tensor,
    *,
    max_distance: float = math.inf,
    check_values: bool = True,
) -> torch.Tensor:
    """Share of the rays from each origin along ``directions`` that hit no triangle (module docstring).

    Args:
        origins: ``[N, 3]`` ray origins (world), float32/float64. Start them off the surface they sit on
            (e.g. a small step along its normal), or the surface shadows itself.
        directions: ``[K, 3]`` ray directions (K ≥ 1, normalised here; zero vectors are an error),
            shared by every origin; same dtype and device.
        verts: ``[V, 3]`` the occluding mesh's vertices, same dtype and device.
        faces: ``[F, 3]`` int32/int64 triangles (F = 0: nothing occludes); range checked once per tensor.
        max_distance: hits further than this along a ray (metres) do not occlude; > 0.
        check_values: check that the inputs are finite and the directions non-zero (a device sync);
            pass False in hot loops.

    Returns:
        ``[N]`` visibilities in [0, 1] (multiples of 1/K), ``origins``' dtype and device, no gradient.
    """
    checks.tensor("origins", origins, checks.FLOATS)
    checks.tensor("directions", directions, checks.FLOATS)
    checks.tensor("verts", verts, checks.FLOATS)
    checks.tensor("faces", faces, checks.INTS)
    checks.same_dtype("origins", origins, directions=directions, verts=verts)
    checks.same_device("origins", origins, directions=directions, verts=verts, faces=faces)
    shapes = checks.Shapes()
    shapes.check("origins", origins, ("N", 3))
    shapes.check("directions", directions, ("K", 3))
    shapes.check("verts", verts, ("V", 3))
    shapes.check("faces", faces, ("F", 3))
    if shapes["K"] == 0:
        raise ValueError("directions: expected at least one direction, got shape [0, 3]")
    if not max_distance > 0:
        raise ValueError(f"max_distance: expected a distance > 0, got {max_distance}")
    checked_index_range("faces", faces, shapes["V"], "vertices in verts")
    if check_values:
        checks.finite("origins", origins)
        checks.finite("directions", directions)
        checks.finite("verts", verts)
        if bool((directions.detach().norm(dim=1) == 0).any()):
            raise ValueError("directions: expected non-zero vectors, found a zero direction")
    if shapes["F"] == 0:
        return torch.ones(shapes["N"], dtype=origins.dtype, device=origins.device)
    escaped = torch.empty(shapes["N"], dtype=torch.int32, device=origins.device)
    if shapes["N"]:
        # any hit: the answer does not depend on the tree's topology, so a refit serves (_meshes.CachedMeshes)
        meshes = cached_meshes(faces, verts.unsqueeze(0), verts, winding_number=False, refit=True)
        rays = torch.nn.functional.normalize(directions.detach(), dim=1).to(torch.float32)
        points, mesh, reach = origins.detach().to(torch.float32), meshes.meshes[0].id, min(float(max_distance), 1.0e30)
        launch_over_rows(
            _visibility_kernel,
            shapes["N"],
            lambda lo, hi: [mesh, points[lo:hi], rays, reach, escaped[lo:hi]],
            origins.device,
            min_rows=_SPLIT_MIN_POINTS,
        )
    return escaped.to(origins.dtype) / shapes["K"]


__all__ = ["cone_directions", "ray_visibility"]

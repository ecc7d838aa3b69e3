"""Geometric metrics: Chamfer distance between point sets and the share of points inside a mesh.

Distances are in the units of the inputs (metres in this project: multiply by 100 for the
centimetres papers report).
"""

from collections.abc import Sequence

import numpy as np
import torch
import warp as wp
from scipy.spatial import cKDTree

from monocloth_warp.kernels import checks
from monocloth_warp.kernels.bridge import launch_tensors, warp_scope

ArrayLike = torch.Tensor | np.ndarray | Sequence[Sequence[float]]


def _points(name: str, x: ArrayLike) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name}: expected [N, 3] points, got shape {list(arr.shape)}")
    if arr.shape[0] == 0:
        raise ValueError(f"{name}: expected at least one point, got none")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name}: expected finite coordinates, found NaN or infinite entries")
    return arr


def nearest_distances(a: ArrayLike, b: ArrayLike) -> np.ndarray:
    """[N] float64 Euclidean distance from each point of ``a`` ([N, 3]) to its nearest point of ``b`` ([M, 3]).

    A KD-tree over ``b`` (scipy), queried with every CPU core; tensors on any device are copied to the CPU.
    """
    a, b = _points("a", a), _points("b", b)
    dist, _ = cKDTree(b).query(a, k=1, workers=-1)
    return dist


def chamfer_distance(a: ArrayLike, b: ArrayLike) -> float:
    """Symmetric Chamfer distance: ``½ (mean_a min_b |a − b| + mean_b min_a |a − b|)``.

    The average of the two directed mean nearest-neighbour distances (not squared), in the units of
    the inputs, so it reads as "how far apart the two surfaces are on average". ``a`` is [N, 3],
    ``b`` is [M, 3] (tensors or arrays).
    """
    return 0.5 * float(nearest_distances(a, b).mean() + nearest_distances(b, a).mean())


@wp.kernel(enable_backward=False)
def _inside(mesh: wp.uint64, points: wp.array(dtype=wp.vec3), inside: wp.array(dtype=wp.int32)):
    i = wp.tid()
    # The winding-number sign is defined everywhere; the distance bound only limits the closest point.
    q = wp.mesh_query_point_sign_winding_number(mesh, points[i], 1.0e10)
    inside[i] = wp.where(q.result and q.sign < 0.0, 1, 0)


def points_inside(points: torch.Tensor, verts: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """Which points lie inside a closed triangle mesh, by its generalised winding number (> ½ inside).

    Args:
        points: [N, 3] float32/float64 query points.
        verts: [V, 3] float mesh vertices, same device as ``points``.
        faces: [F, 3] int32/int64 vertex indices with outward (counter-clockwise seen from outside)
            winding, same device.

    Returns:
        [N] bool on ``points``' device. The winding number degrades gracefully on meshes with small
        holes (eye or mouth openings of a body model). Runs on CPU or CUDA (Warp, float32 geometry).
    """
    checks.tensor("points", points, checks.FLOATS)
    checks.tensor("verts", verts, checks.FLOATS)
    checks.tensor("faces", faces, checks.INTS)
    checks.same_device("points", points, verts=verts, faces=faces)
    shapes = checks.Shapes()
    shapes.check("points", points, ("N", 3))
    shapes.check("verts", verts, ("V", 3))
    shapes.check("faces", faces, ("F", 3))
    if shapes["F"] == 0:
        raise ValueError("faces: expected at least one triangle, got none")
    checks.index_range("faces", faces, shapes["V"], "vertices in verts")
    checks.finite("verts", verts)
    checks.finite("points", points)
    inside = torch.zeros(shapes["N"], dtype=torch.int32, device=points.device)
    if shapes["N"] == 0:
        return inside.bool()
    points32 = points.detach().to(torch.float32).contiguous()
    verts32 = verts.detach().to(torch.float32).contiguous()
    faces32 = faces.to(torch.int32).reshape(-1).contiguous()
    with warp_scope(points.device) as device:
        mesh = wp.Mesh(
            points=wp.from_torch(verts32, dtype=wp.vec3), indices=wp.from_torch(faces32), support_winding_number=True
        )
        launch_tensors(_inside, shapes["N"], [mesh.id, points32, inside], points.device)
        if device.is_cuda:
            # The mesh (its BVH) is freed on return; let the queries finish first. An evaluation metric,
            # not a training hot path, so the wait costs nothing that matters.
            wp.synchronize_stream(wp.get_stream(device))
    return inside.bool()


def inside_fraction(points: torch.Tensor, verts: torch.Tensor, faces: torch.Tensor) -> float:
    """Share of ``points`` ([N, 3]) inside the closed mesh ``(verts [V, 3], faces [F, 3])``, in [0, 1].

    See :func:`points_inside`; NaN when there are no points. Used for the share of cloth Gaussians
    that have sunk into the body.
    """
    inside = points_inside(points, verts, faces)
    return float(inside.float().mean()) if inside.numel() else float("nan")

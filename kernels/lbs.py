"""Linear blend skinning: Warp kernels, their torch autograd bridge and the public op ``skin_points``.

Math (per batch element ``b`` and point ``n``, over the point's bone influences ``k``)::

    blended[b, n] = Σ_k w[n, k] · A[b, j(n, k)]                        (3×3)
    posed[b, n]   = blended[b, n] · p[b, n] + Σ_k w[n, k] · t[b, j(n, k)]

with ``A`` and ``t`` the linear part and translation of the affine bone transforms; their bottom
rows are ignored. ``blended`` is what rotates Gaussian orientations and covariances.

The backward pass is written by hand so that no gradient is a contended scatter:

* points and weights: one thread per point (or per point-influence pair), gathering what it needs;
* bone transforms: every (point, influence) entry adds to one of only J bones, so the entries are
  sorted by bone once (cached per index tensor) and each thread reduces a short run of consecutive
  entries in registers, issuing one atomic add per bone it saw instead of one per entry.
"""

from typing import NamedTuple

import torch
import warp as wp
from torch.autograd.function import once_differentiable

from . import checks
from ._index_plans import PLANS, checked_index_range, segment_plan
from .bridge import fresh_empty, launch_tensors, per_scalar

# Entries reduced by one thread in the bone-gradient kernel: long enough to cut atomics ~32×,
# short enough to keep tens of thousands of threads in flight on a GPU.
_BONE_CHUNK = 32


class _SkinKernels(NamedTuple):
    """The skinning kernels of one scalar type."""

    split_transforms: wp.Kernel
    forward: wp.Kernel
    backward_points: wp.Kernel
    backward_weights: wp.Kernel
    backward_bones: wp.Kernel


def _make_kernels(s: type) -> _SkinKernels:
    vec3 = wp.types.vector(3, s)
    mat33 = wp.types.matrix((3, 3), s)
    zero = s(0.0)

    @wp.func
    def add_affine(v_transforms: wp.array4d[s], b: int, j: int, a: mat33, t: vec3):
        # the twelve entries of a 4×4 gradient one by one (the bottom row has none)
        for r in range(3):
            for c in range(3):
                wp.atomic_add(v_transforms, b, j, r, c, a[r, c])
            wp.atomic_add(v_transforms, b, j, r, 3, t[r])

    # The kernels below read the bones as separate linear-part and translation arrays: reading the
    # [B, J, 4, 4] transforms in place made the forward twice as slow on an H100 (110 µs against 50
    # at 1M points), so one launch copies the two parts out first.
    @wp.kernel(enable_backward=False, module="unique")
    def split_transforms(
        transforms: wp.array4d[s],  # [B, J, 4, 4], any strides
        lin: wp.array2d[mat33],  # [B, J] out
        trans: wp.array2d[vec3],  # [B, J] out
    ):
        b, j = wp.tid()
        m = transforms
        lin[b, j] = mat33(
            m[b, j, 0, 0], m[b, j, 0, 1], m[b, j, 0, 2],
            m[b, j, 1, 0], m[b, j, 1, 1], m[b, j, 1, 2],
            m[b, j, 2, 0], m[b, j, 2, 1], m[b, j, 2, 2],
        )  # fmt: skip
        trans[b, j] = vec3(m[b, j, 0, 3], m[b, j, 1, 3], m[b, j, 2, 3])

    @wp.kernel(enable_backward=False, module="unique")
    def forward(
        points: wp.array2d[vec3],  # [B or 1, N]
        points_batched: int,
        lin: wp.array2d[mat33],  # [B, J]
        trans: wp.array2d[vec3],  # [B, J]
        indices: wp.array2d[wp.int32],  # [N, K] (null when dense)
        weights: wp.array2d[s],  # [N, K] or [N, J] when dense
        dense: int,
        posed: wp.array2d[vec3],  # [B, N]
        blended: wp.array2d[mat33],  # [B, N]
    ):
        b, n = wp.tid()
        a = mat33()
        t = vec3()
        for k in range(weights.shape[1]):
            w = weights[n, k]
            if w != zero:
                j = k
                if dense == 0:
                    j = indices[n, k]
                a += w * lin[b, j]
                t += w * trans[b, j]
        posed[b, n] = a @ points[b * points_batched, n] + t
        blended[b, n] = a

    @wp.kernel(enable_backward=False, module="unique")
    def backward_points(
        blended: wp.array2d[mat33],  # [B, N]
        v_posed: wp.array2d[vec3],  # [B, N]
        points_batched: int,
        v_points: wp.array2d[vec3],  # [B or 1, N]
    ):
        n = wp.tid()
        acc = vec3()
        for b in range(v_posed.shape[0]):
            g = wp.transpose(blended[b, n]) @ v_posed[b, n]
            if points_batched != 0:
                v_points[b, n] = g
            else:
                acc += g
        if points_batched == 0:
            v_points[0, n] = acc

    @wp.kernel(enable_backward=False, module="unique")
    def backward_weights(
        points: wp.array2d[vec3],
        points_batched: int,
        lin: wp.array2d[mat33],
        trans: wp.array2d[vec3],
        indices: wp.array2d[wp.int32],
        dense: int,
        v_posed: wp.array2d[vec3],  # [B, N]
        v_blended: wp.array2d[mat33],  # [B, N]
        v_weights: wp.array2d[s],  # [N, K]
    ):
        n, k = wp.tid()
        j = k
        if dense == 0:
            j = indices[n, k]
        acc = zero
        for b in range(v_posed.shape[0]):
            moved = lin[b, j] @ points[b * points_batched, n] + trans[b, j]
            acc += wp.dot(v_posed[b, n], moved) + wp.ddot(v_blended[b, n], lin[b, j])
        v_weights[n, k] = acc

    @wp.kernel(enable_backward=False, module="unique")
    def backward_bones(
        points: wp.array2d[vec3],
        points_batched: int,
        indices: wp.array2d[wp.int32],
        weights: wp.array2d[s],
        dense: int,
        order: wp.array[wp.int32],  # [N*K] entries sorted by bone (null when dense)
        chunk: int,
        v_posed: wp.array2d[vec3],
        v_blended: wp.array2d[mat33],
        v_transforms: wp.array4d[s],  # [B, J, 4, 4], accumulated; the bottom rows stay zero
    ):
        b, c = wp.tid()
        num_points = weights.shape[0]
        per_point = weights.shape[1]
        start = c * chunk
        end = wp.min(start + chunk, num_points * per_point)
        current = int(-1)
        acc_a = mat33()
        acc_t = vec3()
        for e in range(start, end):
            # Dense weights are visited bone-major (e = j·N + n); sparse ones through the sort order.
            n = int(0)
            k = int(0)
            j = int(0)
            if dense != 0:
                j = e // num_points
                n = e - j * num_points
                k = j
            else:
                h = order[e]
                n = h // per_point
                k = h - n * per_point
                j = indices[n, k]
            if j != current:
                if current >= 0:
                    add_affine(v_transforms, b, current, acc_a, acc_t)
                current = j
                acc_a = mat33()
                acc_t = vec3()
            w = weights[n, k]
            if w != zero:
                g = v_posed[b, n]
                acc_a += w * (wp.outer(g, points[b * points_batched, n]) + v_blended[b, n])
                acc_t += w * g
        if current >= 0:
            add_affine(v_transforms, b, current, acc_a, acc_t)

    return _SkinKernels(
        split_transforms=split_transforms,
        forward=forward,
        backward_points=backward_points,
        backward_weights=backward_weights,
        backward_bones=backward_bones,
    )


_kernels = per_scalar(_make_kernels)


class _SkinPoints(torch.autograd.Function):
    """Autograd bridge; inputs are validated, contiguous-or-not tensors of one dtype and device."""

    @staticmethod
    def forward(ctx, points, transforms, weights, indices):
        # points [N, 3] or [B, N, 3], transforms [B, J, 4, 4], weights [N, K], indices [N, K] int32
        # or None (dense). Contiguous once here, so the saved tensors need no copies in backward.
        points, weights = points.contiguous(), weights.contiguous()
        kern = _kernels(points.dtype)
        device = points.device
        (batch, num_bones), num_points = transforms.shape[:2], points.shape[-2]
        opts = dict(dtype=points.dtype, device=device)
        posed = torch.empty((batch, num_points, 3), **opts)
        blended = torch.empty((batch, num_points, 3, 3), **opts)
        lin = torch.empty((batch, num_bones, 3, 3), **opts)
        trans = torch.empty((batch, num_bones, 3), **opts)
        launch_tensors(kern.split_transforms, (batch, num_bones), [transforms, lin, trans], device)
        pts = points if points.dim() == 3 else points.unsqueeze(0)
        dense = indices is None
        launch_tensors(
            kern.forward,
            (batch, num_points),
            [pts, int(pts.shape[0] == batch), lin, trans, indices, weights, int(dense), posed, blended],
            device,
        )
        ctx.save_for_backward(pts, lin, trans, weights, indices, blended)
        ctx.shapes = (points.shape, transforms.shape)
        return posed, blended

    @staticmethod
    @once_differentiable
    def backward(ctx, v_posed, v_blended):
        points, lin, trans, weights, indices, blended = ctx.saved_tensors
        kern = _kernels(points.dtype)
        device = points.device
        batch, num_bones = lin.shape[:2]
        num_points, per_point = weights.shape
        points_batched = int(points.shape[0] == batch)
        dense = int(indices is None)
        v_posed = v_posed.contiguous()
        v_blended = v_blended.contiguous()
        want_points, want_transforms, want_weights = ctx.needs_input_grad[:3]
        v_points = v_transforms = v_weights = None
        if want_points:
            v_points = fresh_empty(points)
            launch_tensors(kern.backward_points, num_points, [blended, v_posed, points_batched, v_points], device)
            v_points = v_points.view(ctx.shapes[0])
        if want_weights:
            v_weights = fresh_empty(weights)
            launch_tensors(
                kern.backward_weights,
                (num_points, per_point),
                [points, points_batched, lin, trans, indices, dense, v_posed, v_blended, v_weights],
                device,
            )
        if want_transforms:
            v_transforms = torch.zeros(ctx.shapes[1], dtype=points.dtype, device=device)
            order = None if dense else segment_plan(indices, num_bones)[0]
            launch_tensors(
                kern.backward_bones,
                (batch, -(-num_points * per_point // _BONE_CHUNK)),
                [points, points_batched, indices, weights, dense, order, _BONE_CHUNK, v_posed, v_blended, v_transforms],
                device,
            )
        return v_points, v_transforms, v_weights, None


def skin_points(
    points: torch.Tensor,
    bone_transforms: torch.Tensor,
    skin_weights: torch.Tensor,
    skin_indices: torch.Tensor | None = None,
    *,
    check_values: bool = True,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Skin points with linear blend skinning (differentiable, float32 or float64, CPU or CUDA).

    Args:
        points: ``[N, 3]`` shared by the batch, or ``[B, N, 3]`` one set per batch element.
        bone_transforms: ``[B, J, 4, 4]`` affine bone transforms (canonical → posed, column-vector
            convention ``x' = T x``); the bottom row is ignored.
        skin_weights: dense ``[N, J]`` when ``skin_indices`` is None, else sparse ``[N, K]``.
        skin_indices: ``[N, K]`` int32/int64 bone index of each sparse weight, or None. Its range
            ``[0, J)`` is checked once per index tensor.
        check_values: check that the weights are finite; this reads them back (a device sync).
            Pass False in hot loops once the weights are validated.

    Returns:
        ``posed [B, N, 3]`` and ``blended [B, N, 3, 3]``, the weight-blended linear part that maps
        canonical directions (and covariance factors) to posed ones. Same dtype and device as
        ``points``; gradients flow to points, bone transforms and weights.
    """
    checks.tensor("points", points, checks.FLOATS)
    checks.tensor("bone_transforms", bone_transforms, checks.FLOATS)
    checks.tensor("skin_weights", skin_weights, checks.FLOATS)
    checks.same_dtype("points", points, bone_transforms=bone_transforms, skin_weights=skin_weights)
    checks.same_device(
        "points", points, bone_transforms=bone_transforms, skin_weights=skin_weights, skin_indices=skin_indices
    )
    shapes = checks.Shapes()
    shapes.check("bone_transforms", bone_transforms, ("B", "J", 4, 4))
    if points.dim() == 2:
        shapes.check("points", points, ("N", 3))
    else:
        shapes.check("points", points, ("B", "N", 3))
    if skin_indices is None:
        shapes.check("skin_weights", skin_weights, ("N", "J"))
    else:
        checks.tensor("skin_indices", skin_indices, checks.INTS)
        shapes.check("skin_weights", skin_weights, ("N", "K"))
        shapes.check("skin_indices", skin_indices, ("N", "K"))
    if check_values:
        checks.finite("skin_weights", skin_weights)
    if skin_indices is not None:
        checked_index_range("skin_indices", skin_indices, shapes["J"], "bones in bone_transforms")

    indices32 = None
    if skin_indices is not None:
        indices32 = PLANS.get("int32", skin_indices, (), lambda: skin_indices.to(torch.int32).contiguous())
    return _SkinPoints.apply(points, bone_transforms, skin_weights, indices32)


__all__ = ["skin_points"]

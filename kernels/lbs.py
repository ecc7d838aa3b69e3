"""Linear blend skinning: Warp kernels, their torch autograd bridges and the public ops ``skin_points``
and ``posed_frames``.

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

``posed_frames`` turns the blended linear parts into what rotates Gaussians (per ``b``, ``n``)::

    R[b, n]     = special Gram–Schmidt of the first two columns of blended[b, n]   (3×3 rotation)
    quat[b, n]  = q(R[b, n]) ⊗ quats[n] / |quats[n]|                               (wxyz, unit)

with ``q(R)`` the unit quaternion of ``R`` by Markley's variant of Shepperd's method, the branch
chosen as ``roma.rotmat_to_unitquat`` chooses it, so that the result has roma's sign too. One
thread per Gaussian each way (on the CPU, ranges of Gaussians launched at once from
``bridge.launch_over_rows``); the backward, written by hand, starts from the forward's rotations and
sums a shared quaternion's gradient over the batch in registers, so it has no atomics either.
"""

import functools
from collections.abc import Callable
from typing import NamedTuple

import torch
import warp as wp
from torch.autograd.function import once_differentiable

from . import checks
from ._index_plans import PLANS, checked_index_range, segment_plan
from .bridge import fresh_empty, launch_over_rows, launch_tensors, per_scalar, warp_scalar

# Entries reduced by one thread in the bone-gradient kernel: long enough to cut atomics ~32×,
# short enough to keep tens of thousands of threads in flight on a GPU.
_BONE_CHUNK = 32

# Gaussians a part of a split CPU launch of posed_frames takes at least (some 30 µs of work forward).
_FRAMES_SPLIT_MIN_ROWS = 1024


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


class _FrameKernels(NamedTuple):
    """The kernels of ``posed_frames`` of one scalar type."""

    forward: wp.Kernel
    backward: wp.Kernel


@functools.cache
def _frame_kernels(s: type, replica: int) -> _FrameKernels:
    """``posed_frames``' kernels of scalar type ``s``; ``replica`` > 0: made again in Warp modules of
    their own, for a part of a split CPU launch (``bridge.launch_over_rows``)."""
    vec3 = wp.types.vector(3, s)
    vec4 = wp.types.vector(4, s)
    mat33 = wp.types.matrix((3, 3), s)
    zero = s(0.0)
    one = s(1.0)
    # torch.nn.functional.normalize's default floor on the norm of an input quaternion
    quat_floor = s(1.0e-12)
    part = f"_part{replica}" if replica else ""

    @wp.func
    def columns(m: mat33):
        return vec3(m[0, 0], m[1, 0], m[2, 0]), vec3(m[0, 1], m[1, 1], m[2, 1]), vec3(m[0, 2], m[1, 2], m[2, 2])

    @wp.func
    def quat_branch(x: vec3, y: vec3, z: vec3) -> int:
        # roma.rotmat_to_unitquat's choice, for the rotation with columns x, y, z: the largest of
        # the four 4·q_i², the first of ties (its argmax), each summed in its order
        best = one + x[0] - y[1] - z[2]
        branch = int(0)
        d = one + y[1] - z[2] - x[0]
        if d > best:
            best = d
            branch = 1
        d = one + z[2] - x[0] - y[1]
        if d > best:
            best = d
            branch = 2
        d = one + x[0] + y[1] + z[2]
        if d > best:
            branch = 3
        return branch

    @wp.func
    def quat_candidate(x: vec3, y: vec3, z: vec3, branch: int) -> vec4:
        # 4·q_i·q (xyzw), i = branch, of the rotation with columns x, y, z (Markley 2008, eq. 8)
        if branch == 0:
            return vec4(one + x[0] - y[1] - z[2], x[1] + y[0], x[2] + z[0], y[2] - z[1])
        if branch == 1:
            return vec4(y[0] + x[1], one + y[1] - z[2] - x[0], y[2] + z[1], z[0] - x[2])
        if branch == 2:
            return vec4(z[0] + x[2], z[1] + y[2], one + z[2] - x[0] - y[1], x[1] - y[0])
        return vec4(y[2] - z[1], z[0] - x[2], x[1] - y[0], one + x[0] + y[1] + z[2])

    @wp.func
    def candidate_adjoint(v_c: vec4, branch: int):
        # the adjoint of quat_candidate: the cotangents of the columns x, y, z
        if branch == 0:
            return vec3(v_c[0], v_c[1], v_c[2]), vec3(v_c[1], -v_c[0], v_c[3]), vec3(v_c[2], -v_c[3], -v_c[0])
        if branch == 1:
            return vec3(-v_c[1], v_c[0], -v_c[3]), vec3(v_c[0], v_c[1], v_c[2]), vec3(v_c[3], v_c[2], -v_c[1])
        if branch == 2:
            return vec3(-v_c[2], v_c[3], v_c[0]), vec3(-v_c[3], -v_c[2], v_c[1]), vec3(v_c[0], v_c[1], v_c[2])
        return vec3(v_c[3], v_c[2], -v_c[1]), vec3(-v_c[2], v_c[3], v_c[0]), vec3(v_c[1], -v_c[0], v_c[3])

    @wp.kernel(enable_backward=False, module="unique", name=f"posed_frames_forward{part}")
    def forward(
        blended: wp.array2d[mat33],  # [B, N]
        quats: wp.array2d[vec4],  # [B or 1, N] wxyz
        quats_batched: int,
        quats_out: wp.array2d[vec4],  # [B, N] wxyz
        rotations: wp.array2d[mat33],  # [B, N]
    ):
        b, n = wp.tid()
        # roma.special_gramschmidt (epsilon 0: colinear or zero columns give NaN, as there)
        c0, c1, _c2 = columns(blended[b, n])
        x = c0 / wp.length(c0)
        u = c1 - wp.dot(x, c1) * x
        y = u / wp.length(u)
        z = wp.cross(x, y)
        rotations[b, n] = mat33(
            x[0], y[0], z[0],
            x[1], y[1], z[1],
            x[2], y[2], z[2],
        )  # fmt: skip
        c = quat_candidate(x, y, z, quat_branch(x, y, z))
        p = c / wp.length(c)  # xyzw
        q = quats[b * quats_batched, n]
        q = q / wp.max(wp.length(q), quat_floor)  # wxyz
        pv = vec3(p[0], p[1], p[2])
        qv = vec3(q[1], q[2], q[3])
        v = p[3] * qv + q[0] * pv + wp.cross(pv, qv)
        quats_out[b, n] = vec4(p[3] * q[0] - wp.dot(pv, qv), v[0], v[1], v[2])

    # The backward reads the forward's rotations rather than redoing the Gram–Schmidt's divisions: the
    # same floats, so the same branch. The two norms are recomputed as the forward had them (y·c1
    # for |u| would save a square root but lose precision when the columns are nearly parallel).
    @wp.kernel(enable_backward=False, module="unique", name=f"posed_frames_backward{part}")
    def backward(
        blended: wp.array2d[mat33],  # [B, N]
        quats: wp.array2d[vec4],  # [B or 1, N] wxyz
        quats_batched: int,
        rotations: wp.array2d[mat33],  # [B, N], the forward's
        v_quats_out: wp.array2d[vec4],  # [B, N] (null: no cotangent)
        v_rotations: wp.array2d[mat33],  # [B, N] (null: no cotangent)
        v_blended: wp.array2d[mat33],  # [B, N] out (null: not wanted)
        v_quats: wp.array2d[vec4],  # [B or 1, N] out (null: not wanted)
    ):
        n = wp.tid()
        has_v_quats = v_quats_out.shape[0] > 0
        want_blended = v_blended.shape[0] > 0
        want_quats = v_quats.shape[0] > 0
        acc_q = vec4()
        for b in range(rotations.shape[0]):
            x, y, z = columns(rotations[b, n])
            v_x = vec3()
            v_y = vec3()
            v_z = vec3()
            q_in = quats[b * quats_batched, n]
            r = wp.max(wp.length(q_in), quat_floor)
            q = q_in / r
            v_q = vec4()
            if has_v_quats:
                branch = quat_branch(x, y, z)
                c = quat_candidate(x, y, z, branch)
                inv_c = one / wp.length(c)
                p = c * inv_c
                g = v_quats_out[b, n]
                gv = vec3(g[1], g[2], g[3])
                pv = vec3(p[0], p[1], p[2])
                qv = vec3(q[1], q[2], q[3])
                # out = p ⊗ q is bilinear; each factor's cotangent is g multiplied by the other's conjugate
                v_pv = q[0] * gv - g[0] * qv + wp.cross(qv, gv)
                v_p = vec4(v_pv[0], v_pv[1], v_pv[2], g[0] * q[0] + wp.dot(gv, qv))
                v_qv = p[3] * gv - g[0] * pv + wp.cross(gv, pv)
                v_q = vec4(g[0] * p[3] + wp.dot(gv, pv), v_qv[0], v_qv[1], v_qv[2])
                v_x, v_y, v_z = candidate_adjoint((v_p - wp.dot(p, v_p) * p) * inv_c, branch)
            if want_blended:
                if v_rotations.shape[0] > 0:
                    g_x, g_y, g_z = columns(v_rotations[b, n])
                    v_x += g_x
                    v_y += g_y
                    v_z += g_z
                c0, c1, _c2 = columns(blended[b, n])
                # z = x × y; y = u / |u| with u = c1 − (x·c1) x; x = c0 / |c0|
                v_x += wp.cross(y, v_z)
                v_y += wp.cross(v_z, x)
                xc1 = wp.dot(x, c1)
                v_u = (v_y - wp.dot(y, v_y) * y) / wp.length(c1 - xc1 * x)
                xu = wp.dot(x, v_u)
                v_c1 = v_u - xu * x
                v_x -= xu * c1 + xc1 * v_u
                v_c0 = (v_x - wp.dot(x, v_x) * x) / wp.length(c0)
                v_blended[b, n] = mat33(
                    v_c0[0], v_c1[0], zero,
                    v_c0[1], v_c1[1], zero,
                    v_c0[2], v_c1[2], zero,
                )  # fmt: skip
            if want_quats:
                # torch's normalize: no gradient through the norm where the floor holds
                if r > quat_floor:
                    v_q -= wp.dot(q, v_q) * q
                v_q = v_q / r
                if quats_batched != 0:
                    v_quats[b, n] = v_q
                else:
                    acc_q += v_q
        if want_quats and quats_batched == 0:
            v_quats[0, n] = acc_q

    return _FrameKernels(forward=forward, backward=backward)


def _frame_kernel_of(dtype: torch.dtype, which: str) -> Callable[[int], wp.Kernel]:
    return lambda part: getattr(_frame_kernels(warp_scalar(dtype), part), which)


def _rows(t: torch.Tensor | None, lo: int, hi: int) -> torch.Tensor | None:
    """Gaussians ``lo`` to ``hi`` − 1 of a ``[B, N, ...]`` tensor (a view), for a part of a split launch."""
    return None if t is None else t[:, lo:hi]


class _PosedFrames(torch.autograd.Function):
    """Autograd bridge; inputs are validated tensors of one dtype and device, quats ``[B or 1, N, 4]``."""

    @staticmethod
    def forward(ctx, blended, quats):
        device = blended.device
        batch, num_points = blended.shape[:2]
        opts = dict(dtype=blended.dtype, device=device)
        quats_out = torch.empty((batch, num_points, 4), **opts)
        rotations = torch.empty((batch, num_points, 3, 3), **opts)
        quats_batched = int(quats.shape[0] == batch)
        launch_over_rows(
            _frame_kernel_of(blended.dtype, "forward"),
            (batch, num_points),
            lambda lo, hi: [
                _rows(blended, lo, hi),
                _rows(quats, lo, hi),
                quats_batched,
                _rows(quats_out, lo, hi),
                _rows(rotations, lo, hi),
            ],
            device,
            min_rows=_FRAMES_SPLIT_MIN_ROWS,
        )
        ctx.save_for_backward(blended, quats, rotations)
        ctx.set_materialize_grads(False)  # an unused output (often the rotations) gets no zero cotangent
        return quats_out, rotations

    @staticmethod
    @once_differentiable
    def backward(ctx, v_quats_out, v_rotations):
        blended, quats, rotations = ctx.saved_tensors
        want_blended = ctx.needs_input_grad[0] and (v_quats_out is not None or v_rotations is not None)
        want_quats = ctx.needs_input_grad[1] and v_quats_out is not None  # the rotations do not read them
        if not (want_blended or want_quats):
            return None, None
        v_blended = fresh_empty(blended) if want_blended else None
        v_quats = fresh_empty(quats) if want_quats else None
        quats_batched = int(quats.shape[0] == blended.shape[0])

        launch_over_rows(
            _frame_kernel_of(blended.dtype, "backward"),
            blended.shape[1],
            lambda lo, hi: [
                _rows(blended, lo, hi),
                _rows(quats, lo, hi),
                quats_batched,
                _rows(rotations, lo, hi),
                _rows(v_quats_out, lo, hi),
                _rows(v_rotations, lo, hi),
                _rows(v_blended, lo, hi),
                _rows(v_quats, lo, hi),
            ],
            blended.device,
            min_rows=_FRAMES_SPLIT_MIN_ROWS,
        )
        return v_blended, v_quats


def posed_frames(
    blended: torch.Tensor, quats: torch.Tensor, *, check_values: bool = True
) -> tuple[torch.Tensor, torch.Tensor]:
    """Pose Gaussian orientations by the rotations nearest blended skinning frames (differentiable,
    float32 or float64, CPU or CUDA).

    One pass for what takes roma and torch about two hundred small ops: ``R =
    roma.special_gramschmidt(blended[..., :2])``, then ``roma.rotmat_to_unitquat(R)`` times the
    normalised quaternions, with the same results to rounding (the quaternions' signs included).

    Args:
        blended: ``[B, N, 3, 3]`` blended linear parts, e.g. :func:`skin_points`' second result. Only
            the first two columns are read: the rotation is their special Gram–Schmidt
            orthonormalisation (``roma.special_gramschmidt``; exact for rigid frames). Colinear or zero
            columns give NaN.
        quats: ``[N, 4]`` shared by the batch, or ``[B, N, 4]``: wxyz orientations, any non-zero
            norm (each is normalised first, as ``torch.nn.functional.normalize`` does).
        check_values: check that both inputs are finite; this reads them back (a device sync).
            Pass False in hot loops.

    Returns:
        ``quats [B, N, 4]`` wxyz unit quaternions ``q(R) ⊗ quats / |quats|``, where ``q(R)`` is
        ``roma.rotmat_to_unitquat``'s quaternion of the rotation (its sign choice included), and the
        rotations ``R [B, N, 3, 3]`` (columns: the unit first column, the unit part of the second
        orthogonal to it, their cross product). Same dtype and device as ``blended``; gradients flow
        to both inputs (the third column of ``blended`` gets zero).
    """
    checks.tensor("blended", blended, checks.FLOATS)
    checks.tensor("quats", quats, checks.FLOATS)
    checks.same_dtype("blended", blended, quats=quats)
    checks.same_device("blended", blended, quats=quats)
    shapes = checks.Shapes()
    shapes.check("blended", blended, ("B", "N", 3, 3))
    if quats.dim() == 2:
        shapes.check("quats", quats, ("N", 4))
    else:
        shapes.check("quats", quats, ("B", "N", 4))
    if check_values:
        checks.finite("blended", blended)
        checks.finite("quats", quats)
    return _PosedFrames.apply(blended, quats if quats.dim() == 3 else quats.unsqueeze(0))


__all__ = ["posed_frames", "skin_points"]

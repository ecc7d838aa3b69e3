"""View-dependent colours from real spherical harmonics (3DGS convention): Warp kernels, bridge, public op.

Per camera ``c`` and Gaussian ``n``, with ``d = (μ − o_c) / |μ − o_c|`` the unit direction from the
camera centre ``o_c = −Rᵀ t`` to the Gaussian::

    color[c, n] = max(0, 0.5 + Σ_k Y_k(d) · sh[n, k])      k < (degree + 1)²

``Y_k`` are the real SH basis polynomials of 3DGS/gsplat (degree ≤ 3, the usual constants and signs).
The backward pass is written by hand: one thread per Gaussian loops over the cameras, so neither the
coefficient nor the mean gradients need atomics; gradients reach ``means`` through ``d``.
"""

from typing import Any, NamedTuple

import torch
import warp as wp
from torch.autograd.function import once_differentiable

from . import checks
from .bridge import fresh_empty, fresh_zeros, launch_tensors, per_scalar

C0 = 0.28209479177387814
C1 = 0.4886025119029199
C2 = (1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792, 0.5462742152960396)
C3 = (
    -0.5900435899266435,
    2.890611442640554,
    -0.4570457994644658,
    0.3731763325901154,
    -0.4570457994644658,
    1.445305721320277,
    -0.5900435899266435,
)
MAX_DEGREE = 3


@wp.func
def offset(view: Any, mean: Any):
    """mean − camera centre, with the centre −Rᵀ t of the 4×4 view matrix."""
    t = wp.vector(view[0, 3], view[1, 3], view[2, 3])
    return wp.vector(
        mean[0] + view[0, 0] * t[0] + view[1, 0] * t[1] + view[2, 0] * t[2],
        mean[1] + view[0, 1] * t[0] + view[1, 1] * t[1] + view[2, 1] * t[2],
        mean[2] + view[0, 2] * t[0] + view[1, 2] * t[1] + view[2, 2] * t[2],
    )


@wp.func
def basis(d: Any):
    """The 16 real SH basis values at the unit direction d (degree ≤ 3)."""
    x, y, z = d[0], d[1], d[2]
    c0 = type(x)(C0)
    c1 = type(x)(C1)
    c20 = type(x)(wp.static(C2[0]))
    c21 = type(x)(wp.static(C2[1]))
    c22 = type(x)(wp.static(C2[2]))
    c23 = type(x)(wp.static(C2[3]))
    c24 = type(x)(wp.static(C2[4]))
    c30 = type(x)(wp.static(C3[0]))
    c31 = type(x)(wp.static(C3[1]))
    c32 = type(x)(wp.static(C3[2]))
    c33 = type(x)(wp.static(C3[3]))
    c34 = type(x)(wp.static(C3[4]))
    c35 = type(x)(wp.static(C3[5]))
    c36 = type(x)(wp.static(C3[6]))
    two = type(x)(2.0)
    three = type(x)(3.0)
    four = type(x)(4.0)
    xx, yy, zz = x * x, y * y, z * z
    return wp.vector(
        c0,
        -c1 * y,
        c1 * z,
        -c1 * x,
        c20 * x * y,
        c21 * y * z,
        c22 * (two * zz - xx - yy),
        c23 * x * z,
        c24 * (xx - yy),
        c30 * y * (three * xx - yy),
        c31 * x * y * z,
        c32 * y * (four * zz - xx - yy),
        c33 * z * (two * zz - three * xx - three * yy),
        c34 * x * (four * zz - xx - yy),
        c35 * z * (xx - yy),
        c36 * x * (xx - three * yy),
    )


@wp.func
def basis_vjp(d: Any, g: Any):
    """Σ_k g_k ∇Y_k(d), treating x, y, z as independent."""
    x, y, z = d[0], d[1], d[2]
    c1 = type(x)(C1)
    c20 = type(x)(wp.static(C2[0]))
    c21 = type(x)(wp.static(C2[1]))
    c22 = type(x)(wp.static(C2[2]))
    c23 = type(x)(wp.static(C2[3]))
    c24 = type(x)(wp.static(C2[4]))
    c30 = type(x)(wp.static(C3[0]))
    c31 = type(x)(wp.static(C3[1]))
    c32 = type(x)(wp.static(C3[2]))
    c33 = type(x)(wp.static(C3[3]))
    c34 = type(x)(wp.static(C3[4]))
    c35 = type(x)(wp.static(C3[5]))
    c36 = type(x)(wp.static(C3[6]))
    two = type(x)(2.0)
    three = type(x)(3.0)
    four = type(x)(4.0)
    six = type(x)(6.0)
    eight = type(x)(8.0)
    xx, yy, zz = x * x, y * y, z * z
    gx = -c1 * g[3]
    gy = -c1 * g[1]
    gz = c1 * g[2]
    gx += c20 * y * g[4] - two * c22 * x * g[6] + c23 * z * g[7] + two * c24 * x * g[8]
    gy += c20 * x * g[4] + c21 * z * g[5] - two * c22 * y * g[6] - two * c24 * y * g[8]
    gz += c21 * y * g[5] + four * c22 * z * g[6] + c23 * x * g[7]
    gx += (
        six * c30 * x * y * g[9]
        + c31 * y * z * g[10]
        - two * c32 * x * y * g[11]
        - six * c33 * x * z * g[12]
        + c34 * (four * zz - three * xx - yy) * g[13]
        + two * c35 * x * z * g[14]
        + three * c36 * (xx - yy) * g[15]
    )
    gy += (
        three * c30 * (xx - yy) * g[9]
        + c31 * x * z * g[10]
        + c32 * (four * zz - xx - three * yy) * g[11]
        - six * c33 * y * z * g[12]
        - two * c34 * x * y * g[13]
        - two * c35 * y * z * g[14]
        - six * c36 * x * y * g[15]
    )
    gz += (
        c31 * x * y * g[10]
        + eight * c32 * y * z * g[11]
        + c33 * (six * zz - three * xx - three * yy) * g[12]
        + eight * c34 * x * z * g[13]
        + c35 * (xx - yy) * g[14]
    )
    return wp.vector(gx, gy, gz)


class _ShKernels(NamedTuple):
    """The SH kernels of one scalar type and the vector types they take."""

    vec3: type
    mat44: type
    forward: wp.Kernel
    backward: wp.Kernel


def _make_kernels(s: type) -> _ShKernels:
    vec3 = wp.types.vector(3, s)
    vec16 = wp.types.vector(16, s)
    mat44 = wp.types.matrix((4, 4), s)
    zero = s(0.0)
    half = s(0.5)

    @wp.kernel(enable_backward=False, module="unique")
    def forward(
        sh: wp.array3d[s],  # [N, B, D]
        means: wp.array[vec3],  # [N]
        viewmats: wp.array[mat44],  # [C]
        num_bases: int,
        colors: wp.array3d[s],  # [C, N, D] out
    ):
        c, n = wp.tid()
        y = basis(wp.normalize(offset(viewmats[c], means[n])))
        for ch in range(sh.shape[2]):
            value = half
            for k in range(num_bases):
                value += y[k] * sh[n, k, ch]
            colors[c, n, ch] = wp.max(value, zero)

    @wp.kernel(enable_backward=False, module="unique")
    def backward(
        sh: wp.array3d[s],
        means: wp.array[vec3],
        viewmats: wp.array[mat44],
        num_bases: int,
        colors: wp.array3d[s],  # [C, N, D] from the forward pass
        v_colors: wp.array3d[s],  # [C, N, D]
        v_sh: wp.array3d[s],  # [N, B, D] out, zero-initialised
        v_means: wp.array[vec3],  # [N] out
    ):
        n = wp.tid()
        g_mean = vec3()
        for c in range(viewmats.shape[0]):
            v = offset(viewmats[c], means[n])
            length = wp.length(v)
            d = wp.normalize(v)
            y = basis(d)
            g_y = vec16()
            for ch in range(sh.shape[2]):
                if colors[c, n, ch] > zero:
                    g = v_colors[c, n, ch]
                    for k in range(num_bases):
                        v_sh[n, k, ch] = v_sh[n, k, ch] + y[k] * g
                        g_y[k] = g_y[k] + sh[n, k, ch] * g
            if num_bases > 1 and length > zero:
                g_d = basis_vjp(d, g_y)
                g_mean += (g_d - d * wp.dot(d, g_d)) / length
        v_means[n] = g_mean

    return _ShKernels(vec3=vec3, mat44=mat44, forward=forward, backward=backward)


_kernels = per_scalar(_make_kernels)


class _ShToColor(torch.autograd.Function):
    @staticmethod
    def forward(ctx, sh, means, viewmats, num_bases):
        kern = _kernels(sh.dtype)
        colors = torch.empty((viewmats.shape[0], sh.shape[0], sh.shape[2]), dtype=sh.dtype, device=sh.device)
        launch_tensors(
            kern.forward, (viewmats.shape[0], sh.shape[0]), [sh, means, viewmats, num_bases, colors], sh.device
        )
        ctx.save_for_backward(sh, means, viewmats, colors)
        ctx.num_bases = num_bases
        return colors

    @staticmethod
    @once_differentiable
    def backward(ctx, v_colors):
        sh, means, viewmats, colors = ctx.saved_tensors
        kern = _kernels(sh.dtype)
        v_sh = fresh_zeros(sh)
        v_means = fresh_empty(means)
        launch_tensors(
            kern.backward,
            sh.shape[0],
            [sh, means, viewmats, ctx.num_bases, colors, v_colors, v_sh, v_means],
            sh.device,
        )
        return v_sh, v_means, None, None


def sh_to_color(sh: torch.Tensor, means: torch.Tensor, viewmats: torch.Tensor, degree: int) -> torch.Tensor:
    """Evaluate per-camera colours from spherical-harmonic coefficients (differentiable, CPU or CUDA).

    Args:
        sh: ``[N, B, D]`` coefficients, ``B ≥ (degree + 1)²`` bases (only the first ``(degree + 1)²`` are
            read, so a degree schedule can grow into a fixed tensor) and D channels (3 for RGB).
        means: ``[N, 3]`` world-space Gaussian centres; the view direction runs from the camera centre
            to each centre.
        viewmats: ``[C, 4, 4]`` world→camera transforms (OpenCV). No gradient.
        degree: SH degree, 0 to 3.

    Returns:
        ``[C, N, D]`` colours ``max(0, 0.5 + Σ_k Y_k(dir) · sh[:, k])``, same dtype and device as ``sh``;
        gradients flow to ``sh`` and ``means``.
    """
    checks.tensor("sh", sh, checks.FLOATS)
    checks.tensor("means", means, checks.FLOATS)
    checks.tensor("viewmats", viewmats, checks.FLOATS)
    checks.same_dtype("sh", sh, means=means, viewmats=viewmats)
    checks.same_device("sh", sh, means=means, viewmats=viewmats)
    shapes = checks.Shapes()
    shapes.check("sh", sh, ("N", "B", "D"))
    shapes.check("means", means, ("N", 3))
    shapes.check("viewmats", viewmats, ("C", 4, 4))
    if isinstance(degree, bool) or not isinstance(degree, int) or not 0 <= degree <= MAX_DEGREE:
        raise ValueError(f"degree: expected an int in [0, {MAX_DEGREE}], got {degree!r}")
    num_bases = (degree + 1) ** 2
    if shapes["B"] < num_bases:
        raise ValueError(f"sh: degree {degree} needs at least {num_bases} bases, got shape {list(sh.shape)}")
    if viewmats.requires_grad:
        raise ValueError("viewmats: gradients w.r.t. cameras are not supported; pass viewmats.detach()")
    return _ShToColor.apply(sh, means, viewmats, num_bases)


__all__ = ["sh_to_color"]

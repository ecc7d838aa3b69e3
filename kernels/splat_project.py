"""Gaussian splatting, stage 1: projection of 3D Gaussians to screen-space ellipses (EWA), and its backward.

Math, per camera ``c`` and Gaussian ``n`` (the conventions gsplat and 3DGS share)::

    q = quat / |quat|  (wxyz),  R = R(q),  M = R · diag(scale),  Σ = M Mᵀ
    p = W μ + t                        (W, t: rotation and translation of viewmat c, OpenCV camera)
    Σc = W Σ Wᵀ
    u, v = p.x / p.z, p.y / p.z  clamped to the guard band [-lim_neg, lim_pos] per axis, where
        lim_x_pos = (width - cx) / fx + 0.3 · tan_fovx,  lim_x_neg = cx / fx + 0.3 · tan_fovx,
        tan_fovx = 0.5 · width / fx  (1.3 × the half-FOV tangent for a centred principal point)
    J = [[fx/z, 0, -fx·u_c/z], [0, fy/z, -fy·v_c/z]]      (the pinhole Jacobian at the clamped point)
    Σ2 = J Σc Jᵀ + 0.3 · I                                 (low-pass filter, px²)
    conic = Σ2⁻¹ stored as (a, b, c) so that  σ(d) = ½(a dx² + c dy²) + b dx dy
    mean2d = (fx · p.x / p.z + cx, fy · p.y / p.z + cy)     (unclamped; pixel centres at +0.5)
    depth = p.z

A Gaussian is culled (radii = 0, all outputs zero, no gradient) when p.z is outside [near, far],
det(Σ2) ≤ 0, its opacity is below 1/255, or its bounding box misses the image. The bounding box is
gsplat's opacity-aware one: half-widths ``ceil(e · sqrt(Σ2_xx))``, ``ceil(e · sqrt(Σ2_yy))`` with
``e = min(3.33, sqrt(2 ln(255 · opacity)))``. It is the axis-aligned box of the ellipse where
``opacity · exp(-σ) ≥ 1/255``, so it contains every pixel the compositing could let through: tiles never
truncate a Gaussian, and a dense evaluation (the reference) gives the same image.

The backward pass is written by hand: one thread per Gaussian loops over the cameras, recomputes the
forward quantities and chains the vector-Jacobian products, so no gradient needs an atomic.
"""

from typing import Any, NamedTuple

import warp as wp

from .bridge import per_scalar

#: Low-pass filter added to the diagonal of every 2D covariance (px²).
EPS2D = 0.3
#: Opacity below which a Gaussian is culled and the level of the opacity-aware bounding box.
ALPHA_THRESHOLD = 1.0 / 255.0
#: Side of the square screen tiles (px).
TILE_SIZE = 16
#: What the rasteriser reads of one projected Gaussian in one camera, written by the projection: a
#: vector of RECORD scalars, read by slot: mean2d, conic (a, b, c), opacity, camera z, the box's
#: half-width and half-height (px), one slot of padding.
MEAN_X, MEAN_Y = 0, 1
CONIC_A, CONIC_B, CONIC_C = 2, 3, 4
OPACITY = 5
DEPTH = 6
RADIUS_X, RADIUS_Y = 7, 8
RECORD = 10


@wp.func
def rotation(q: Any):
    """The rotation matrix of a unit quaternion (w, x, y, z)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    one = type(w)(1.0)
    two = type(w)(2.0)
    return wp.matrix(
        one - two * (y * y + z * z),
        two * (x * y - w * z),
        two * (x * z + w * y),
        two * (x * y + w * z),
        one - two * (x * x + z * z),
        two * (y * z - w * x),
        two * (x * z - w * y),
        two * (y * z + w * x),
        one - two * (x * x + y * y),
        shape=(3, 3),
    )


@wp.func
def rotation_vjp(q: Any, g: Any):
    """The gradient w.r.t. the unit quaternion ``q`` of ``<g, R(q)>``."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    two = type(w)(2.0)
    four = type(w)(4.0)
    gw = two * (x * (g[2, 1] - g[1, 2]) + y * (g[0, 2] - g[2, 0]) + z * (g[1, 0] - g[0, 1]))
    gx = two * (y * (g[0, 1] + g[1, 0]) + z * (g[0, 2] + g[2, 0]) + w * (g[2, 1] - g[1, 2])) - four * x * (
        g[1, 1] + g[2, 2]
    )
    gy = two * (x * (g[0, 1] + g[1, 0]) + z * (g[1, 2] + g[2, 1]) + w * (g[0, 2] - g[2, 0])) - four * y * (
        g[0, 0] + g[2, 2]
    )
    gz = two * (x * (g[0, 2] + g[2, 0]) + y * (g[1, 2] + g[2, 1]) + w * (g[1, 0] - g[0, 1])) - four * z * (
        g[0, 0] + g[1, 1]
    )
    return wp.vector(gw, gx, gy, gz)


@wp.func
def camera_rotation(view: Any):
    """The rotation block of a 4×4 view matrix."""
    return wp.matrix(
        view[0, 0],
        view[0, 1],
        view[0, 2],
        view[1, 0],
        view[1, 1],
        view[1, 2],
        view[2, 0],
        view[2, 1],
        view[2, 2],
        shape=(3, 3),
    )


@wp.func
def guard_limits(k: Any, width: int, height: int):
    """(lim_x_neg, lim_x_pos, lim_y_neg, lim_y_pos) of the clamped x/z and y/z, for intrinsics ``k``."""
    fx, fy, cx, cy = k[0, 0], k[1, 1], k[0, 2], k[1, 2]
    wf = type(fx)(width)
    hf = type(fx)(height)
    tan_x = type(fx)(0.5) * wf / fx
    tan_y = type(fx)(0.5) * hf / fy
    m = type(fx)(0.3)
    return wp.vector(cx / fx + m * tan_x, (wf - cx) / fx + m * tan_x, cy / fy + m * tan_y, (hf - cy) / fy + m * tan_y)


@wp.func
def jacobian(p: Any, k: Any, lim: Any):
    """The pinhole Jacobian at camera point ``p``, its x/z and y/z clamped to the guard band ``lim``."""
    z = p[2]
    zero = type(z)(0.0)
    uc = wp.clamp(p[0] / z, -lim[0], lim[1])
    vc = wp.clamp(p[1] / z, -lim[2], lim[3])
    return wp.matrix(k[0, 0] / z, zero, -k[0, 0] * uc / z, zero, k[1, 1] / z, -k[1, 1] * vc / z, shape=(2, 3))


class ProjectKernels(NamedTuple):
    """The projection kernels of one scalar type and the vector types they take."""

    vec2: type
    vec3: type
    vec4: type
    mat33: type
    mat44: type
    record: type
    forward: wp.Kernel
    backward: wp.Kernel


def _make_kernels(s: type) -> ProjectKernels:
    # The kernels take arrays of the scalar type s (a kernel's array arguments cannot be generic).
    vec2 = wp.types.vector(2, s)
    vec3 = wp.types.vector(3, s)
    vec4 = wp.types.vector(4, s)
    mat22 = wp.types.matrix((2, 2), s)
    mat23 = wp.types.matrix((2, 3), s)
    mat33 = wp.types.matrix((3, 3), s)
    mat44 = wp.types.matrix((4, 4), s)
    record = wp.types.vector(RECORD, s)
    zero = s(0.0)
    two = s(2.0)
    half = s(0.5)
    eps2d = s(EPS2D)
    alpha_threshold = s(ALPHA_THRESHOLD)
    tile = s(TILE_SIZE)

    @wp.kernel(enable_backward=False, module="unique")
    def project_forward(
        means: wp.array[vec3],  # [N]
        quats: wp.array[vec4],  # [N] wxyz, any norm
        scales: wp.array[vec3],  # [N]
        opacities: wp.array[s],  # [N]
        viewmats: wp.array[mat44],  # [C]
        ks: wp.array[mat33],  # [C]
        width: int,
        height: int,
        near: s,
        far: s,
        tiles_x: int,
        tiles_y: int,
        means2d: wp.array2d[vec2],  # [C, N] out
        conics: wp.array2d[vec3],  # [C, N] out
        depths: wp.array2d[s],  # [C, N] out
        radii: wp.array2d[wp.vec2i],  # [C, N] out
        tile_counts: wp.array2d[wp.int32],  # [C, N] out
        records: wp.array2d[record],  # [C, N] out, the rasteriser's copy (see RECORD)
    ):
        c, n = wp.tid()
        means2d[c, n] = vec2()
        conics[c, n] = vec3()
        depths[c, n] = zero
        radii[c, n] = wp.vec2i(0, 0)
        tile_counts[c, n] = 0
        records[c, n] = record()

        view = viewmats[c]
        rot_c = camera_rotation(view)
        p = rot_c @ means[n] + vec3(view[0, 3], view[1, 3], view[2, 3])
        z = p[2]
        opacity = opacities[n]
        if z < near or z > far or opacity < alpha_threshold:
            return
        k = ks[c]
        q = wp.normalize(quats[n])
        m = rotation(q) @ wp.diag(scales[n])
        cov_c = rot_c @ (m @ wp.transpose(m)) @ wp.transpose(rot_c)
        jac = jacobian(p, k, guard_limits(k, width, height))
        cov2 = jac @ cov_c @ wp.transpose(jac) + mat22(eps2d, zero, zero, eps2d)
        det = cov2[0, 0] * cov2[1, 1] - cov2[0, 1] * cov2[1, 0]
        if det <= zero:
            return
        extend = wp.min(s(3.33), wp.sqrt(two * wp.log(opacity / alpha_threshold)))
        rx = wp.ceil(extend * wp.sqrt(cov2[0, 0]))
        ry = wp.ceil(extend * wp.sqrt(cov2[1, 1]))
        if rx <= zero and ry <= zero:
            return
        mx = k[0, 0] * p[0] / z + k[0, 2]
        my = k[1, 1] * p[1] / z + k[1, 2]
        if mx + rx <= zero or mx - rx >= s(width) or my + ry <= zero or my - ry >= s(height):
            return
        conic = vec3(cov2[1, 1] / det, -cov2[0, 1] / det, cov2[0, 0] / det)
        means2d[c, n] = vec2(mx, my)
        conics[c, n] = conic
        depths[c, n] = z
        radii[c, n] = wp.vec2i(int(rx), int(ry))
        records[c, n] = record(mx, my, conic[0], conic[1], conic[2], opacity, z, rx, ry, zero)  # slot order above
        # Tiles whose pixel centres can fall inside the box (the upper bound is inclusive, hence +1).
        x0 = wp.clamp(int(wp.floor((mx - rx) / tile)), 0, tiles_x)
        x1 = wp.clamp(int(wp.floor((mx + rx) / tile)) + 1, 0, tiles_x)
        y0 = wp.clamp(int(wp.floor((my - ry) / tile)), 0, tiles_y)
        y1 = wp.clamp(int(wp.floor((my + ry) / tile)) + 1, 0, tiles_y)
        tile_counts[c, n] = wp.int32((x1 - x0) * (y1 - y0))

    @wp.kernel(enable_backward=False, module="unique")
    def project_backward(
        means: wp.array[vec3],
        quats: wp.array[vec4],
        scales: wp.array[vec3],
        viewmats: wp.array[mat44],
        ks: wp.array[mat33],
        width: int,
        height: int,
        radii: wp.array2d[wp.vec2i],  # [C, N] from the forward pass
        conics: wp.array2d[vec3],  # [C, N] from the forward pass
        v_means2d: wp.array2d[vec2],  # [C, N]
        v_conics: wp.array2d[vec3],  # [C, N]
        v_depths: wp.array2d[s],  # [C, N]
        v_means: wp.array[vec3],  # [N] out
        v_quats: wp.array[vec4],  # [N] out
        v_scales: wp.array[vec3],  # [N] out
    ):
        n = wp.tid()
        raw = quats[n]
        q = wp.normalize(raw)
        rot = rotation(q)
        scale = scales[n]
        m = rot @ wp.diag(scale)
        cov = m @ wp.transpose(m)
        g_mean = vec3()
        g_cov = mat33()
        for c in range(viewmats.shape[0]):
            r = radii[c, n]
            if r[0] == 0 and r[1] == 0:
                continue
            view = viewmats[c]
            rot_c = camera_rotation(view)
            p = rot_c @ means[n] + vec3(view[0, 3], view[1, 3], view[2, 3])
            k = ks[c]
            fx, fy = k[0, 0], k[1, 1]
            lim = guard_limits(k, width, height)
            x, y, z = p[0], p[1], p[2]
            u = x / z
            v = y / z
            uc = wp.clamp(u, -lim[0], lim[1])
            vc = wp.clamp(v, -lim[2], lim[3])
            jac = mat23(fx / z, zero, -fx * uc / z, zero, fy / z, -fy * vc / z)
            cov_c = rot_c @ cov @ wp.transpose(rot_c)

            # conic = Σ2⁻¹: the conic's b enters σ twice, so the symmetric gradient holds b's half.
            cn = conics[c, n]
            q2 = mat22(cn[0], cn[1], cn[1], cn[2])
            gc = v_conics[c, n]
            g_q2 = mat22(gc[0], half * gc[1], half * gc[1], gc[2])
            g_cov2 = -(q2 @ g_q2 @ q2)
            g_jac = two * (g_cov2 @ jac @ cov_c)
            g_cov_c = wp.transpose(jac) @ g_cov2 @ jac
            g_cov += wp.transpose(rot_c) @ g_cov_c @ rot_c

            gm = v_means2d[c, n]
            z2 = z * z
            gx = fx / z * gm[0]
            gy = fy / z * gm[1]
            gz = -(fx * x * gm[0] + fy * y * gm[1]) / z2 + v_depths[c, n]
            gz += -(fx * g_jac[0, 0] + fy * g_jac[1, 1]) / z2
            gz += fx * uc / z2 * g_jac[0, 2] + fy * vc / z2 * g_jac[1, 2]
            if u >= -lim[0] and u <= lim[1]:
                gx += -fx / z2 * g_jac[0, 2]
                gz += fx * u / z2 * g_jac[0, 2]
            if v >= -lim[2] and v <= lim[3]:
                gy += -fy / z2 * g_jac[1, 2]
                gz += fy * v / z2 * g_jac[1, 2]
            g_mean += wp.transpose(rot_c) @ vec3(gx, gy, gz)

        g_m = two * (g_cov @ m)
        g_rot = g_m @ wp.diag(scale)
        v_scales[n] = vec3(
            g_m[0, 0] * rot[0, 0] + g_m[1, 0] * rot[1, 0] + g_m[2, 0] * rot[2, 0],
            g_m[0, 1] * rot[0, 1] + g_m[1, 1] * rot[1, 1] + g_m[2, 1] * rot[2, 1],
            g_m[0, 2] * rot[0, 2] + g_m[1, 2] * rot[1, 2] + g_m[2, 2] * rot[2, 2],
        )
        g_q = rotation_vjp(q, g_rot)
        v_quats[n] = (g_q - q * wp.dot(q, g_q)) / wp.length(raw)
        v_means[n] = g_mean

    return ProjectKernels(
        vec2=vec2,
        vec3=vec3,
        vec4=vec4,
        mat33=mat33,
        mat44=mat44,
        record=record,
        forward=project_forward,
        backward=project_backward,
    )


kernels = per_scalar(_make_kernels)

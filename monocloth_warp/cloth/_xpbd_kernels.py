"""Warp kernels of the XPBD cloth solver (float32), one thread per vertex, constraint or pin.

Constraint kernels take ``order`` (constraint indices grouped by colour) and the colour's ``start``;
no two constraints of a launch share a vertex, so each vertex is written by one thread and there are
no atomics. See :mod:`monocloth_warp.cloth.solver` for the algorithm.
"""

import warp as wp

from monocloth_warp.kernels.cloth_collision import closest_point_barycentric as _closest


@wp.kernel
def predict(
    x: wp.array(dtype=wp.vec3),
    x_prev: wp.array(dtype=wp.vec3),
    v: wp.array(dtype=wp.vec3),
    inv_mass: wp.array(dtype=float),
    gravity: wp.vec3,
    dt: float,
    drag: float,
    max_speed: float,
):
    i = wp.tid()
    x_prev[i] = x[i]
    if inv_mass[i] > 0.0:
        vel = (v[i] + gravity * dt) * drag
        speed = wp.length(vel)
        if speed > max_speed:
            vel = vel * (max_speed / speed)
        x[i] = x[i] + vel * dt


@wp.kernel
def drive_pins(
    x: wp.array(dtype=wp.vec3),
    pins: wp.array(dtype=wp.int32),
    start: wp.array(dtype=wp.vec3),
    end: wp.array(dtype=wp.vec3),
    alpha: float,
):
    p = wp.tid()
    x[pins[p]] = wp.lerp(start[p], end[p], alpha)


@wp.kernel
def advance_body(
    points: wp.array(dtype=wp.vec3),
    previous: wp.array(dtype=wp.vec3),
    start: wp.array(dtype=wp.vec3),
    end: wp.array(dtype=wp.vec3),
    alpha: float,
):
    i = wp.tid()
    previous[i] = points[i]
    points[i] = wp.lerp(start[i], end[i], alpha)


@wp.kernel
def solve_stretch(
    x: wp.array(dtype=wp.vec3),
    inv_mass: wp.array(dtype=float),
    edges: wp.array2d(dtype=wp.int32),
    rest_length: wp.array(dtype=float),
    lam: wp.array(dtype=float),
    order: wp.array(dtype=wp.int32),
    start: int,
    alpha_tilde: float,
):
    c = order[start + wp.tid()]
    i = edges[c, 0]
    j = edges[c, 1]
    wi = inv_mass[i]
    wj = inv_mass[j]
    denom = wi + wj + alpha_tilde
    d = x[i] - x[j]
    length = wp.length(d)
    if denom > 0.0 and length > 1.0e-9:
        n = d / length
        dlam = (rest_length[c] - length - alpha_tilde * lam[c]) / denom
        lam[c] = lam[c] + dlam
        x[i] = x[i] + (wi * dlam) * n
        x[j] = x[j] - (wj * dlam) * n


@wp.kernel
def solve_bend(
    x: wp.array(dtype=wp.vec3),
    inv_mass: wp.array(dtype=float),
    stencils: wp.array2d(dtype=wp.int32),
    rest_angle: wp.array(dtype=float),
    weight: wp.array(dtype=float),
    lam: wp.array(dtype=float),
    order: wp.array(dtype=wp.int32),
    start: int,
    alpha_tilde: float,
):
    c = order[start + wp.tid()]
    i = stencils[c, 0]
    j = stencils[c, 1]
    k = stencils[c, 2]
    l = stencils[c, 3]
    xi = x[i]
    e = x[j] - xi
    n_a = wp.cross(e, x[k] - xi)
    n_b = wp.cross(x[l] - xi, e)
    la = wp.dot(n_a, n_a)
    lb = wp.dot(n_b, n_b)
    le = wp.length(e)
    if la > 1.0e-20 and lb > 1.0e-20 and le > 1.0e-9:
        theta = wp.atan2(wp.dot(wp.cross(n_a, n_b), e) / le, wp.dot(n_a, n_b))
        a = n_a / la
        b = n_b / lb
        # ∂θ/∂x for the signed angle of dihedral_bending_energy (Bridson et al. 2003, negated).
        gk = -le * a
        gl = -le * b
        gi = -(wp.dot(x[k] - x[j], e) / le) * a - (wp.dot(x[l] - x[j], e) / le) * b
        gj = (wp.dot(x[k] - xi, e) / le) * a + (wp.dot(x[l] - xi, e) / le) * b
        wi = inv_mass[i]
        wj = inv_mass[j]
        wk = inv_mass[k]
        wl = inv_mass[l]
        at = alpha_tilde / weight[c]
        denom = wi * wp.dot(gi, gi) + wj * wp.dot(gj, gj) + wk * wp.dot(gk, gk) + wl * wp.dot(gl, gl) + at
        # The angle jumps by 2π where a hinge folds flat onto itself; correct along the short way round.
        gap = rest_angle[c] - theta
        if gap > wp.pi:
            gap = gap - 2.0 * wp.pi
        elif gap < -wp.pi:
            gap = gap + 2.0 * wp.pi
        if denom > 0.0:
            dlam = (gap - at * lam[c]) / denom
            lam[c] = lam[c] + dlam
            x[i] = xi + (wi * dlam) * gi
            x[j] = x[j] + (wj * dlam) * gj
            x[k] = x[k] + (wk * dlam) * gk
            x[l] = x[l] + (wl * dlam) * gl


@wp.kernel
def collide(
    x: wp.array(dtype=wp.vec3),
    x_prev: wp.array(dtype=wp.vec3),
    inv_mass: wp.array(dtype=float),
    mesh: wp.uint64,
    body: wp.array(dtype=wp.vec3),
    body_prev: wp.array(dtype=wp.vec3),
    body_faces: wp.array2d(dtype=wp.int32),
    thickness: float,
    friction: float,
    query_radius: float,
):
    i = wp.tid()
    if inv_mass[i] > 0.0:
        p = x[i]
        q = wp.mesh_query_point_sign_normal(mesh, p, query_radius + thickness)
        if q.result:
            f0 = body_faces[q.face, 0]
            f1 = body_faces[q.face, 1]
            f2 = body_faces[q.face, 2]
            w = _closest(body[f0], body[f1], body[f2], p)
            c = w[0] * body[f0] + w[1] * body[f1] + w[2] * body[f2]
            delta = p - c
            dist = wp.length(delta)
            n = wp.normalize(wp.cross(body[f1] - body[f0], body[f2] - body[f0]))
            d = wp.dot(delta, n)
            if dist > 1.0e-6:
                n = delta * (q.sign / dist)
                d = q.sign * dist
            if d < thickness:
                push = thickness - d
                p = p + push * n
                c_prev = w[0] * body_prev[f0] + w[1] * body_prev[f1] + w[2] * body_prev[f2]
                slip = (p - x_prev[i]) - (c - c_prev)
                tangential = slip - wp.dot(slip, n) * n
                t_len = wp.length(tangential)
                if t_len < friction * push:
                    p = p - tangential
                elif t_len > 0.0:
                    p = p - tangential * (friction * push / t_len)
                x[i] = p


@wp.kernel
def update_velocity(
    x: wp.array(dtype=wp.vec3),
    x_prev: wp.array(dtype=wp.vec3),
    v: wp.array(dtype=wp.vec3),
    inv_dt: float,
):
    i = wp.tid()
    v[i] = (x[i] - x_prev[i]) * inv_dt

"""Differentiable cloth energies on triangle meshes: stretch, bending and inertia.

Every energy returns **per-element** values — one per triangle, bending stencil, vertex or
vertex-time sample — so that callers can mask, weight or inspect them; ``.sum(-1)`` gives the
energy of each batch element. Positions are ``[V, 3]`` (results without a batch axis) or
``[B, V, 3]`` (results ``[B, …]``), float32 or float64, metres; ``faces`` are ``[F, 3]``; the rest
state is ``rest_positions [V, 3]`` (a rest mesh) or ``[V, 2]`` (a flat pattern, e.g. UVs in metres),
of the same dtype and device. Rest-state quantities are built once per (faces, rest) pair and cached
(``cloth_rest``); gradients flow to ``positions`` (the rest state is a constant).

* :func:`stretch_energy` — St. Venant–Kirchhoff membrane: ``A (μ‖G‖² + λ/2 tr(G)²)`` per triangle,
  with the Green strain ``G = ½(FᵀF − I)`` of the deformation gradient ``F = [e1 e2] Dm⁻¹`` measured
  in the rest triangle's own 2-D frame.
* :func:`dihedral_bending_energy` — discrete shells (Grinspun et al. 2003):
  ``k/2 · 3|ē|²/(Ā₁+Ā₂) · (θ − θ̄)²`` per interior edge, rotation invariant, with rest curvature.
* :func:`cotangent_bending_energy` — the quadratic Laplacian energy of the displacement
  ``u = x − x̄``: ``k/2 · |(L u)_i|² / A_i`` per vertex with the rest cotangent Laplacian ``L`` and
  mixed Voronoi areas ``A`` (libigl's ``cotmatrix``/``massmatrix``); summed it is
  ``k/2 · uᵀ L M⁻¹ L u``. Use it in the rest frame (e.g. on canonical cloth offsets).
* :func:`inertia_energy` — ``m_i/(2h²) · |x[t+1] − 2x[t] + x[t−1] − h²g|²`` per vertex and interior
  frame of a time window, with lumped masses from the rest areas: the inertia term of implicit Euler's
  incremental potential.

Body collision lives in ``cloth_collision.py``. Stretch, dihedral bending and inertia are one kernel
each, differentiated by Warp's automatic adjoint (``_autodiff``: each thread reads 3–4 vertices, a
low-contention scatter). The cotangent energy is linear up to a square, so its backward is the same
Laplacian applied to the cotangent-weighted residual: a gather, with no atomics.
"""

from typing import NamedTuple

import torch
import warp as wp
from torch.autograd.function import once_differentiable

from . import checks
from ._autodiff import Arr, Out, launch_autodiff
from .bridge import fresh_empty, launch_tensors, per_scalar
from .cloth_rest import (
    bending_stencils,
    check_mesh,
    check_positive,
    cotangent_laplacian_csr,
    dihedral_rest,
    face_areas,
    lumped_masses,
    rest_plan,
    triangle_frames,
    voronoi_areas,
)


class _ClothKernels(NamedTuple):
    """The cloth-energy kernels of one scalar type and the vector types they take."""

    vec3: type
    mat22: type
    stretch: wp.Kernel
    dihedral: wp.Kernel
    inertia: wp.Kernel
    laplacian: wp.Kernel


def _make_kernels(s: type) -> _ClothKernels:
    vec3 = wp.types.vector(3, s)
    mat22 = wp.types.matrix((2, 2), s)
    zero = s(0.0)
    half = s(0.5)
    one = s(1.0)
    two = s(2.0)

    @wp.kernel(module="unique")
    def stretch(
        x: wp.array2d[vec3],  # [B, V]
        faces: wp.array2d[wp.int32],  # [F, 3]
        dm_inv: wp.array[mat22],  # [F]
        area: wp.array[s],  # [F]
        mu: s,
        lam: s,
        out: wp.array2d[s],  # [B, F]
    ):
        b, f = wp.tid()
        x0 = x[b, faces[f, 0]]
        e1 = x[b, faces[f, 1]] - x0
        e2 = x[b, faces[f, 2]] - x0
        d = dm_inv[f]
        f1 = e1 * d[0, 0] + e2 * d[1, 0]  # columns of F = [e1 e2] Dm⁻¹
        f2 = e1 * d[0, 1] + e2 * d[1, 1]
        g11 = half * (wp.dot(f1, f1) - one)
        g22 = half * (wp.dot(f2, f2) - one)
        g12 = half * wp.dot(f1, f2)
        trace = g11 + g22
        out[b, f] = area[f] * (mu * (g11 * g11 + g22 * g22 + two * g12 * g12) + half * lam * trace * trace)

    @wp.kernel(module="unique")
    def dihedral(
        x: wp.array2d[vec3],  # [B, V]
        stencils: wp.array2d[wp.int32],  # [S, 4]
        rest_angle: wp.array[s],  # [S]
        weight: wp.array[s],  # [S]
        stiffness: s,
        out: wp.array2d[s],  # [B, S]
    ):
        b, e = wp.tid()
        xi = x[b, stencils[e, 0]]
        e_vec = x[b, stencils[e, 1]] - xi
        n_a = wp.cross(e_vec, x[b, stencils[e, 2]] - xi)
        n_b = wp.cross(x[b, stencils[e, 3]] - xi, e_vec)
        energy = zero
        # A collapsed triangle has no normal and so no angle: it contributes nothing (and no NaN).
        if wp.dot(n_a, n_a) * wp.dot(n_b, n_b) * wp.dot(e_vec, e_vec) > zero:
            sin = wp.dot(wp.cross(n_a, n_b), e_vec) / wp.length(e_vec)
            theta = wp.atan2(sin, wp.dot(n_a, n_b))
            delta = theta - rest_angle[e]
            energy = half * stiffness * weight[e] * delta * delta
        out[b, e] = energy

    @wp.kernel(module="unique")
    def inertia(
        x: wp.array3d[vec3],  # [B, T, V]
        mass: wp.array[s],  # [V]
        dt: s,
        gravity: vec3,
        out: wp.array3d[s],  # [B, T - 2, V]
    ):
        b, t, v = wp.tid()
        r = x[b, t + 2, v] - two * x[b, t + 1, v] + x[b, t, v] - (dt * dt) * gravity
        out[b, t, v] = mass[v] / (two * dt * dt) * wp.dot(r, r)

    @wp.kernel(enable_backward=False, module="unique")
    def laplacian(
        x: wp.array2d[vec3],  # [B, V]
        offsets: wp.array[wp.int32],  # [V + 1]
        neighbours: wp.array[wp.int32],  # [N]
        weights: wp.array[s],  # [N]
        diag: wp.array[s],  # [V]
        out: wp.array2d[vec3],  # [B, V]
    ):
        b, i = wp.tid()
        acc = diag[i] * x[b, i]
        for k in range(offsets[i], offsets[i + 1]):
            acc += weights[k] * x[b, neighbours[k]]
        out[b, i] = acc

    return _ClothKernels(
        vec3=vec3, mat22=mat22, stretch=stretch, dihedral=dihedral, inertia=inertia, laplacian=laplacian
    )


_kernels = per_scalar(_make_kernels)


def _batched_positions(positions: torch.Tensor, shapes: checks.Shapes, name: str = "positions") -> torch.Tensor:
    """Validate ``[V, 3]`` or ``[B, V, 3]`` against the bound V; returns a ``[B, V, 3]`` view."""
    checks.tensor(name, positions, checks.FLOATS)
    if positions.dim() == 2:
        shapes.check(name, positions, ("V", 3))
        return positions.unsqueeze(0)
    shapes.check(name, positions, ("B", "V", 3))
    return positions


def _check_common(positions: torch.Tensor, faces: torch.Tensor, rest_positions: torch.Tensor) -> torch.Tensor:
    shapes = check_mesh(faces, rest_positions)
    x = _batched_positions(positions, shapes)
    checks.same_dtype("positions", positions, rest_positions=rest_positions)
    checks.same_device("positions", positions, faces=faces, rest_positions=rest_positions)
    return x


def _unbatch(out: torch.Tensor, positions: torch.Tensor) -> torch.Tensor:
    return out[0] if positions.dim() == 2 else out


def _faces32(faces: torch.Tensor, rest: torch.Tensor) -> torch.Tensor:
    return rest_plan("cloth_faces32", faces, rest, lambda: faces.to(torch.int32).contiguous())


def stretch_energy(
    positions: torch.Tensor,
    faces: torch.Tensor,
    rest_positions: torch.Tensor,
    *,
    mu: float = 1.0,
    lam: float = 0.0,
) -> torch.Tensor:
    """St. Venant–Kirchhoff membrane energy of each triangle against its rest shape.

    ``E_f = A_f (μ ‖G‖²_F + λ/2 tr(G)²)`` with the Green strain ``G = ½ (FᵀF − I)``; ``F = [e1 e2] Dm⁻¹``
    maps the rest triangle (in its own 2-D frame) to the deformed one. Zero for any rigid motion of the
    rest shape; ``μ`` penalises stretch and shear, ``λ`` area change.

    Args:
        positions: ``[V, 3]`` or ``[B, V, 3]`` deformed positions, float32/float64.
        faces: ``[F, 3]`` int32/int64 triangles; the range is checked once per tensor.
        rest_positions: ``[V, 3]`` rest mesh or ``[V, 2]`` flat pattern; no degenerate rest triangles.
        mu: first Lamé parameter (N/m for a membrane), ≥ 0.
        lam: second Lamé parameter, ≥ 0.

    Returns:
        ``[F]`` or ``[B, F]`` energies (J), differentiable w.r.t. ``positions``.
    """
    x = _check_common(positions, faces, rest_positions)
    mu = check_positive("mu", mu, allow_zero=True)
    lam = check_positive("lam", lam, allow_zero=True)
    dm_inv, area = rest_plan("cloth_frames", faces, rest_positions, lambda: triangle_frames(faces, rest_positions))
    kern = _kernels(x.dtype)
    s = x.dtype
    (out,) = launch_autodiff(
        kern.stretch,
        (x.shape[0], faces.shape[0]),
        [
            Arr(x, kern.vec3),
            Arr(_faces32(faces, rest_positions)),
            Arr(dm_inv, kern.mat22),
            Arr(area),
            mu,
            lam,
        ],
        [Out((x.shape[0], faces.shape[0]), s)],
    )
    return _unbatch(out, positions)


def dihedral_bending_energy(
    positions: torch.Tensor,
    faces: torch.Tensor,
    rest_positions: torch.Tensor,
    *,
    stiffness: float = 1.0,
) -> torch.Tensor:
    """Discrete-shell bending energy of each interior edge (Grinspun et al. 2003).

    ``E_e = k/2 · 3|ē|²/(Ā₁+Ā₂) · (θ_e − θ̄_e)²`` with ``θ`` the signed dihedral angle between the two
    faces at the edge (0 when flat) and barred quantities from the rest state (``θ̄ = 0`` for a 2-D
    rest). Rotation invariant. The edge order is :func:`bending_stencils`'s.

    Args:
        positions: ``[V, 3]`` or ``[B, V, 3]``, float32/float64.
        faces: ``[F, 3]`` consistently oriented, manifold (at most two faces per edge).
        rest_positions: ``[V, 3]`` or ``[V, 2]``.
        stiffness: bending stiffness ``k`` (N·m), ≥ 0.

    Returns:
        ``[S]`` or ``[B, S]`` energies of the ``S`` interior edges, differentiable w.r.t. ``positions``.
    """
    x = _check_common(positions, faces, rest_positions)
    stiffness = check_positive("stiffness", stiffness, allow_zero=True)

    def build():
        stencils = bending_stencils(faces)
        face_areas(faces, rest_positions)  # rejects degenerate rest faces
        angles, weights = dihedral_rest(stencils, rest_positions)
        return stencils.to(torch.int32).contiguous(), angles.contiguous(), weights.contiguous()

    stencils, angles, weights = rest_plan("cloth_dihedral", faces, rest_positions, build)
    kern = _kernels(x.dtype)
    (out,) = launch_autodiff(
        kern.dihedral,
        (x.shape[0], stencils.shape[0]),
        [Arr(x, kern.vec3), Arr(stencils), Arr(angles), Arr(weights), stiffness],
        [Out((x.shape[0], stencils.shape[0]), x.dtype)],
    )
    return _unbatch(out, positions)


class _Laplacian(torch.autograd.Function):
    """``y = L x`` per batch element with the symmetric rest cotangent Laplacian; the backward is ``L v``."""

    @staticmethod
    def forward(ctx, x, csr):
        ctx.csr = csr
        return _apply_laplacian(x.contiguous(), csr)

    @staticmethod
    @once_differentiable
    def backward(ctx, v_y):
        return _apply_laplacian(v_y.contiguous(), ctx.csr), None


def _apply_laplacian(x: torch.Tensor, csr: tuple) -> torch.Tensor:
    offsets, neighbours, weights, diag = csr
    kern = _kernels(x.dtype)
    out = fresh_empty(x)
    launch_tensors(kern.laplacian, x.shape[:2], [x, offsets, neighbours, weights, diag, out], x.device)
    return out


def cotangent_bending_energy(
    positions: torch.Tensor,
    faces: torch.Tensor,
    rest_positions: torch.Tensor,
    *,
    stiffness: float = 1.0,
) -> torch.Tensor:
    """Quadratic cotangent-Laplacian bending energy of the displacement from the rest shape, per vertex.

    ``E_i = k/2 · |(L u)_i|² / A_i`` with ``u = x − x̄``, ``L`` the cotangent Laplacian of the rest mesh
    (``(L u)_i = Σ_j ½(cot α_ij + cot β_ij)(u_j − u_i)``, libigl's ``cotmatrix``) and ``A_i`` its mixed
    Voronoi area (libigl's ``massmatrix`` with ``MASSMATRIX_TYPE_VORONOI``); the sum is
    ``k/2 · tr(Uᵀ L M⁻¹ L U)``. It measures how non-smooth the displacement field is, so it is zero for
    translations (not for rotations: apply it in the rest frame, e.g. to canonical cloth offsets; use
    :func:`dihedral_bending_energy` for posed garments). For a ``[V, 2]`` rest the displacement of
    ``x`` is taken from the pattern lifted to ``z = 0``.

    Args:
        positions: ``[V, 3]`` or ``[B, V, 3]``, float32/float64.
        faces: ``[F, 3]``.
        rest_positions: ``[V, 3]`` or ``[V, 2]``; every vertex must lie in a face (non-zero area).
        stiffness: ``k`` ≥ 0.

    Returns:
        ``[V]`` or ``[B, V]`` energies, differentiable w.r.t. ``positions``.
    """
    x = _check_common(positions, faces, rest_positions)
    stiffness = check_positive("stiffness", stiffness, allow_zero=True)

    def build():
        face_areas(faces, rest_positions)  # rejects degenerate rest faces
        areas = voronoi_areas(faces, rest_positions)
        if bool((areas <= 0).any()):
            raise ValueError(
                f"faces: {int((areas <= 0).sum())} vertices of rest_positions are in no face; "
                "the cotangent energy divides by each vertex's area"
            )
        csr = cotangent_laplacian_csr(faces, rest_positions)
        rest3 = rest_positions
        if rest3.shape[1] == 2:
            rest3 = torch.cat([rest3, torch.zeros_like(rest3[:, :1])], dim=1)
        rest_term = _apply_laplacian(rest3[None].contiguous(), csr)[0]
        return csr, rest_term, areas

    csr, rest_term, areas = rest_plan("cloth_cotangent", faces, rest_positions, build)
    residual = _Laplacian.apply(x, csr) - rest_term
    out = (0.5 * stiffness) * residual.square().sum(-1) / areas
    return _unbatch(out, positions)


def inertia_energy(
    positions: torch.Tensor,
    faces: torch.Tensor,
    rest_positions: torch.Tensor,
    *,
    dt: float,
    gravity: tuple[float, float, float] = (0.0, -9.81, 0.0),
    density: float = 1.0,
) -> torch.Tensor:
    """Inertia residual of a time window: ``m_i/(2h²) · |x[t+1] − 2x[t] + x[t−1] − h²g|²``.

    Zero exactly when the window follows free fall under ``gravity``; the implicit-Euler incremental
    potential of frame ``t+1``. Masses are lumped from the rest areas (:func:`lumped_masses`).

    Args:
        positions: ``[T, V, 3]`` or ``[B, T, V, 3]`` a window of ``T ≥ 3`` frames, float32/float64.
        faces: ``[F, 3]``.
        rest_positions: ``[V, 3]`` or ``[V, 2]``.
        dt: time between frames ``h`` in seconds, > 0.
        gravity: acceleration in m/s², the project's frame is y up.
        density: areal density in kg/m², > 0.

    Returns:
        ``[T−2, V]`` or ``[B, T−2, V]`` energies (J) for the interior frames ``t = 1 … T−2``,
        differentiable w.r.t. ``positions``.
    """
    shapes = check_mesh(faces, rest_positions)
    checks.tensor("positions", positions, checks.FLOATS)
    if positions.dim() == 3:
        shapes.check("positions", positions, ("T", "V", 3))
        x = positions.unsqueeze(0)
    else:
        shapes.check("positions", positions, ("B", "T", "V", 3))
        x = positions
    if shapes["T"] < 3:
        raise ValueError(f"positions: expected a window of at least 3 frames, got T={shapes['T']}")
    checks.same_dtype("positions", positions, rest_positions=rest_positions)
    checks.same_device("positions", positions, faces=faces, rest_positions=rest_positions)
    dt = check_positive("dt", dt)
    density = check_positive("density", density)
    if len(gravity) != 3:
        raise ValueError(f"gravity: expected 3 components, got {len(gravity)}")
    gravity = tuple(float(g) for g in gravity)
    masses = rest_plan("cloth_masses", faces, rest_positions, lambda: lumped_masses(faces, rest_positions))
    kern = _kernels(x.dtype)
    batch, frames, num_verts = x.shape[:3]
    (out,) = launch_autodiff(
        kern.inertia,
        (batch, frames - 2, num_verts),
        [Arr(x, kern.vec3), Arr(masses * density), dt, kern.vec3(*gravity)],
        [Out((batch, frames - 2, num_verts), x.dtype)],
    )
    return out[0] if positions.dim() == 3 else out


__all__ = [
    "cotangent_bending_energy",
    "dihedral_bending_energy",
    "inertia_energy",
    "stretch_energy",
]

"""Cloth energies against their torch references, finite differences, invariances and bad inputs."""

from __future__ import annotations

import math

import pytest
import torch
import trimesh

import monocloth_warp.kernels as K
import monocloth_warp.kernels.reference as R

ENERGIES = ["stretch_energy", "dihedral_bending_energy", "cotangent_bending_energy"]


def _sphere(subdivisions: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    m = trimesh.creation.icosphere(subdivisions=subdivisions)
    return torch.tensor(m.vertices, dtype=torch.float64), torch.tensor(m.faces, dtype=torch.int64)


def _grid(n: int = 4, gen: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """An open, slightly irregular ``n × n`` sheet in the xy plane (has boundary and obtuse triangles)."""
    ys, xs = torch.meshgrid(torch.arange(n, dtype=torch.float64), torch.arange(n, dtype=torch.float64), indexing="ij")
    verts = torch.stack([xs, ys, torch.zeros_like(xs)], -1).reshape(-1, 3) * 0.1
    if gen is not None:
        verts[:, :2] += 0.02 * torch.rand(verts.shape[0], 2, generator=gen, dtype=torch.float64)
    faces = []
    for r in range(n - 1):
        for c in range(n - 1):
            i = r * n + c
            faces += [[i, i + 1, i + n], [i + 1, i + n + 1, i + n]]
    return verts, torch.tensor(faces)


def _deformed(rest: torch.Tensor, gen: torch.Generator, batch: int = 2, scale: float = 0.05) -> torch.Tensor:
    return rest + scale * torch.randn(batch, *rest.shape, generator=gen, dtype=rest.dtype)


def _tol(dtype: torch.dtype) -> dict:
    return {"rtol": 1e-4, "atol": 1e-5} if dtype == torch.float32 else {"rtol": 1e-9, "atol": 1e-11}


@pytest.mark.parametrize("name", ENERGIES)
@pytest.mark.parametrize("mesh", ["sphere", "grid"])
def test_energy_forward_matches_reference(name, mesh, device, dtype, gen):
    rest, faces = _sphere() if mesh == "sphere" else _grid(4, gen)
    x = _deformed(rest, gen)
    out = getattr(K, name)(x.to(device, dtype), faces.to(device), rest.to(device, dtype))
    ref = getattr(R, name)(x, faces, rest)
    assert out.dtype == dtype and out.device.type == device.type
    torch.testing.assert_close(out.cpu().double(), ref, **_tol(dtype))
    unbatched = getattr(K, name)(x[0].to(device, dtype), faces.to(device), rest.to(device, dtype))
    torch.testing.assert_close(unbatched, out[0])


@pytest.mark.parametrize("name", ENERGIES)
def test_energy_backward_matches_reference(name, device, gen):
    rest, faces = _grid(4, gen)
    x = _deformed(rest, gen).requires_grad_(True)
    v = torch.randn(getattr(R, name)(x, faces, rest).shape, generator=gen, dtype=torch.float64)
    (g_ref,) = torch.autograd.grad((getattr(R, name)(x, faces, rest) * v).sum(), x)
    xd = x.detach().to(device).requires_grad_(True)
    out = getattr(K, name)(xd, faces.to(device), rest.to(device))
    (g,) = torch.autograd.grad((out * v.to(device)).sum(), xd)
    torch.testing.assert_close(g.cpu(), g_ref, rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize("name", ENERGIES)
def test_energy_gradcheck(name, device, gen):
    rest, faces = _sphere()
    x = _deformed(rest, gen, batch=1, scale=0.1).to(device).requires_grad_(True)
    fn = getattr(K, name)
    assert torch.autograd.gradcheck(lambda p: fn(p, faces.to(device), rest.to(device)), (x,))


@pytest.mark.parametrize("name", ENERGIES)
def test_energy_on_flat_pattern_rest(name, device, gen):
    rest3, faces = _grid(4, gen)
    pattern = rest3[:, :2].contiguous()
    x = _deformed(rest3, gen)
    out = getattr(K, name)(x.to(device), faces.to(device), pattern.to(device))
    torch.testing.assert_close(out.cpu(), getattr(R, name)(x, faces, pattern), rtol=1e-9, atol=1e-11)
    # A flat 2-D rest equals the same sheet embedded at z = 0.
    torch.testing.assert_close(out.cpu(), getattr(K, name)(x, faces, rest3), rtol=1e-9, atol=1e-11)


def _rigid(x: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
    q, _ = torch.linalg.qr(torch.randn(3, 3, generator=gen, dtype=torch.float64))
    q = q * torch.sign(torch.det(q))
    return x @ q.T + torch.randn(3, generator=gen, dtype=torch.float64)


@pytest.mark.parametrize("name", ["stretch_energy", "dihedral_bending_energy"])
def test_rotation_invariant_energies_vanish_at_rest(name, gen):
    rest, faces = _sphere(1)
    moved = _rigid(rest, gen)
    out = getattr(K, name)(moved, faces, rest)
    assert float(out.abs().max()) < 1e-10
    assert float(getattr(K, name)(_deformed(rest, gen)[0], faces, rest).sum()) > 1e-4


def test_cotangent_energy_is_translation_invariant_not_rotation_invariant(gen):
    rest, faces = _sphere(1)
    assert float(K.cotangent_bending_energy(rest + torch.tensor([0.3, -1.0, 2.0]), faces, rest).abs().max()) < 1e-10
    assert float(K.cotangent_bending_energy(_rigid(rest, gen), faces, rest).sum()) > 1e-3


def test_stretch_lame_parameters_scale_their_terms(gen):
    rest, faces = _grid(3, gen)
    x = _deformed(rest, gen)
    mu_only = K.stretch_energy(x, faces, rest, mu=1.0, lam=0.0)
    lam_only = K.stretch_energy(x, faces, rest, mu=0.0, lam=1.0)
    both = K.stretch_energy(x, faces, rest, mu=2.0, lam=3.0)
    torch.testing.assert_close(both, 2 * mu_only + 3 * lam_only)
    # Uniform stretch by s: G = (s²-1)/2 I, so E = A (2μ g² + 2λ g²) with g = (s²-1)/2.
    s = 1.1
    g = (s * s - 1) / 2
    area = 0.5 * torch.linalg.cross(rest[faces[:, 1]] - rest[faces[:, 0]], rest[faces[:, 2]] - rest[faces[:, 0]]).norm(
        dim=1
    )
    torch.testing.assert_close(K.stretch_energy(rest * s, faces, rest, mu=1.0, lam=1.0), area * 4 * g * g)


def test_dihedral_energy_of_a_folded_hinge():
    rest = torch.tensor([[0, 0, 0], [1, 0, 0], [0.5, 1, 0], [0.5, -1, 0]], dtype=torch.float64)
    faces = torch.tensor([[0, 1, 2], [1, 0, 3]])
    angle = 0.7
    folded = rest.clone()
    folded[3] = torch.tensor([0.5, -math.cos(angle), math.sin(angle)], dtype=torch.float64)
    weight = 3 * 1.0 / (0.5 + 0.5)
    out = K.dihedral_bending_energy(folded, faces, rest, stiffness=2.0)
    torch.testing.assert_close(out, torch.tensor([0.5 * 2.0 * weight * angle**2], dtype=torch.float64))


def test_inertia_matches_reference_and_vanishes_in_free_fall(device, dtype, gen):
    rest, faces = _grid(3, gen)
    dt = 1 / 30
    x = rest + 0.01 * torch.randn(2, 5, *rest.shape, generator=gen, dtype=torch.float64)
    kw = dict(dt=dt, gravity=(0.0, -9.81, 0.0), density=0.2)
    out = K.inertia_energy(x.to(device, dtype), faces.to(device), rest.to(device, dtype), **kw)
    assert out.shape == (2, 3, rest.shape[0])
    torch.testing.assert_close(out.cpu().double(), R.inertia_energy(x, faces, rest, **kw), **_tol(dtype))
    t = torch.arange(4, dtype=torch.float64)[:, None, None] * dt
    v0 = torch.tensor([0.3, 1.0, -0.2], dtype=torch.float64)
    fall = rest + v0 * t + 0.5 * torch.tensor([0.0, -9.81, 0.0], dtype=torch.float64) * t * t
    free = K.inertia_energy(fall.to(device, dtype), faces.to(device), rest.to(device, dtype), **kw)
    assert float(free.abs().max()) < (1e-6 if dtype == torch.float32 else 1e-18)


def test_inertia_gradcheck(device, gen):
    rest, faces = _grid(3, gen)
    x = (rest + 0.01 * torch.randn(1, 4, *rest.shape, generator=gen, dtype=torch.float64)).to(device)
    x.requires_grad_(True)
    assert torch.autograd.gradcheck(lambda p: K.inertia_energy(p, faces.to(device), rest.to(device), dt=0.05), (x,))


def _body(gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    m = trimesh.creation.icosphere(subdivisions=1, radius=0.9)
    verts = torch.tensor(m.vertices, dtype=torch.float64)
    return verts * (1 + 0.05 * torch.rand(verts.shape[0], 1, generator=gen, dtype=torch.float64)), torch.tensor(m.faces)


def test_signed_distance_and_collision_match_reference(device, dtype, gen):
    body, body_faces = _body(gen)
    directions = torch.nn.functional.normalize(torch.randn(2, 60, 3, generator=gen, dtype=torch.float64), dim=-1)
    cloth = directions * (0.6 + 0.6 * torch.rand(2, 60, 1, generator=gen, dtype=torch.float64))
    bodies = torch.stack([body, body * 1.05])
    args = (cloth.to(device, dtype), bodies.to(device, dtype), body_faces.to(device))
    d = K.body_signed_distance(*args)
    d_ref = R.body_signed_distance(cloth, bodies, body_faces)
    assert bool((d_ref < 0).any()) and bool((d_ref > 0).any())
    torch.testing.assert_close(d.cpu().double(), d_ref, **_tol(dtype))
    e = K.body_collision_energy(*args, margin=0.05, stiffness=3.0)
    torch.testing.assert_close(
        e.cpu().double(), R.body_collision_energy(cloth, bodies, body_faces, margin=0.05, stiffness=3.0), **_tol(dtype)
    )


def test_collision_cache_refits_to_new_body_positions(device, gen):
    body, body_faces = _body(gen)
    body_faces = body_faces.to(device)
    cloth = 1.2 * torch.nn.functional.normalize(torch.randn(40, 3, generator=gen, dtype=torch.float64), dim=-1)
    for scale in (1.0, 1.5, 0.7, 1.5):
        d = K.body_signed_distance(cloth.to(device), (body * scale).to(device), body_faces)
        torch.testing.assert_close(d.cpu(), R.body_signed_distance(cloth, body * scale, body_faces.cpu()))


def test_collision_cache_sees_in_place_changes_of_the_same_body(device, gen):
    """The BVHs skip the refit only for the same, unchanged body tensor: an in-place edit is seen."""
    body, body_faces = _body(gen)
    body_faces = body_faces.to(device)
    cloth = 1.2 * torch.nn.functional.normalize(torch.randn(40, 3, generator=gen, dtype=torch.float64), dim=-1)
    moving = body.to(device, copy=True)
    for scale in (1.0, 1.0, 1.6, 0.8):
        with torch.no_grad():
            moving.copy_(body.to(device) * scale)
        d = K.body_signed_distance(cloth.to(device), moving, body_faces)
        torch.testing.assert_close(d.cpu(), R.body_signed_distance(cloth, body * scale, body_faces.cpu()))


def test_collision_cache_never_writes_into_the_callers_body(device, gen):
    body, body_faces = _body(gen)
    body_faces = body_faces.to(device)
    cloth = torch.randn(10, 3, generator=gen).to(device)
    first = body.float().to(device)
    kept = first.clone()
    K.body_signed_distance(cloth, first, body_faces)
    K.body_signed_distance(cloth, 2.0 * first, body_faces)
    assert torch.equal(first, kept)


def test_collision_gradients(device, gen):
    body, body_faces = _body(gen)
    cloth = 0.95 * torch.nn.functional.normalize(torch.randn(1, 12, 3, generator=gen, dtype=torch.float64), dim=-1)
    x = cloth.to(device, copy=True).requires_grad_(True)
    b = body[None].to(device, copy=True).requires_grad_(True)
    assert torch.autograd.gradcheck(
        lambda p, q: K.body_collision_energy(p, q, body_faces.to(device), margin=0.1), (x, b)
    )
    xr, br = cloth.detach().clone().requires_grad_(True), body[None].detach().clone().requires_grad_(True)
    v = torch.rand(1, 12, generator=gen, dtype=torch.float64)
    (R.body_collision_energy(xr, br, body_faces, margin=0.1) * v).sum().backward()
    (K.body_collision_energy(x, b, body_faces.to(device), margin=0.1) * v.to(device)).sum().backward()
    torch.testing.assert_close(x.grad.cpu(), xr.grad)
    torch.testing.assert_close(b.grad.cpu(), br.grad)


def test_collision_shared_body_broadcasts(gen):
    body, body_faces = _body(gen)
    cloth = torch.randn(3, 10, 3, generator=gen, dtype=torch.float64)
    shared = K.body_signed_distance(cloth, body, body_faces)
    torch.testing.assert_close(shared, K.body_signed_distance(cloth, body.expand(3, -1, -1), body_faces))


def test_autodiff_launch_no_grad_noncontiguous_and_repeated_backward(gen):
    rest, faces = _grid(4, gen)
    x = _deformed(rest, gen)
    with torch.no_grad():
        plain = K.stretch_energy(x, faces, rest)
    strided = x.transpose(0, 1).contiguous().transpose(0, 1).requires_grad_(True)
    assert not strided.is_contiguous()
    out = K.stretch_energy(strided, faces, rest)
    torch.testing.assert_close(out.detach(), plain)
    loss = (out * torch.arange(out.shape[1], dtype=out.dtype)).sum()
    loss.backward(retain_graph=True)
    first = strided.grad.clone()
    loss.backward()
    torch.testing.assert_close(strided.grad, 2 * first)
    assert not bool(torch.equal(first, torch.zeros_like(first)))


def test_bending_stencils_and_masses_match_reference(gen):
    for rest, faces in (_sphere(1), _grid(5, gen)):
        assert torch.equal(K.bending_stencils(faces), R.bending_stencils(faces))
        torch.testing.assert_close(K.lumped_masses(faces, rest, 0.3), R.lumped_masses(faces, rest, 0.3))
        total = 0.3 * trimesh.Trimesh(rest.numpy(), faces.numpy(), process=False).area
        assert math.isclose(float(K.lumped_masses(faces, rest, 0.3).sum()), total, rel_tol=1e-9)


def test_empty_batch_and_boundary_only_mesh():
    rest = torch.tensor([[0, 0, 0], [1, 0, 0], [0, 1, 0]], dtype=torch.float64)
    faces = torch.tensor([[0, 1, 2]])
    assert K.dihedral_bending_energy(rest, faces, rest).shape == (0,)
    assert K.stretch_energy(torch.zeros(0, 3, 3, dtype=torch.float64), faces, rest).shape == (0, 1)


@pytest.mark.parametrize(
    ("call", "error", "match"),
    [
        (lambda x, f, r: K.stretch_energy(x[:, :2], f, r), ValueError, "positions"),
        (lambda x, f, r: K.stretch_energy(x.float(), f, r), TypeError, "rest_positions"),
        (lambda x, f, r: K.stretch_energy(x, f.float(), r), TypeError, "faces"),
        (lambda x, f, r: K.stretch_energy(x, f + 100, r), ValueError, "faces"),
        (lambda x, f, r: K.stretch_energy(x, f, r, mu=-1.0), ValueError, "mu"),
        (lambda x, f, r: K.dihedral_bending_energy(x, f, r, stiffness=float("nan")), ValueError, "stiffness"),
        (lambda x, f, r: K.inertia_energy(x[None].expand(2, -1, -1), f, r, dt=0.1), ValueError, "3 frames"),
        (lambda x, f, r: K.inertia_energy(x[None].expand(3, -1, -1), f, r, dt=0.0), ValueError, "dt"),
        (lambda x, f, r: K.body_collision_energy(x, r, f, margin=-0.1), ValueError, "margin"),
        (lambda x, f, r: K.body_collision_energy(x, r[:4], f), ValueError, "body_faces"),
        (lambda x, f, r: K.body_signed_distance(x, r[None].expand(2, -1, -1), f), ValueError, "body_verts"),
        (lambda x, f, r: K.stretch_energy(x.numpy(), f, r), TypeError, "positions"),
    ],
)
def test_bad_inputs_are_rejected(call, error, match, gen):
    rest, faces = _grid(3, gen)
    x = _deformed(rest, gen, batch=1)[0]
    with pytest.raises(error, match=match):
        call(x, faces, rest)


def test_degenerate_and_nonmanifold_meshes_are_rejected():
    rest = torch.tensor([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1]], dtype=torch.float64)
    with pytest.raises(ValueError, match="degenerate"):
        K.stretch_energy(rest, torch.tensor([[0, 1, 2]]), rest)
    fan = torch.tensor([[0, 1, 3], [1, 0, 4], [0, 1, 5]])
    with pytest.raises(ValueError, match="shared by 3 faces"):
        K.bending_stencils(fan)
    flipped = torch.tensor([[0, 1, 3], [0, 1, 4]])
    with pytest.raises(ValueError, match="orientations"):
        K.dihedral_bending_energy(rest, flipped, rest)
    isolated = torch.tensor([[0, 1, 3]])
    with pytest.raises(ValueError, match="in no face"):
        K.cotangent_bending_energy(rest, isolated, rest)

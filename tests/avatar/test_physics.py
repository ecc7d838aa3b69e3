"""The garment-physics objective: its collision penalty is the collision kernel's, its energies the cloth
kernels', and the compaction to the points in faces keeps the energies."""

from __future__ import annotations

import torch
import trimesh

from monocloth_warp.avatar.physics import GarmentPhysics, collision_penalty
from monocloth_warp.kernels import body_collision_energy, body_signed_distance, cotangent_bending_energy, stretch_energy


def _sphere(radius: float, subdivisions: int = 2) -> tuple[torch.Tensor, torch.Tensor]:
    mesh = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return torch.tensor(mesh.vertices, dtype=torch.float64), torch.tensor(mesh.faces, dtype=torch.int64)


def test_collision_penalty_is_the_kernels_penalty():
    body_verts, body_faces = _sphere(0.3)
    gen = torch.Generator().manual_seed(0)
    points = torch.nn.functional.normalize(torch.randn(200, 3, generator=gen, dtype=torch.float64), dim=-1)
    points = points * (0.3 + 0.02 * (torch.rand(200, 1, generator=gen, dtype=torch.float64) - 0.5))
    distance = body_signed_distance(points, body_verts, body_faces)
    kernel = body_collision_energy(points, body_verts, body_faces, margin=0.004).sum()
    torch.testing.assert_close(collision_penalty(distance, 0.004), kernel)
    assert float(collision_penalty(distance, -1.0)) == 0.0  # nothing is a metre inside
    allowed = torch.full_like(distance, 0.004)
    assert torch.equal(collision_penalty(distance, allowed), collision_penalty(distance, 0.004))


def test_energies_are_the_cloth_kernels_and_the_edge_scale_their_mean_edge():
    rest, faces = _sphere(0.5, subdivisions=1)
    physics = GarmentPhysics(faces, rest)
    moved = rest * torch.tensor([1.1, 0.95, 1.0], dtype=torch.float64)
    assert torch.equal(physics.stretch(moved), stretch_energy(moved, faces, rest).sum())
    assert torch.equal(physics.bending(moved), cotangent_bending_energy(moved, faces, rest).sum())
    edges = torch.cat([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    mean_edge = (rest[edges[:, 0]] - rest[edges[:, 1]]).norm(dim=-1).mean()
    torch.testing.assert_close(physics.inverse_square_edge, 1.0 / mean_edge.square())


def test_in_faces_drops_loose_points_and_keeps_the_energy():
    rest, faces = _sphere(0.5, subdivisions=1)
    loose = torch.tensor([[2.0, 0.0, 0.0], [0.0, 2.0, 0.0]], dtype=torch.float64)
    physics = GarmentPhysics(faces + 1, torch.cat([loose[:1], rest, loose[1:]]))  # loose points at 0 and V + 1
    points, inner = physics.in_faces()
    assert torch.equal(points, torch.arange(1, rest.shape[0] + 1))
    assert torch.equal(inner.faces, faces) and torch.equal(inner.rest, rest)
    moved = rest * 1.05
    torch.testing.assert_close(inner.bending(moved), cotangent_bending_energy(moved, faces, rest).sum())

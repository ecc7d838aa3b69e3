"""Chamfer distance against brute force and known offsets; points inside closed meshes."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import trimesh

from monocloth_warp.metrics import chamfer_distance, inside_fraction, nearest_distances, points_inside


def test_chamfer_matches_brute_force(gen):
    a = torch.rand(50, 3, generator=gen, dtype=torch.float64)
    b = torch.rand(70, 3, generator=gen, dtype=torch.float64) + 0.2
    d = torch.cdist(a, b)
    expected = 0.5 * (d.min(1).values.mean() + d.min(0).values.mean())
    assert math.isclose(chamfer_distance(a, b), float(expected), rel_tol=1e-12)
    assert math.isclose(chamfer_distance(b.numpy(), a.numpy()), float(expected), rel_tol=1e-12)  # symmetric
    assert np.allclose(nearest_distances(a, b), d.min(1).values.numpy())
    assert chamfer_distance(a, a) == 0.0


def test_chamfer_of_shifted_surfaces():
    # Two parallel planar grids 0.03 apart: every nearest distance is the spacing between the planes.
    u = torch.linspace(0, 1, 21, dtype=torch.float64)
    grid = torch.stack(torch.meshgrid(u, u, indexing="ij"), -1).reshape(-1, 2)
    a = torch.cat([grid, torch.zeros(len(grid), 1, dtype=torch.float64)], 1)
    shift = torch.tensor([0.0, 0.0, 0.03], dtype=torch.float64)
    assert math.isclose(chamfer_distance(a, a + shift), 0.03, rel_tol=1e-9)
    with pytest.raises(ValueError, match=r"a: expected \[N, 3\] points"):
        chamfer_distance(a[:, :2], a)
    with pytest.raises(ValueError, match="b: expected at least one point"):
        chamfer_distance(a, a[:0])
    with pytest.raises(ValueError, match="b: expected finite"):
        chamfer_distance(a, a * float("nan"))


def _sphere(device, radius=1.0):
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=radius)
    return torch.tensor(mesh.vertices, device=device), torch.tensor(mesh.faces, device=device)


def test_points_inside_sphere(device, dtype, gen):
    verts, faces = _sphere(device)
    points = (2.4 * torch.rand(2000, 3, generator=gen, dtype=dtype) - 1.2).to(device)
    inside = points_inside(points, verts, faces)
    assert inside.dtype == torch.bool and inside.shape == (2000,) and inside.device == device
    r = points.norm(dim=1)
    clear = (r - 1).abs() > 0.02  # the icosphere's facets lie within 1.3 % inside the unit sphere
    assert torch.equal(inside[clear], (r < 1)[clear])
    expected = float((r < 1).double().mean())
    assert abs(inside_fraction(points, verts, faces) - expected) < 0.01


def test_inside_nested_and_open_meshes(device):
    box = trimesh.creation.box(extents=(2.0, 2.0, 2.0))
    verts = torch.tensor(box.vertices, dtype=torch.float32, device=device)
    faces = torch.tensor(box.faces, dtype=torch.int32, device=device)
    points = torch.tensor([[0.0, 0.0, 0.0], [0.9, -0.9, 0.5], [1.1, 0.0, 0.0], [0.0, 3.0, 0.0]], device=device)
    assert points_inside(points, verts, faces).tolist() == [True, True, False, False]
    assert inside_fraction(points, verts, faces) == 0.5
    # One face missing (a hole, like a body's mouth opening): points near the centre stay inside.
    holed = faces[1:]
    assert points_inside(points[:1], verts, holed).tolist() == [True]
    flipped = faces[:, [0, 2, 1]]  # inward-facing winding reverses the sign: documented, not hidden
    assert points_inside(points, verts, flipped).tolist() == [False, False, False, False]
    assert math.isnan(inside_fraction(points[:0], verts, faces))


def test_inside_bad_inputs(device):
    verts, faces = _sphere(device)
    p = torch.zeros(3, 3, device=device)
    with pytest.raises(ValueError, match=r"faces: expected indices in \[0, 642\)"):
        points_inside(p, verts, faces + 1)
    with pytest.raises(TypeError, match="faces: expected dtype int32 or int64"):
        points_inside(p, verts, faces.float())
    with pytest.raises(ValueError, match="points: expected a 2-D tensor"):
        points_inside(p[0], verts, faces)
    with pytest.raises(ValueError, match="faces: expected at least one triangle"):
        points_inside(p, verts, faces[:0])

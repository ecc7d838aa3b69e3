"""libigl smoothness report, and the Warp cotangent energy against it on random meshes."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from monocloth_warp.cloth import cloth_smoothness_report
from monocloth_warp.kernels import cotangent_bending_energy


def _random_meshes(gen: torch.Generator):
    """Closed and open meshes with irregular (including obtuse) triangles."""
    rng = np.random.default_rng(int(torch.randint(0, 2**31, (1,), generator=gen)))
    hull = trimesh.convex.convex_hull(rng.normal(size=(40, 3)))
    yield np.asarray(hull.vertices, dtype=np.float64), np.asarray(hull.faces, dtype=np.int64)
    n = 6
    ys, xs = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    grid = np.stack([xs, ys, np.zeros_like(xs)], -1).reshape(-1, 3).astype(np.float64) * 0.05
    grid[:, :2] += rng.uniform(-0.015, 0.015, size=(n * n, 2))
    grid[:, 2] = 0.02 * np.sin(7 * grid[:, 0]) * np.cos(5 * grid[:, 1])
    faces = [[r * n + c, r * n + c + 1, (r + 1) * n + c] for r in range(n - 1) for c in range(n - 1)]
    faces += [[r * n + c + 1, (r + 1) * n + c + 1, (r + 1) * n + c] for r in range(n - 1) for c in range(n - 1)]
    yield grid, np.asarray(faces, dtype=np.int64)


def test_warp_cotangent_energy_equals_libigl(gen, device):
    for rest, faces in _random_meshes(gen):
        frames = rest + 0.02 * torch.randn(3, *rest.shape, generator=gen, dtype=torch.float64).numpy()
        report = cloth_smoothness_report(frames, faces, rest_verts=rest)
        warp = cotangent_bending_energy(
            torch.tensor(frames, device=device), torch.tensor(faces, device=device), torch.tensor(rest, device=device)
        ).sum(-1)
        np.testing.assert_allclose(warp.cpu().numpy(), report.bending, rtol=1e-9)
        assert report.bending.shape == (3,) and np.all(report.bending > 0)


def test_report_without_rest_measures_the_surface_itself():
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.5)
    report = cloth_smoothness_report(sphere.vertices, sphere.faces)
    # The Dirichlet energy of the embedding is the area; the Laplacian energy approaches 2∫H² = 8π.
    np.testing.assert_allclose(report.dirichlet, [sphere.area], rtol=1e-9)
    np.testing.assert_allclose(report.area, [sphere.area], rtol=1e-9)
    np.testing.assert_allclose(report.bending, [8 * np.pi], rtol=0.05)
    assert not report.relative_to_rest
    assert "bending" in report.table() and len(report.as_dict()["bending"]) == 1


def test_report_of_offsets_is_zero_for_a_translation():
    sphere = trimesh.creation.icosphere(subdivisions=1)
    moved = sphere.vertices + np.array([0.1, 0.2, -0.3])
    report = cloth_smoothness_report(torch.tensor(moved), torch.tensor(sphere.faces), torch.tensor(sphere.vertices))
    np.testing.assert_allclose(report.dirichlet, [0.0], atol=1e-12)
    np.testing.assert_allclose(report.bending, [0.0], atol=1e-12)


@pytest.mark.parametrize(
    ("verts", "faces", "rest", "match"),
    [
        (np.zeros((4, 2)), np.array([[0, 1, 2]]), None, "verts"),
        (np.zeros((4, 3)), np.array([[0, 1, 7]]), None, "faces"),
        (np.zeros((4, 3)), np.array([[0, 1, 2]]), np.zeros((5, 3)), "rest_verts"),
        (np.full((4, 3), np.nan), np.array([[0, 1, 2]]), None, "finite"),
    ],
)
def test_report_rejects_bad_inputs(verts, faces, rest, match):
    with pytest.raises(ValueError, match=match):
        cloth_smoothness_report(verts, faces, rest)

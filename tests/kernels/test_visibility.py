"""Ray visibility against its brute-force float64 reference, edges and vertices, the BVH cache, bad inputs."""

from __future__ import annotations

import math

import pytest
import torch
import trimesh

import monocloth_warp.kernels as K
import monocloth_warp.kernels.reference as R


def _sphere() -> tuple[torch.Tensor, torch.Tensor]:
    m = trimesh.creation.icosphere(subdivisions=2)
    return torch.tensor(m.vertices, dtype=torch.float64), torch.tensor(m.faces, dtype=torch.int64)


def _square() -> tuple[torch.Tensor, torch.Tensor]:
    """The unit square at z = 1 as two triangles sharing the diagonal from (0, 0) to (1, 1)."""
    verts = torch.tensor([[0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], dtype=torch.float64)
    return verts, torch.tensor([[0, 1, 2], [0, 2, 3]])


UP = torch.tensor([[0.0, 0.0, 1.0]], dtype=torch.float64)


def test_forward_matches_reference(device, dtype, gen):
    verts, faces = _sphere()
    origins = 1.6 * torch.randn(300, 3, generator=gen, dtype=torch.float64)
    rays = K.cone_directions(torch.tensor([0.3, 1.0, 0.2], dtype=torch.float64), 8.0, 5)
    for max_distance in (math.inf, 0.7):
        want = R.ray_visibility(origins, rays, verts, faces, max_distance=max_distance)
        got = K.ray_visibility(
            origins.to(device, dtype), rays.to(device, dtype), verts.to(device, dtype), faces.to(device),
            max_distance=max_distance,
        )  # fmt: skip
        assert got.dtype == dtype and got.device.type == device.type and not got.requires_grad
        # one ray moves the fraction by 1/len(rays); float64 differs only by the order in which CUDA's
        # threads add up the lit rays (a few ulp)
        torch.testing.assert_close(got.cpu().double(), want, rtol=0, atol=1e-7 if dtype == torch.float32 else 1e-12)
        assert 0.1 < float(want.mean()) < 0.95  # both shadowed and lit rays


def test_rays_through_a_shared_edge_or_vertex_hit(device):
    verts, faces = _square()
    # on the shared diagonal (twice), at two corners, on the rim
    points = [[0.5, 0.5, 0.0], [0.3, 0.3, 0.0], [0.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.5, 0.0, 0.0]]
    origins = torch.tensor(points, dtype=torch.float64)
    got = K.ray_visibility(origins.to(device), UP.to(device), verts.to(device), faces.to(device))
    assert got.tolist() == [0.0] * 5
    assert R.ray_visibility(origins, UP, verts, faces).tolist() == [0.0] * 5


def test_rays_that_graze_or_miss_the_rim_escape(device):
    verts, faces = _square()
    origins = torch.tensor([[1.0001, 0.5, 0.0], [0.5, -0.0001, 0.0], [0.5, 0.5, 1.0001]], dtype=torch.float64)
    along = torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]], dtype=torch.float64)
    for o, d in zip(origins, along, strict=True):
        args = (o[None], d[None], verts, faces)
        assert K.ray_visibility(*(a.to(device) for a in args)).item() == 1.0
        assert R.ray_visibility(*args).item() == 1.0
    # a ray in the square's plane, across it: parallel to both triangles, it hits neither
    in_plane = K.ray_visibility(*(a.to(device) for a in (torch.tensor([[-1.0, 0.5, 1.0]]).double(),
                                torch.tensor([[1.0, 0.0, 0.0]]).double(), verts, faces)))  # fmt: skip
    assert in_plane.item() == 1.0


def test_a_point_under_an_occluder_is_in_shadow_beside_it_lit(device, dtype):
    verts, faces = _square()
    origins = torch.tensor([[0.5, 0.5, 0.0], [2.0, 0.5, 0.0], [0.5, 0.5, 1.5]], dtype=dtype)
    rays = K.cone_directions(UP[0].to(dtype), 2.0, 4)
    got = K.ray_visibility(origins.to(device), rays.to(device), verts.to(device, dtype), faces.to(device))
    assert got.tolist() == [0.0, 1.0, 1.0]  # under the square, beside it, above it
    near = K.ray_visibility(
        origins[:1].to(device), rays.to(device), verts.to(device, dtype), faces.to(device), max_distance=0.5
    )
    assert near.item() == 1.0  # the square is 1 m away: beyond max_distance it does not occlude


def test_partial_visibility_at_a_shadow_edge(device):
    verts, faces = _square()
    rays = K.cone_directions(UP[0], 20.0, 16)
    origin = torch.tensor([[0.99, 0.5, 0.0]], dtype=torch.float64)  # just inside the rim
    got = K.ray_visibility(origin.to(device), rays.to(device), verts.to(device), faces.to(device))
    assert 0.0 < got.item() < 1.0
    assert got.item() == R.ray_visibility(origin, rays, verts, faces).item()


def test_empty_inputs(device):
    verts, faces = _square()
    none = torch.zeros(0, 3, dtype=torch.int64, device=device)
    origins = torch.zeros(4, 3, dtype=torch.float64, device=device)
    assert K.ray_visibility(origins, UP.to(device), verts.to(device), none).tolist() == [1.0] * 4
    empty = K.ray_visibility(origins[:0], UP.to(device), verts.to(device), faces.to(device))
    assert empty.shape == (0,) and empty.dtype == torch.float64
    assert K.ray_visibility(origins, UP.to(device), verts[:0].to(device), none).tolist() == [1.0] * 4


def test_cache_follows_moved_and_changed_vertices(device):
    verts, faces = _square()
    verts, faces = verts.to(device), faces.to(device)
    origin, up = torch.tensor([[0.5, 0.5, 0.0]], dtype=torch.float64, device=device), UP.to(device)
    assert K.ray_visibility(origin, up, verts, faces).item() == 0.0
    assert K.ray_visibility(origin, up, verts + torch.tensor([5.0, 0, 0], device=device), faces).item() == 1.0
    assert K.ray_visibility(origin, up, verts, faces).item() == 0.0
    verts[:, 2] -= 2.0  # in place: the square now lies below the point
    assert K.ray_visibility(origin, up, verts, faces).item() == 1.0


def test_a_refit_tree_answers_as_a_fresh_one_while_the_mesh_deforms(device, gen):
    # The BVH is built at the first positions and refit after (the same wp.Mesh objects); the answers of
    # every later, far-moved pose equal the brute-force reference and a tree built fresh for that pose.
    from monocloth_warp.kernels._meshes import cached_meshes

    verts, faces = _sphere()
    verts, faces = verts.to(device, torch.float32), faces.to(device)
    origins = (1.6 * torch.randn(400, 3, generator=gen, dtype=torch.float64)).to(device, torch.float32)
    rays = K.cone_directions(torch.tensor([0.3, 1.0, 0.2]), 8.0, 4).to(device)
    meshes = None
    for step in range(5):
        wave = 0.6 * step * torch.sin(3.0 * verts[:, 1:2] + step)
        posed = verts * torch.tensor([1.0 + 0.5 * step, 1.0, 1.0 / (1 + step)], device=device) + wave
        got = K.ray_visibility(origins, rays, posed, faces)
        cache = cached_meshes(faces, posed.unsqueeze(0), posed, winding_number=False, refit=True)
        if meshes is None:
            meshes = [m.id for m in cache.meshes]
        assert [m.id for m in cache.meshes] == meshes  # refit in place, not rebuilt
        want = R.ray_visibility(origins.double().cpu(), rays.double().cpu(), posed.double().cpu(), faces.cpu())
        torch.testing.assert_close(got.cpu().double(), want, rtol=0, atol=1e-7)
        fresh = K.ray_visibility(origins, rays, posed.clone(), faces.clone())  # another faces tensor: a new tree
        assert torch.equal(got, fresh)
        assert 0.05 < float(want.mean()) < 0.95


def test_cone_directions():
    d = torch.tensor([0.2, 0.3, 1.0], dtype=torch.float64)
    rays = K.cone_directions(d, 5.0, 12)
    assert rays.shape == (12, 3)
    torch.testing.assert_close(rays.norm(dim=1), torch.ones(12, dtype=torch.float64))
    unit = d / d.norm()
    torch.testing.assert_close(rays[0], unit)
    angles = torch.rad2deg(torch.acos((rays @ unit).clamp(max=1.0)))
    assert float(angles.max()) == pytest.approx(5.0, abs=1e-9) and float(angles.min()) < 1e-6
    torch.testing.assert_close(K.cone_directions(d, 5.0, 1), unit[None])
    torch.testing.assert_close(K.cone_directions(d, 0.0, 3), unit.expand(3, 3))
    assert torch.equal(K.cone_directions(d, 5.0, 12), rays)  # the same rays every call
    z = K.cone_directions(torch.tensor([0.0, 0.0, 2.0]), 5.0, 6)  # along the helper axis's neighbour
    assert bool(torch.isfinite(z).all())
    with pytest.raises(ValueError, match="count"):
        K.cone_directions(d, 5.0, 0)
    with pytest.raises(ValueError, match="half_angle_deg"):
        K.cone_directions(d, 90.0, 4)


@pytest.mark.parametrize(
    ("change", "error", "match"),
    [
        ({"origins": torch.zeros(2, 2, dtype=torch.float64)}, ValueError, "origins"),
        ({"origins": torch.zeros(2, 3, dtype=torch.float32)}, TypeError, "directions"),
        ({"origins": torch.zeros(2, 3, dtype=torch.int64)}, TypeError, "origins"),
        ({"directions": torch.zeros(0, 3, dtype=torch.float64)}, ValueError, "at least one direction"),
        ({"directions": torch.zeros(1, 3, dtype=torch.float64)}, ValueError, "non-zero"),
        ({"faces": torch.tensor([[0, 1, 7]])}, ValueError, "faces"),
        ({"faces": torch.tensor([[0.0, 1.0, 2.0]])}, TypeError, "faces"),
        ({"verts": torch.full((4, 3), math.nan, dtype=torch.float64)}, ValueError, "verts"),
        ({"origins": torch.tensor([[math.inf, 0.0, 0.0]], dtype=torch.float64)}, ValueError, "origins"),
        ({"max_distance": 0.0}, ValueError, "max_distance"),
        ({"verts": "square"}, TypeError, "verts"),
    ],
)
def test_bad_inputs_are_rejected(change, error, match):
    verts, faces = _square()
    args = {"origins": torch.zeros(2, 3, dtype=torch.float64), "directions": UP, "verts": verts, "faces": faces}
    args.update(change)
    with pytest.raises(error, match=match):
        K.ray_visibility(**args)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a second device")
def test_mixed_devices_are_rejected():
    verts, faces = _square()
    with pytest.raises(ValueError, match="verts"):
        K.ray_visibility(torch.zeros(1, 3, dtype=torch.float64), UP, verts.cuda(), faces)

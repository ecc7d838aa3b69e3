"""The independent ray caster against analytic scenes: coverage, depth, normals, textures, shading."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from monocloth_warp.data import intrinsics_from_fov, look_at
from monocloth_warp.kernels.raycast import RayCaster, RenderMesh, Shading

S = 48
QUAD_FACES = torch.tensor([[0, 1, 2], [0, 2, 3]])
QUAD_UVS = torch.tensor([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
FLAT = Shading(ambient=1.0, light=0.0, shadow_samples=0)


def quad(half: float = 1.0, z: float = 0.0, offset=(0.0, 0.0)) -> torch.Tensor:
    """[4, 3] a square in the plane z, facing +z (counter-clockwise seen from +z)."""
    x0, y0 = offset
    return torch.tensor(
        [[x0 - half, y0 - half, z], [x0 + half, y0 - half, z], [x0 + half, y0 + half, z], [x0 - half, y0 + half, z]]
    )


def camera(eye=(0.0, 0.0, 3.0), target=(0.0, 0.0, 0.0)):
    return intrinsics_from_fov(45.0, S, S), look_at(eye, target)


def _pixel_world(K, viewmat, depth_plane):
    """World (x, y) where each pixel-centre ray of a camera on +z meets the plane z = 0."""
    v, u = np.mgrid[0:S, 0:S] + 0.5
    xc = (u - K[0, 2].item()) / K[0, 0].item()
    yc = (v - K[1, 2].item()) / K[1, 1].item()
    return xc * depth_plane, -yc * depth_plane


def test_coverage_depth_normals(device):
    K, vm = camera()
    caster = RayCaster([RenderMesh(QUAD_FACES, label=3)], device)
    caster.set_vertices([quad(0.77)])
    out = caster.render(K, vm, S, S, FLAT)
    x, y = _pixel_world(K, vm, 3.0)
    inside = (np.abs(x) < 0.77) & (np.abs(y) < 0.77)
    edge = (np.abs(np.abs(x) - 0.77) < 0.02) | (np.abs(np.abs(y) - 0.77) < 0.02)
    mask = out.mask.cpu().numpy()
    assert (mask == inside)[~edge].all() and inside.sum() > 100
    assert out.labels.dtype == torch.uint8 and set(out.labels.unique().tolist()) == {0, 3}
    hit = out.mask
    assert torch.allclose(out.depth[hit], torch.tensor(3.0, device=device), atol=1e-5)
    assert (out.depth[~hit] == 0).all() and (out.normals[~hit] == 0).all()
    assert torch.allclose(out.normals[hit], torch.tensor([0.0, 0.0, -1.0], device=device), atol=1e-5)
    assert set(out.face[hit].unique().tolist()) == {0, 1} and (out.mesh[hit] == 0).all()
    assert (out.face[~hit] == -1).all() and (out.mesh[~hit] == -1).all()
    background = torch.tensor(FLAT.background, device=device)
    assert torch.allclose(out.rgb[~hit], background, atol=1e-5)


def test_back_faces_face_the_camera_and_refit(device):
    K, vm = camera()
    caster = RayCaster([RenderMesh(QUAD_FACES.flip(1), label=1)], device)  # seen from behind
    caster.set_vertices([quad(0.5)])
    out = caster.render(K, vm, S, S, FLAT)
    assert torch.allclose(out.normals[out.mask], torch.tensor([0.0, 0.0, -1.0], device=device), atol=1e-5)
    caster.set_vertices([quad(0.5, z=-1.0)])
    out = caster.render(K, vm, S, S, FLAT)
    assert torch.allclose(out.depth[out.mask], torch.tensor(4.0, device=device), atol=1e-5)


def test_texture_bilinear_and_vertex_colors(device):
    texture = torch.tensor([[[1.0, 0, 0], [0, 1.0, 0]], [[0, 0, 1.0], [1.0, 1.0, 1.0]]])  # row 0 is v = 1 (top)
    colors = torch.tensor([[0.5, 0.5, 0.5]] * 4)
    K, vm = camera()
    caster = RayCaster([RenderMesh(QUAD_FACES, 2, texture=texture, uvs=QUAD_UVS, vertex_colors=colors)], device)
    caster.set_vertices([quad(1.0)])
    out = caster.render(K, vm, S, S, FLAT)
    x, y = _pixel_world(K, vm, 3.0)
    expected_srgb = {(-0.5, 0.5): (1, 0, 0), (0.5, 0.5): (0, 1, 0), (-0.5, -0.5): (0, 0, 1), (0.5, -0.5): (1, 1, 1)}
    for (cx, cy), rgb in expected_srgb.items():
        r, c = np.unravel_index(np.argmin((x - cx) ** 2 + (y - cy) ** 2), x.shape)
        u, v = (x[r, c] + 1) / 2, (y[r, c] + 1) / 2  # bilinear weights at this pixel, from the texel centres
        tx, ty = np.clip(u * 2 - 0.5, 0, 1), np.clip((1 - v) * 2 - 0.5, 0, 1)
        lin = texture.numpy() ** 2.2
        want = (1 - ty) * ((1 - tx) * lin[0, 0] + tx * lin[0, 1]) + ty * ((1 - tx) * lin[1, 0] + tx * lin[1, 1])
        want = (want * 0.5**2.2) ** (1 / 2.2)
        assert np.allclose(out.rgb[r, c].cpu().numpy(), want, atol=2e-3), (cx, cy, rgb)


def test_lambert_and_soft_shadows(device):
    ground = torch.tensor([[-2.0, 0, 2.0], [2.0, 0, 2.0], [2.0, 0, -2.0], [-2.0, 0, -2.0]])  # faces +y
    blocker = torch.tensor([[-0.3, 0.5, 0.3], [0.3, 0.5, 0.3], [0.3, 0.5, -0.3], [-0.3, 0.5, -0.3]])
    meshes = [RenderMesh(QUAD_FACES, 1, vertex_colors=torch.full((4, 3), 0.8)), RenderMesh(QUAD_FACES, 2)]
    caster = RayCaster(meshes, device)
    caster.set_vertices([ground, blocker])
    K, vm = intrinsics_from_fov(60.0, S, S), look_at((0.0, 3.0, 3.0), (0.0, 0.0, 0.0))
    light = Shading(light_dir=(0.0, 1.0, 0.0), light=0.7, ambient=0.3, shadow_samples=8, light_radius_deg=2.0)
    out = caster.render(K, vm, S, S, light)

    def pixel(p):
        q = vm[:3, :3] @ torch.tensor(p, dtype=torch.float64) + vm[:3, 3]
        uv = K @ (q / q[2])
        return int(uv[1]), int(uv[0])

    shadowed, lit = pixel((0.0, 0.0, 0.0)), pixel((1.2, 0.0, 0.0))
    assert out.labels[shadowed] == 1 and out.labels[lit] == 1
    albedo = 0.8**2.2
    assert np.isclose(out.rgb[shadowed].mean().item(), (albedo * 0.3) ** (1 / 2.2), atol=2e-3)
    assert np.isclose(out.rgb[lit].mean().item(), (albedo * 1.0) ** (1 / 2.2), atol=2e-3)
    no_shadow = caster.render(K, vm, S, S, Shading(light_dir=(0.0, 1.0, 0.0), light=0.7, ambient=0.3, shadow_samples=0))
    assert np.isclose(no_shadow.rgb[shadowed].mean().item(), (albedo * 1.0) ** (1 / 2.2), atol=2e-3)


def test_occlusion_labels_and_supersampling(device):
    K, vm = camera()
    caster = RayCaster([RenderMesh(QUAD_FACES, 1), RenderMesh(QUAD_FACES, 4)], device)
    caster.set_vertices([quad(1.0), quad(0.4, z=0.5, offset=(0.3, 0.0))])
    one = caster.render(K, vm, S, S, FLAT)
    front = one.mesh == 1
    assert front.any() and (one.labels[front] == 4).all()
    assert torch.allclose(one.depth[front], torch.tensor(2.5, device=device))
    assert ((one.mesh == 0) == (one.labels == 1)).all()
    many = caster.render(K, vm, S, S, Shading(ambient=1.0, light=0.0, shadow_samples=0, supersample=3))
    for name in ("mask", "labels", "depth", "normals", "mesh", "face"):
        assert torch.equal(getattr(one, name), getattr(many, name)), name
    assert torch.allclose(one.rgb[front], many.rgb[front], atol=1e-4)


def test_label_texture_labels_each_texel_region(device):
    """A 2×2 label texture on a quad, and a second mesh without one: nearest texel per pixel, the
    mesh's own label elsewhere; the mask is the same as without a label texture."""
    label_texture = torch.tensor([[2, 3], [4, 6]], dtype=torch.uint8)  # row 0 is v = 1 (top)
    K, vm = camera()
    meshes = [
        RenderMesh(QUAD_FACES, 1, uvs=QUAD_UVS, label_texture=label_texture),
        RenderMesh(QUAD_FACES, 5),
    ]
    caster = RayCaster(meshes, device)
    caster.set_vertices([quad(0.8, offset=(-0.5, 0.0)), quad(0.3, z=0.5, offset=(0.7, 0.0))])
    out = caster.render(K, vm, S, S, FLAT)
    plain = RayCaster([RenderMesh(QUAD_FACES, 1), RenderMesh(QUAD_FACES, 5)], device)
    plain.set_vertices([quad(0.8, offset=(-0.5, 0.0)), quad(0.3, z=0.5, offset=(0.7, 0.0))])
    assert torch.equal(out.mask, plain.render(K, vm, S, S, FLAT).mask)
    assert (out.labels[out.mesh == 1] == 5).all()
    x, y = _pixel_world(K, vm, 3.0)
    labels, textured = out.labels.cpu().numpy(), (out.mesh == 0).cpu().numpy()
    margin = 0.04  # pixels whose centre is within this of a texel border may take either texel
    expected = {(True, True): 2, (False, True): 3, (True, False): 4, (False, False): 6}  # (left, top)
    for (left, top), value in expected.items():
        region = textured & ((x < -0.5 - margin) if left else (x > -0.5 + margin))
        region &= (y > margin) if top else (y < -margin)
        assert region.sum() > 20 and (labels[region] == value).all(), (left, top)


def test_deterministic(device):
    K, vm = camera()
    caster = RayCaster([RenderMesh(QUAD_FACES, 1)], device)
    caster.set_vertices([quad(0.6)])
    shading = Shading(shadow_samples=4, supersample=2, seed=7)
    assert torch.equal(caster.render(K, vm, S, S, shading).rgb, caster.render(K, vm, S, S, shading).rgb)


def test_bad_inputs():
    with pytest.raises(ValueError, match="at least one"):
        RayCaster([])
    with pytest.raises(ValueError, match=r"meshes\[0\]: a texture must be"):
        RayCaster([RenderMesh(QUAD_FACES, 1, texture=torch.zeros(2, 2, 3))])
    with pytest.raises(ValueError, match=r"meshes\[0\]: a label texture must be \[Hl, Wl\] integers"):
        RayCaster([RenderMesh(QUAD_FACES, 1, label_texture=torch.ones(2, 2, dtype=torch.uint8))])
    with pytest.raises(ValueError, match=r"meshes\[0\]: a label texture must be"):
        RayCaster([RenderMesh(QUAD_FACES, 1, uvs=QUAD_UVS, label_texture=torch.ones(2, 2))])  # floats
    with pytest.raises(ValueError, match=r"label_texture: expected labels in \[0, 255\]"):
        RayCaster([RenderMesh(QUAD_FACES, 1, uvs=QUAD_UVS, label_texture=torch.full((2, 2), 300))])
    caster = RayCaster([RenderMesh(QUAD_FACES, 1)])
    with pytest.raises(RuntimeError, match="set_vertices first"):
        caster.render(*camera(), S, S)
    with pytest.raises(ValueError, match=r"verts\[0\]: expected \[4, 3\]"):
        caster.set_vertices([torch.zeros(5, 3)])
    with pytest.raises(ValueError, match="NaN"):
        caster.set_vertices([torch.full((4, 3), float("nan"))])


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_matches_cpu():
    texture = torch.rand(8, 8, 3, generator=torch.Generator().manual_seed(0))
    meshes = [RenderMesh(QUAD_FACES, 1, texture=texture, uvs=QUAD_UVS), RenderMesh(QUAD_FACES, 4)]
    K, vm = camera(eye=(0.4, 0.3, 3.0))
    shading = Shading(shadow_samples=0, supersample=2)
    outs = []
    for device in ("cpu", "cuda"):
        caster = RayCaster(meshes, device)
        caster.set_vertices([quad(1.0), quad(0.4, z=0.5, offset=(0.3, 0.0))])
        outs.append(caster.render(K, vm, S, S, shading))
    cpu, gpu = outs
    for name in ("mask", "labels", "mesh", "face"):
        assert (getattr(cpu, name) != getattr(gpu, name).cpu()).float().mean() < 0.005, name
    same = cpu.mesh == gpu.mesh.cpu()
    assert torch.allclose(cpu.depth[same], gpu.depth.cpu()[same], atol=1e-5)
    assert torch.allclose(cpu.rgb[same], gpu.rgb.cpu()[same], atol=2e-3)


def _first_hits(origin: np.ndarray, dirs: np.ndarray, tri: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Reference ray casting (Möller–Trumbore, NumPy, all rays × all triangles): first face and t, -1/0 on a miss."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    e1, e2 = b - a, c - a
    p = np.cross(dirs[:, None], e2[None])
    det = np.einsum("rfk,fk->rf", p, e1)
    ok = np.abs(det) > 1e-12
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = origin - a
    u = np.einsum("rfk,fk->rf", p, s) * inv
    q = np.cross(s, e1)
    v = np.einsum("rk,fk->rf", dirs, q) * inv
    t = np.einsum("fk,fk->f", e2, q)[None] * inv
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
    t = np.where(hit, t, np.inf)
    face = np.argmin(t, axis=1)
    best = t[np.arange(len(dirs)), face]
    return np.where(np.isfinite(best), face, -1), np.where(np.isfinite(best), best, 0.0)


def test_against_a_numpy_reference(device):
    """Hits, faces and depths of a lumpy closed mesh agree with a NumPy ray–triangle reference."""
    trimesh = pytest.importorskip("trimesh")
    sphere = trimesh.creation.icosphere(subdivisions=3)
    rng = np.random.default_rng(0)
    verts = sphere.vertices * (1.0 + 0.15 * rng.standard_normal((len(sphere.vertices), 1)))
    K, vm = camera(eye=(0.5, 0.8, 3.2))
    caster = RayCaster([RenderMesh(torch.tensor(sphere.faces), 1)], device)
    caster.set_vertices([torch.tensor(verts, dtype=torch.float32)])
    out = caster.render(K, vm, S, S, FLAT)
    v, u = np.mgrid[0:S, 0:S] + 0.5
    fx, fy, cx, cy = (K[0, 0].item(), K[1, 1].item(), K[0, 2].item(), K[1, 2].item())
    dirs_cam = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u)], -1).reshape(-1, 3)
    rot, t = vm[:3, :3].numpy(), vm[:3, 3].numpy()
    dirs = dirs_cam @ rot  # R^T d, one ray per pixel centre
    face_ref, t_ref = _first_hits(-rot.T @ t, dirs, verts[sphere.faces])
    depth_ref = t_ref  # dirs have camera z = 1, so t is the depth
    face = out.face.cpu().numpy().reshape(-1)
    assert ((face >= 0) != (face_ref >= 0)).mean() < 0.01  # silhouette pixels may round either way
    both = (face >= 0) & (face_ref >= 0)
    assert both.sum() > 500 and (face[both] == face_ref[both]).mean() > 0.98
    same = both & (face == face_ref)
    assert np.allclose(out.depth.cpu().numpy().reshape(-1)[same], depth_ref[same], atol=1e-4)

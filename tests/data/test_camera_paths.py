"""Cameras: look-at in OpenCV convention, intrinsics from FOV, camera paths and novel views."""

from __future__ import annotations

import math

import pytest
import torch

from monocloth_warp.data import CameraPath, camera_center, camera_path, intrinsics_from_fov, look_at, novel_view_cameras


def project(K, vm, p):
    q = vm[:3, :3] @ torch.as_tensor(p, dtype=torch.float64) + vm[:3, 3]
    return (K @ (q / q[2]))[:2], q[2]


def test_look_at_is_opencv():
    K = intrinsics_from_fov(50.0, 64, 48)
    assert torch.isclose(K[1, 1], torch.tensor(24 / math.tan(math.radians(25)), dtype=torch.float64))
    assert K[0, 2] == 32 and K[1, 2] == 24
    eye, target = torch.tensor([1.0, 1.5, 2.0]), torch.tensor([0.0, 1.0, 0.0])
    vm = look_at(eye, target)
    rot = vm[:3, :3]
    assert torch.allclose(rot @ rot.T, torch.eye(3, dtype=torch.float64))
    assert torch.isclose(torch.det(rot), torch.tensor(1.0, dtype=torch.float64))
    assert torch.allclose(camera_center(vm), eye.double())
    uv, z = project(K, vm, target)
    assert torch.allclose(uv, torch.tensor([32.0, 24.0], dtype=torch.float64)) and z > 0
    above, _ = project(K, vm, target + torch.tensor([0.0, 0.1, 0.0]))
    assert above[1] < 24  # world up is image up (y down)
    with pytest.raises(ValueError, match="parallel"):
        look_at((0, 2, 0), (0, 0, 0))
    with pytest.raises(ValueError, match="field of view"):
        intrinsics_from_fov(0.0, 10, 10)


def test_camera_paths():
    walk = torch.linspace(0, 0.7, 8)[:, None] * torch.tensor([1.0, 0, 0])
    targets = torch.tensor([[0.0, 1.0, 0.0]]).repeat(8, 1) + walk
    Ks, static = camera_path(CameraPath("static", distance=3.0, height=1.2), targets, 32, 32)
    assert Ks.shape == (8, 3, 3) and static.shape == (8, 4, 4)
    centres = camera_center(static)
    assert torch.allclose(centres, centres[0].expand(8, 3))
    assert torch.isclose(centres[0, 1], torch.tensor(1.2, dtype=torch.float64))
    for i in range(8):  # a static camera still aims at the moving subject
        uv, _ = project(Ks[i], static[i], targets[i])
        assert torch.allclose(uv, torch.tensor([16.0, 16.0], dtype=torch.float64), atol=1e-6)
    _, orbit = camera_path(CameraPath("orbit", distance=3.0, sweep_deg=180.0), targets[:1].repeat(8, 1), 32, 32)
    c = camera_center(orbit)
    az = torch.atan2(c[:, 0], c[:, 2])
    assert torch.allclose(torch.diff(az), torch.full((7,), math.pi / 8, dtype=torch.float64), atol=1e-9)
    _, follow = camera_path(CameraPath("orbit", distance=3.0, sweep_deg=90.0), targets, 32, 32)
    horizontal = (camera_center(follow) - targets.double())[:, [0, 2]].norm(dim=1)
    assert torch.allclose(horizontal, torch.full((8,), 3.0, dtype=torch.float64))  # it follows the subject
    path = CameraPath("handheld", distance=3.0, height=1.2, seed=3)
    _, a = camera_path(path, targets, 32, 32)
    _, b = camera_path(path, targets, 32, 32)
    assert torch.equal(a, b)
    shake = (camera_center(a) - centres).norm(dim=1)
    assert (shake > 0).all() and (shake < 0.1).all()
    with pytest.raises(ValueError, match="kind"):
        CameraPath("dolly")


def test_novel_views_surround_the_subject():
    target = torch.tensor([0.2, 1.0, -0.3], dtype=torch.float64)
    train = look_at(target + torch.tensor([0.0, 0.0, 2.5], dtype=torch.float64), target)
    views = novel_view_cameras(target, train, 4, elevation_deg=(0.0,))
    K = intrinsics_from_fov(40, 32, 32)
    c = camera_center(views) - target
    assert torch.allclose(c.norm(dim=1), torch.full((4,), 2.5, dtype=torch.float64))
    az = torch.rad2deg(torch.atan2(c[:, 0], c[:, 2]))
    assert torch.allclose(az, torch.tensor([45.0, 135.0, -135.0, -45.0], dtype=torch.float64))
    for v in views:
        uv, _ = project(K, v, target)
        assert torch.allclose(uv, torch.tensor([16.0, 16.0], dtype=torch.float64), atol=1e-9)

"""Packing posed Gaussians for viser's splat renderer, the camera conversions and the frame cache
(no server: viser is needed only where the packing is compared with its own)."""

from __future__ import annotations

import threading

import numpy as np
import pytest
import torch

from monocloth_warp.avatar.posing import posed_rotations
from monocloth_warp.avatar.template import PARTS
from monocloth_warp.viewer.cameras import (
    intrinsics,
    matrix_to_quat,
    pose_of_viewmat,
    quat_to_matrix,
    vertical_fov,
    viewmat_of_pose,
)
from monocloth_warp.viewer.frames import FrameCache
from monocloth_warp.viewer.splats import (
    GROUPS,
    cloth_colormap,
    covariances,
    pack_splats,
    part_groups,
    quat_rotations,
    rotated_covariances,
    skinned_covariances,
    triangles,
)


def random_gaussians(n: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    quats = torch.randn(n, 4, generator=g, dtype=torch.float64)
    scales = 0.01 + 0.05 * torch.rand(n, 3, generator=g, dtype=torch.float64)
    means = torch.randn(n, 3, generator=g, dtype=torch.float64)
    rgbs, opacities = torch.rand(n, 3, generator=g), torch.rand(n, generator=g)
    return means, quats, scales, rgbs, opacities


def test_covariances_are_rotated_squared_scales():
    _, quats, scales, _, _ = random_gaussians(50)
    cov = covariances(quats, scales)
    q = torch.nn.functional.normalize(quats, dim=1)
    for i in range(5):
        rot = torch.from_numpy(quat_to_matrix(q[i].numpy()))
        torch.testing.assert_close(cov[i], rot @ torch.diag(scales[i] ** 2) @ rot.T)
    assert torch.allclose(cov, cov.transpose(1, 2))
    with pytest.raises(ValueError, match=r"quats: expected \[N, 4\]"):
        covariances(quats[:, :3], scales)


def test_packing_matches_visers_own():
    viser = pytest.importorskip("viser", reason="the viewer extra (viser) is not installed")
    means, quats, scales, rgbs, opacities = random_gaussians(256)
    means, covs = means.float(), covariances(quats, scales).float()  # the viewer's float32
    covs[:8] *= 1e-3  # float16 subnormals, as small Gaussians give
    ours = pack_splats(means, triangles(covs), rgbs, opacities).numpy().view(np.uint32)
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        handle = server.scene.add_gaussian_splats(
            "/g", centers=means.numpy(), covariances=covs.numpy(), rgbs=rgbs.numpy(),
            opacities=opacities.numpy()[:, None],
        )  # fmt: skip
        np.testing.assert_array_equal(ours, handle.buffer)
    finally:
        server.stop()


def test_skinned_covariances_are_the_posed_rotations_covariances():
    _, quats, scales, _, _ = random_gaussians(300, seed=1)
    g = torch.Generator().manual_seed(2)
    rigid = quat_rotations(torch.randn(300, 4, generator=g))
    blended = rigid * (1 + 0.2 * torch.rand(300, 1, 3, generator=g)) + 0.05 * torch.randn(300, 3, 3, generator=g)
    canonical = quat_rotations(quats.float())
    got = skinned_covariances(blended, canonical, scales.float())
    want = triangles(rotated_covariances(posed_rotations(blended) @ canonical, scales.float()))
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-9)
    assert skinned_covariances(blended[:0], canonical[:0], scales[:0]).shape == (0, 6)
    with pytest.raises(ValueError, match="blended, canonical, scales"):
        skinned_covariances(blended, canonical, scales[:, :1])


def test_part_groups_split_every_gaussian_once():
    parts = torch.tensor([PARTS.index(p) for p in ("body", "face", "left_hand", "right_hand", "body", "face")])
    cloth = torch.tensor([False, False, False, True, True, False])
    groups = part_groups(parts, cloth)
    assert tuple(groups) == GROUPS
    assert groups["hands"].tolist() == [2] and groups["cloth"].tolist() == [3, 4]
    assert sorted(np.concatenate(list(groups.values())).tolist()) == list(range(6))


def test_cloth_colormap_runs_blue_white_red():
    colors = cloth_colormap(np.array([0.0, 0.5, 1.0]))
    assert colors[0, 2] > colors[0, 0] and np.allclose(colors[1], 1.0) and colors[2, 0] > colors[2, 2]


def test_camera_conversions_round_trip():
    g = np.random.default_rng(3)
    for _ in range(10):
        q = g.normal(size=4)
        q = q / np.linalg.norm(q) * np.sign(q[0])
        np.testing.assert_allclose(matrix_to_quat(quat_to_matrix(q)), q, atol=1e-12)
        position = g.normal(size=3)
        wxyz, back = pose_of_viewmat(viewmat_of_pose(q, position))
        np.testing.assert_allclose(wxyz, q, atol=1e-12)
        np.testing.assert_allclose(back, position, atol=1e-12)
    K = intrinsics(0.8, 640, 480)
    assert K[0, 2] == 320 and K[1, 2] == 240 and vertical_fov(K, 480) == pytest.approx(0.8)


def test_frame_cache_poses_the_focus_first_and_drops_a_replaced_timeline():
    order, gate = [], threading.Event()

    def make(t):
        gate.wait(10)
        order.append(t)
        return f"frame {t}"

    cache = FrameCache(make, 6)
    cache.focus(4)
    cache.start()
    gate.set()
    assert cache.wait(3, timeout=10) == "frame 3"
    assert order[0] == 4 and set(order) >= {4, 5, 0, 1, 2, 3}
    cache.reset(lambda t: f"new {t}", 2)
    assert cache.wait(1, timeout=10) == "new 1"
    assert cache.get(5) is None
    cache.stop()


def test_frame_cache_reports_a_failing_frame():
    def make(t):
        raise RuntimeError("no pose")

    cache = FrameCache(make, 3).start()
    assert cache.wait(0, timeout=10) is None
    assert isinstance(cache.error, RuntimeError)
    cache.stop()

"""SequenceDriver: any frames of a pose sequence driven as drive_frame drives each, in any order,
for every shape of CloSim (GCN depths, the root's motion, the motion term) and without it."""

from __future__ import annotations

import pytest
import torch
from torch.nn import functional as F

from monocloth_warp.avatar import AvatarConfig, GaussianAvatar, drive_frames
from monocloth_warp.avatar.animate import truncate
from monocloth_warp.avatar.closim import CloSimConfig
from monocloth_warp.avatar.drive import drive_frame, window_indices, window_position
from monocloth_warp.avatar.drive_frames import SequenceDriver
from monocloth_warp.body import builtin_motion

HALF_WIDTH = 2


@pytest.fixture(scope="module")
def motion(anny_star):
    return truncate(builtin_motion("jumping_jacks", anny_star), 7)


def small_avatar(template, closim: CloSimConfig, **config) -> GaussianAvatar:
    """A fresh avatar with a lower-body cloth set and offsets well above round-off."""
    torch.manual_seed(0)
    avatar = GaussianAvatar(template, AvatarConfig(triplane_resolution=16, closim=closim, **config))
    y = avatar.t_verts[:, 1]
    avatar.set_cloth((y < 0.1) & (y > -0.7) & (avatar.t_parts == 0))
    with torch.no_grad():
        avatar.triplane.planes.normal_(0.0, 0.5)
        avatar.closim.mlp[-1].weight.mul_(300.0)
        avatar.body_mlp[-1].weight.mul_(300.0)
        if closim.motion_basis:
            avatar.closim.basis[-1].weight.normal_(0.0, 0.01)
    return avatar.eval()


def expected(avatar, body, motion, t: int, half_width: int = HALF_WIDTH, **options):
    window = window_indices(t, half_width, motion.num_frames)
    return drive_frame(
        avatar, body, motion.poses[window], motion.poses[t : t + 1], motion.transl[t : t + 1],
        window_position(window, t), window_transl=motion.transl[window], **options,
    )  # fmt: skip


def assert_same_gaussians(got, want) -> None:
    for name in ("means", "scales", "colors", "opacities", "cloth_prob"):
        torch.testing.assert_close(getattr(got, name), getattr(want, name), rtol=1e-5, atol=1e-6, msg=name)
    sign = (got.quats * want.quats).sum(1, keepdim=True).sign()  # q and −q are one rotation
    torch.testing.assert_close(got.quats * sign, want.quats, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(got.normals, want.normals, rtol=0, atol=1e-3)


CLOSIMS = {
    "paper": CloSimConfig(hidden=16, mlp_hidden=16),
    "one layer": CloSimConfig(hidden=16, mlp_hidden=16, gcn_layers=1),
    "three layers": CloSimConfig(hidden=16, mlp_hidden=16, gcn_layers=3),
    "root motion": CloSimConfig(hidden=16, mlp_hidden=16, root_motion=True),
    "motion basis": CloSimConfig(hidden=16, mlp_hidden=16, motion_basis=2, motion_hidden=8),
}


@pytest.mark.parametrize("closim", CLOSIMS.values(), ids=CLOSIMS.keys())
def test_frames_are_drive_frames_in_any_order(template, anny_star, motion, closim):
    avatar = small_avatar(template, closim)
    with torch.no_grad():
        want = [expected(avatar, anny_star, motion, t) for t in range(motion.num_frames)]
    assert want[3].offsets.abs().max() > 1e-3  # the comparison is not between zeros
    for keep, order in ((32, range(motion.num_frames)), (1, [3, 0, 6, 1, 5, 2, 4])):
        driver = SequenceDriver(avatar, anny_star, motion.poses, motion.transl, HALF_WIDTH, keep=keep)
        frames = driver.offsets(order)
        assert [frame.frame for frame in frames] == list(order)
        for frame in frames:
            ref = want[frame.frame]
            alpha = window_position(window_indices(frame.frame, HALF_WIDTH, motion.num_frames), frame.frame)
            cloth = torch.lerp(ref.offsets[0], ref.offsets[-1], torch.tensor(alpha))
            torch.testing.assert_close(frame.cloth, cloth, rtol=1e-4, atol=1e-6)
            torch.testing.assert_close(frame.body, ref.body_offsets, rtol=1e-4, atol=1e-6)
            torch.testing.assert_close(frame.bone_transforms, ref.bone_transforms, rtol=0, atol=0)
        assert len(driver._inputs) <= max(keep, 3)
    for t in (0, 4, 6):
        assert_same_gaussians(driver.gaussians(t), want[t].gaussians)


def test_blocks_of_rows_are_one_block(template, anny_star, motion, monkeypatch):
    avatar = small_avatar(template, CLOSIMS["paper"])
    whole = SequenceDriver(avatar, anny_star, motion.poses, motion.transl, HALF_WIDTH).offsets(range(7))
    monkeypatch.setattr(drive_frames, "_BLOCK_ROWS", 97)
    driver = SequenceDriver(avatar, anny_star, motion.poses, motion.transl, HALF_WIDTH)
    assert len(driver._blocks) == -(-int(avatar.cloth.sum()) // 97) > 2
    for got, want in zip(driver.offsets(range(7)), whole, strict=True):
        torch.testing.assert_close(got.cloth, want.cloth, rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("half_width", [0, 1, 9])
def test_isotropic_without_closim_or_body_offsets_and_any_window(template, anny_star, motion, half_width):
    avatar = small_avatar(template, CLOSIMS["paper"], isotropic=True, learn_opacity=False)
    for options in ({}, {"use_closim": False}, {"use_body_offsets": False}):
        driver = SequenceDriver(avatar, anny_star, motion.poses, motion.transl, half_width, **options)
        for t in (0, 3, 6):
            with torch.no_grad():
                want = expected(avatar, anny_star, motion, t, half_width, **options).gaussians
            assert_same_gaussians(driver.gaussians(t), want)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("activation", ["none", "relu", "sigmoid"])
@pytest.mark.parametrize("outputs", [7, 384])  # F.linear, and oneDNN in float32 on the CPU
def test_linear_is_a_linear_layer(activation, outputs, dtype):
    g = torch.Generator().manual_seed(0)
    x = torch.randn(300, 128, generator=g, dtype=dtype)
    weight, bias = (
        torch.randn(outputs, 128, generator=g, dtype=dtype) / 8,
        torch.randn(outputs, generator=g, dtype=dtype),
    )
    want = F.linear(x, weight, bias)
    want = want if activation == "none" else getattr(torch, activation)(want)
    torch.testing.assert_close(drive_frames._linear(x, weight, bias, activation), want, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(drive_frames._linear(x[:, :64], weight[:, :64], None), x[:, :64] @ weight[:, :64].T)


def test_linear_falls_back_without_the_fused_op(monkeypatch):
    """A torch without oneDNN's fused product (or one whose op changed) takes F.linear: same numbers."""
    monkeypatch.setattr(drive_frames, "_ONEDNN", False)
    g = torch.Generator().manual_seed(1)
    x, weight, bias = torch.randn(50, 64, generator=g), torch.randn(96, 64, generator=g), torch.randn(96, generator=g)
    torch.testing.assert_close(drive_frames._linear(x, weight, bias, "sigmoid"), F.linear(x, weight, bias).sigmoid())
    assert drive_frames._onednn_works() == (
        torch.backends.mkldnn.is_available() and hasattr(torch.ops.mkldnn, "_linear_pointwise")
    )


def test_tanh_of_double_is_tanh_of_half():
    x = torch.linspace(-30.0, 30.0, 100_001)
    torch.testing.assert_close(drive_frames._tanh_of_double_(2.0 * x), torch.tanh(x), rtol=0, atol=2.5e-7)


def test_shapes_and_frames_are_checked(template, anny_star, motion):
    avatar = small_avatar(template, CLOSIMS["paper"])
    with pytest.raises(ValueError, match="poses"):
        SequenceDriver(avatar, anny_star, motion.poses[:, :3], motion.transl, 1)
    with pytest.raises(ValueError, match="transl"):
        SequenceDriver(avatar, anny_star, motion.poses, motion.transl[:2], 1)
    driver = SequenceDriver(avatar, anny_star, motion.poses, motion.transl, 1)
    with pytest.raises(ValueError, match="frames"):
        driver.offsets([7])
    assert driver.offsets([]) == []


def test_frames_in_order_compute_each_pose_once(template, anny_star, monkeypatch):
    avatar = small_avatar(template, CLOSIMS["paper"])
    motion = truncate(builtin_motion("walk", anny_star), 20)
    computed: list[int] = []
    project = drive_frames._linear

    def counted(x, weight, *args):  # the input projections: one per pose
        if weight is driver._w_in[0][0]:
            computed.append(1)
        return project(x, weight, *args)

    for order in (range(20), range(19, -1, -1)):
        driver = SequenceDriver(avatar, anny_star, motion.poses, motion.transl, 4)
        computed.clear()
        monkeypatch.setattr(drive_frames, "_linear", counted)
        driver.offsets(order)
        monkeypatch.undo()
        assert len(computed) == 20 and len(driver._inputs) == driver.keep == 9

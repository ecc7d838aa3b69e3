"""Animation: the motion loop over the shared forward pass, CloSim's carried state, motion and pose specs, cameras."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from monocloth_warp.avatar.animate import (
    drive_motion,
    motion_from_spec,
    pose_frame,
    pose_from_spec,
    render_motion,
    render_views,
    subject_targets,
    truncate,
)
from monocloth_warp.avatar.drive import drive_frame, window_half_width, window_indices, window_position
from monocloth_warp.avatar.io import load_avatar
from monocloth_warp.avatar.views import (
    CameraSpec,
    box_centre,
    frame_subject,
    load_cameras,
    parse_camera,
    parse_size,
    spec_cameras,
)
from monocloth_warp.body import builtin_motion
from monocloth_warp.data.cameras import camera_center
from monocloth_warp.errors import UserError


@pytest.fixture
def avatar(tiny_avatar_path):
    avatar, _ = load_avatar(tiny_avatar_path)
    # A briefly fitted CloSim predicts offsets of ~1e-5 m; scale its output layer up so that what
    # the tests compare (carried state or not, window by window) is well above round-off.
    with torch.no_grad():
        avatar.closim.mlp[-1].weight.mul_(300.0)
    return avatar


@pytest.fixture(scope="module")
def jacks(anny_star):
    return truncate(builtin_motion("jumping_jacks", anny_star), 5)


def test_window_half_width_keeps_seconds():
    assert window_half_width(0.2, 30.0) == 6 and window_half_width(0.2, 60.0) == 12
    assert window_half_width(0.01, 30.0) == 1 and window_half_width(0.0, 30.0) == 0
    with pytest.raises(ValueError, match="seconds"):
        window_half_width(-0.1, 30.0)
    with pytest.raises(ValueError, match="fps"):
        window_half_width(0.2, 0.0)


def test_drive_motion_is_drive_frame_with_the_state_carried(avatar, anny_star, jacks, device):
    avatar, anny_star, jacks = avatar.to(device), anny_star.to(device), jacks.to(device)
    with torch.no_grad():
        frames = list(drive_motion(avatar, anny_star, jacks.poses, jacks.transl, 2))
        hidden = None
        for t, frame in enumerate(frames):
            window = window_indices(t, 2, jacks.num_frames)
            expected = drive_frame(
                avatar, anny_star, jacks.poses[window], jacks.poses[t : t + 1], jacks.transl[t : t + 1],
                window_position(window, t), hidden=hidden,
            )  # fmt: skip
            hidden = expected.hidden
            torch.testing.assert_close(frame.gaussians.means, expected.gaussians.means, rtol=0, atol=0)
            torch.testing.assert_close(frame.hidden, expected.hidden, rtol=0, atol=0)
        fresh = list(drive_motion(avatar, anny_star, jacks.poses, jacks.transl, 2, carry_state=False))
    torch.testing.assert_close(fresh[0].offsets, frames[0].offsets, rtol=0, atol=0)  # nothing to carry yet
    carried = (frames[-1].offsets - fresh[-1].offsets).abs().max()
    assert carried > 1e-4, "the recurrent state must reach later frames"
    assert fresh[-1].offsets.abs().max() > 10 * 1e-4  # the comparison is not between two zeros


def test_drive_motion_without_closim_is_skinning_only(avatar, anny_star, jacks):
    with torch.no_grad():
        frame = next(drive_motion(avatar, anny_star, jacks.poses, jacks.transl, 2, use_closim=False))
    assert frame.offsets is None and frame.hidden is None


def test_drive_motion_checks_shapes(avatar, anny_star, jacks):
    with pytest.raises(ValueError, match=r"poses: expected \[T, 104, 3, 3\]"):
        next(drive_motion(avatar, anny_star, jacks.poses[:, :5], jacks.transl, 2))
    with pytest.raises(ValueError, match=r"transl: expected \[5, 3\]"):
        next(drive_motion(avatar, anny_star, jacks.poses, jacks.transl[:2], 2))


def test_pose_frame_is_the_animation_frame(avatar, anny_star, jacks):
    with torch.no_grad():
        frames = list(drive_motion(avatar, anny_star, jacks.poses, jacks.transl, 2))
    driven = pose_frame(avatar, anny_star, jacks, 3, 2)
    torch.testing.assert_close(driven.gaussians.means, frames[3].gaussians.means, rtol=0, atol=0)


def test_canonical_pose_leaves_the_gaussians_in_place(avatar, anny_star):
    motion, frame = pose_from_spec("canonical", anny_star)
    driven = pose_frame(avatar, anny_star, motion, frame, 6)
    cloth = avatar.cloth
    with torch.no_grad():
        expected = avatar.canonical_positions() + driven.body_offsets
        expected[cloth] += driven.offsets[0, :, :3]  # a one-frame motion: window [0, 0, 0], α = 0
    torch.testing.assert_close(driven.gaussians.means, expected, rtol=0, atol=2e-5)


def test_motion_specs(anny_star, tmp_path):
    walk = motion_from_spec("walk", anny_star)
    assert walk.joint_names == anny_star.joint_names and walk.fps == 30.0
    assert motion_from_spec("builtin:jumping_jacks", anny_star, fps=15.0).fps == 15.0
    truncate(walk, 7).save(tmp_path / "w.npz")
    loaded = motion_from_spec(str(tmp_path / "w.npz"), anny_star, fps=60.0)
    assert loaded.fps == 60.0 and loaded.num_frames == 13
    with pytest.raises(UserError, match="built-in motion"):
        motion_from_spec("moonwalk", anny_star)
    with pytest.raises(FileNotFoundError):
        motion_from_spec(str(tmp_path / "missing.npz"), anny_star)
    np.savez(tmp_path / "bad.npz", nothing=np.zeros(3))
    with pytest.raises(UserError, match="unrecognised motion layout"):
        motion_from_spec(str(tmp_path / "bad.npz"), anny_star)


def test_pose_specs(anny_star, tmp_path):
    rest, frame = pose_from_spec("rest", anny_star)
    assert frame == 0 and torch.equal(rest.poses[0], anny_star.identity_pose(1)[0])
    motion, frame = pose_from_spec("builtin:walk:12", anny_star)
    assert motion.name == "walk" and frame == 12
    assert pose_from_spec("builtin:walk", anny_star)[1] == 0
    truncate(motion, 4).save(tmp_path / "m.npz")
    assert pose_from_spec(f"{tmp_path / 'm.npz'}:3", anny_star)[1] == 3
    for bad, message in (
        ("builtin:walk:-1", "frame index"),
        (f"{tmp_path / 'm.npz'}:4", "past the motion's end"),
        ("sideways", "expected rest"),
    ):
        with pytest.raises(UserError, match=message):
            pose_from_spec(bad, anny_star)


def test_render_motion_follows_the_subject_with_an_orbit(avatar, anny_star, jacks, device):
    avatar, anny_star, jacks = avatar.to(device), anny_star.to(device), jacks.to(device)
    targets = subject_targets(avatar, anny_star, jacks.poses, jacks.transl)
    assert targets.shape == (5, 3)
    centre = box_centre(avatar.canonical_positions())
    torch.testing.assert_close(targets[0], centre + jacks.transl[0].double().cpu(), atol=0.05, rtol=0)
    Ks, viewmats, w, h = spec_cameras(CameraSpec("orbit"), avatar.canonical_positions(), targets, (24, 32))
    distance, _ = frame_subject(avatar.canonical_positions(), 24, 32)
    eyes = camera_center(viewmats)
    torch.testing.assert_close((eyes - targets)[:, [0, 2]].norm(dim=1), torch.full((5,), distance).double())
    azimuth = torch.atan2(eyes[:, 0] - targets[:, 0], eyes[:, 2] - targets[:, 2])
    torch.testing.assert_close(azimuth[1] - azimuth[0], torch.tensor(2 * np.pi / 5).double())
    frames = list(render_motion(avatar, anny_star, jacks, Ks, viewmats, w, h, 2))
    assert len(frames) == 5 and frames[0].rgb.shape == (32, 24, 3) and frames[0].alpha.shape == (32, 24, 1)
    for f in frames:  # the subject is in the middle of every view, and the corners are background
        assert f.alpha[16, 12, 0] > 0.9 and f.alpha[0, 0, 0] < 0.01
        torch.testing.assert_close(f.rgb[0, 0], torch.ones(3, device=device), atol=0.01, rtol=0)
    with pytest.raises(ValueError, match="one camera per frame"):
        next(render_motion(avatar, anny_star, jacks, Ks[:2], viewmats[:2], w, h, 2))


def test_render_views_front_and_back_differ(avatar, anny_star):
    motion, frame = pose_from_spec("rest", anny_star)
    driven = pose_frame(avatar, anny_star, motion, frame, 6)
    target = subject_targets(avatar, anny_star, motion.poses, motion.transl)
    Ks, viewmats, w, h = spec_cameras(CameraSpec("orbit", 2), avatar.canonical_positions(), target.expand(2, 3), None)
    assert (w, h) == (384, 384)
    small = Ks * torch.tensor([1 / 12, 1 / 12, 1.0], dtype=torch.float64)[:, None]
    (front, front_alpha), (back, _) = render_views(driven.gaussians, small, viewmats, 32, 32, (0.0, 0.0, 0.0))
    assert front_alpha.max() > 0.9 and (front - back).abs().max() > 0.05  # fitted front, unseen back
    assert front.max() <= 1.0 and front[0, 0].abs().max() < 1e-3  # black background


def test_camera_specs(tmp_path):
    assert parse_camera("orbit") == CameraSpec("orbit") and parse_camera("orbit:6") == CameraSpec("orbit", 6)
    assert parse_camera("front") == CameraSpec("front")
    for bad, message in (("orbit:0", "positive count"), ("orbit:x", "positive count"), ("front:3", "no count")):
        with pytest.raises(UserError, match=message):
            parse_camera(bad)
    with pytest.raises(UserError, match="expected orbit"):
        parse_camera("sideways")
    with pytest.raises(FileNotFoundError, match="no such camera file"):
        parse_camera(str(tmp_path / "none.npz"))
    assert parse_size("64") == (64, 64) and parse_size("64x48") == (64, 48)
    with pytest.raises(UserError, match="WxH"):
        parse_size("64x")


def test_camera_files(tmp_path):
    K = np.array([[50.0, 0, 32], [0, 50.0, 24], [0, 0, 1]])
    view = np.eye(4)
    view[2, 3] = 3.0
    np.savez(tmp_path / "c.npz", K=K, viewmats=np.stack([view, view]))
    Ks, viewmats, w, h = load_cameras(tmp_path / "c.npz")
    assert (w, h) == (64, 48) and Ks.shape == (2, 3, 3) and viewmats.shape == (2, 4, 4)
    Ks, _, w, h = load_cameras(tmp_path / "c.npz", (128, 96))
    assert (w, h) == (128, 96) and Ks[0, 0, 0] == 100.0 and Ks[0, 1, 2] == 48.0
    np.savez(tmp_path / "sized.npz", K=K, viewmats=view, width=np.array(70), height=np.array(50))
    assert load_cameras(tmp_path / "sized.npz")[2:] == (70, 50)
    bent = view.copy()
    bent[0, 0] = 2.0
    np.savez(tmp_path / "bent.npz", K=K, viewmats=bent)
    with pytest.raises(UserError, match="viewmats"):
        load_cameras(tmp_path / "bent.npz")
    np.savez(tmp_path / "no_k.npz", viewmats=view)
    with pytest.raises(UserError, match="missing \\['K'\\]"):
        load_cameras(tmp_path / "no_k.npz")
    (tmp_path / "junk.npz").write_bytes(b"junk")
    with pytest.raises(UserError, match="not a readable"):
        load_cameras(tmp_path / "junk.npz")

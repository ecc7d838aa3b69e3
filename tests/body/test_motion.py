"""Motion files (all layouts), interpolation, joint mapping and bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
import roma
import torch

from monocloth_warp.body.motion import Motion, auto_smoothing, load_motion, pose_jitter, smooth_poses
from monocloth_warp.body.smplx_model import SMPLX_JOINTS


def _motion(frames: int = 5, joints: tuple[str, ...] = ("a", "b", "c"), fps: float = 10.0, seed: int = 0) -> Motion:
    g = torch.Generator().manual_seed(seed)
    poses = roma.rotvec_to_rotmat(0.5 * torch.randn(frames, len(joints), 3, generator=g, dtype=torch.float64))
    transl = torch.randn(frames, 3, generator=g, dtype=torch.float64)
    return Motion(poses, transl, fps, joints, "test")


def test_save_load_round_trip(tmp_path):
    motion = _motion()
    motion.save(tmp_path / "m.npz")
    loaded = load_motion(tmp_path / "m.npz", dtype=torch.float64)
    torch.testing.assert_close(loaded.poses, motion.poses)
    torch.testing.assert_close(loaded.transl, motion.transl)
    assert loaded.fps == 10.0 and loaded.joint_names == motion.joint_names and loaded.name == "m"
    assert list(tmp_path.iterdir()) == [tmp_path / "m.npz"]  # written atomically, no temporary left


def test_project_layout_axis_angle(tmp_path):
    rotvec = np.array([[[0.1, 0.2, 0.3], [0.0, 0.0, 0.0]]] * 3)
    np.savez(tmp_path / "aa.npz", poses=rotvec, transl=np.zeros((3, 3)), fps=30.0, joint_names=np.array(["x", "y"]))
    motion = load_motion(tmp_path / "aa.npz", dtype=torch.float64)
    torch.testing.assert_close(motion.poses, roma.rotvec_to_rotmat(torch.from_numpy(rotvec)))


def test_smplx_keys(tmp_path):
    frames = 4
    rng = np.random.default_rng(0)
    arrays = {
        "global_orient": rng.normal(size=(frames, 3)),
        "body_pose": rng.normal(size=(frames, 63)),
        "left_hand_pose": rng.normal(size=(frames, 45)),
        "transl": rng.normal(size=(frames, 3)),
        "mocap_framerate": 60.0,
    }
    np.savez(tmp_path / "smplx.npz", **arrays)
    motion = load_motion(tmp_path / "smplx.npz", dtype=torch.float64)
    assert motion.joint_names == SMPLX_JOINTS and motion.fps == 60.0
    expect = roma.rotvec_to_rotmat(torch.from_numpy(arrays["body_pose"].reshape(frames, 21, 3)))
    torch.testing.assert_close(motion.poses[:, 1:22], expect)
    torch.testing.assert_close(motion.poses[:, 22:25], torch.eye(3, dtype=torch.float64).expand(frames, 3, 3, 3))
    expect = roma.rotvec_to_rotmat(torch.from_numpy(arrays["left_hand_pose"].reshape(frames, 15, 3)))
    torch.testing.assert_close(motion.poses[:, 25:40], expect)


@pytest.mark.parametrize("width", [165, 156])
def test_amass_layout(tmp_path, width):
    frames = 3
    poses = np.random.default_rng(1).normal(size=(frames, width))
    np.savez(tmp_path / "amass.npz", poses=poses, trans=np.ones((frames, 3)), mocap_framerate=120.0)
    motion = load_motion(tmp_path / "amass.npz", dtype=torch.float64)
    assert motion.num_frames == frames and motion.fps == 120.0
    hands = poses[:, -90:].reshape(frames, 30, 3)
    torch.testing.assert_close(motion.poses[:, 25:], roma.rotvec_to_rotmat(torch.from_numpy(hands)))
    torch.testing.assert_close(motion.transl, torch.ones(frames, 3, dtype=torch.float64))


def test_sample_and_resample():
    axis = torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64)
    angles = torch.tensor([0.0, 1.0, 2.0], dtype=torch.float64)
    poses = roma.rotvec_to_rotmat(angles[:, None, None] * axis).expand(3, 2, 3, 3).contiguous()
    transl = torch.stack([angles, 2 * angles, torch.zeros(3, dtype=torch.float64)], 1)
    motion = Motion(poses, transl, 2.0, ("a", "b"))
    sampled, moved = motion.sample(torch.tensor([0.25, 0.75, 1.0], dtype=torch.float64))
    torch.testing.assert_close(
        sampled[:, 0], roma.rotvec_to_rotmat(torch.tensor([0.5, 1.5, 2.0])[:, None].double() * axis)
    )
    torch.testing.assert_close(moved[:, 1], torch.tensor([1.0, 3.0, 4.0], dtype=torch.float64))
    fine = motion.resample(8.0)
    assert fine.num_frames == 9 and fine.fps == 8.0 and math.isclose(fine.duration, motion.duration)
    torch.testing.assert_close(fine.poses[::4], motion.poses)
    with pytest.raises(ValueError, match=r"times: expected values in \[0, 1\] s"):
        motion.sample(torch.tensor([1.5]))
    with pytest.raises(ValueError, match="fps"):
        motion.resample(0.0)


def test_for_body_unknown_joints(anny_star, smplx_dir, smplx_cache):
    from monocloth_warp.body import load_body_model

    smplx_body = load_body_model("smplx", model_path=smplx_dir, upsample_vertices=0)
    motion = Motion(torch.eye(3).expand(2, 55, 3, 3).clone(), torch.zeros(2, 3), 30.0, SMPLX_JOINTS)
    mapped = motion.for_body(smplx_body)
    assert mapped.poses.shape == (2, 55, 3, 3)
    with pytest.raises(ValueError, match=r"names joints that body model 'anny' lacks: \['pelvis'"):
        motion.for_body(anny_star)
    partial = Motion(roma.rotvec_to_rotmat(torch.tensor([[[0.0, 0.3, 0.0]]])), torch.zeros(1, 3), 30.0, ("head",))
    posed = partial.for_body(anny_star)
    assert posed.joint_names == anny_star.joint_names
    torch.testing.assert_close(posed.poses[0, anny_star.joint_index("head")], partial.poses[0, 0])
    assert int((posed.poses[0] != torch.eye(3)).any(-1).any(-1).sum()) == 1


def test_bad_motion_input(tmp_path):
    good = _motion()
    with pytest.raises(ValueError, match=r"poses: expected shape \[T, J, 3, 3\] with J=3"):
        Motion(good.poses[:, :2], good.transl, 10.0, good.joint_names)
    with pytest.raises(ValueError, match="poses: expected finite values"):
        Motion(torch.full_like(good.poses, float("nan")), good.transl, 10.0, good.joint_names)
    with pytest.raises(ValueError, match="not rotations"):
        Motion(2 * good.poses, good.transl, 10.0, good.joint_names)
    with pytest.raises(ValueError, match="fps"):
        Motion(good.poses, good.transl, -1.0, good.joint_names)
    with pytest.raises(ValueError, match="duplicate"):
        Motion(good.poses, good.transl, 10.0, ("a", "a", "b"))
    np.savez(tmp_path / "nofps.npz", global_orient=np.zeros((2, 3)), body_pose=np.zeros((2, 63)))
    with pytest.raises(ValueError, match="no frame rate stored"):
        load_motion(tmp_path / "nofps.npz")
    assert load_motion(tmp_path / "nofps.npz", fps=25.0).fps == 25.0
    np.savez(tmp_path / "short.npz", global_orient=np.zeros((2, 3)), body_pose=np.zeros((2, 60)), fps=30.0)
    with pytest.raises(ValueError, match=r"body_pose has shape \[2, 60\]"):
        load_motion(tmp_path / "short.npz")
    np.savez(tmp_path / "transl.npz", global_orient=np.zeros((2, 3)), transl=np.zeros((2, 2)), fps=30.0)
    with pytest.raises(ValueError, match=r"translation has shape \[2, 2\]"):
        load_motion(tmp_path / "transl.npz")
    np.savez(tmp_path / "nan.npz", global_orient=np.full((2, 3), np.nan), fps=30.0)
    with pytest.raises(ValueError, match="expected finite values"):
        load_motion(tmp_path / "nan.npz")
    np.savez(tmp_path / "other.npz", foo=np.zeros(3))
    with pytest.raises(ValueError, match="unrecognised motion layout"):
        load_motion(tmp_path / "other.npz")
    with pytest.raises(FileNotFoundError, match="motion file not found"):
        load_motion(tmp_path / "missing.npz")


# --- temporal smoothing ------------------------------------------------------------------------------


def _geodesic(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return roma.rotmat_to_rotvec(a.transpose(-1, -2) @ b).norm(dim=-1)


def test_smoothing_by_zero_returns_the_poses_unchanged():
    motion = _motion(frames=6)
    poses, transl = smooth_poses(motion.poses, motion.transl, 0.0)
    assert poses is motion.poses and transl is motion.transl


def test_smoothing_keeps_a_constant_velocity_motion_up_to_the_ends():
    # a rotation at constant angular velocity about a fixed axis, a straight walk: the local line fits
    # them exactly, also at the first and last frames where the kernel is cut (a plain mean would lag)
    t = torch.arange(30, dtype=torch.float64)
    axis = torch.tensor([0.3, -0.8, 0.52], dtype=torch.float64)
    axis = axis / axis.norm()
    poses = roma.rotvec_to_rotmat((0.7 + 0.05 * t)[:, None, None] * axis).expand(30, 2, 3, 3).clone()
    transl = torch.stack([0.02 * t, 0.9 + 0 * t, -0.01 * t], dim=1)
    smooth, smooth_t = smooth_poses(poses, transl, 2.0)
    assert float(_geodesic(smooth, poses).max()) < 1e-9
    torch.testing.assert_close(smooth_t, transl)


def test_smoothing_is_the_weighted_rotation_mean_of_a_reference_inside_the_sequence():
    from scipy.spatial.transform import Rotation

    g = torch.Generator().manual_seed(3)
    base = roma.rotvec_to_rotmat(torch.randn(3, 3, generator=g, dtype=torch.float64))
    frames = 12  # σ = 1.5: radius 5, so only frames 5 and 6 see a whole kernel
    jitter = roma.rotvec_to_rotmat(0.05 * torch.randn(frames, 3, 3, generator=g, dtype=torch.float64))
    poses = base @ jitter
    transl = torch.randn(frames, 3, generator=g, dtype=torch.float64)
    sigma = 1.5
    smooth, smooth_t = smooth_poses(poses, transl, sigma, iterations=6)
    radius = math.ceil(3 * sigma)
    for t in (5, 6):  # 3σ from either end: the kernel is whole and symmetric
        k = np.arange(max(0, t - radius), min(frames, t + radius + 1))
        w = np.exp(-0.5 * ((k - t) / sigma) ** 2)
        w = w / w.sum()
        torch.testing.assert_close(smooth_t[t], torch.from_numpy((w[:, None] * transl[k].numpy()).sum(0)))
        for j in range(3):
            # the weighted Karcher mean's defining condition: the weighted logs around it sum to zero
            logs = roma.rotmat_to_rotvec(smooth[t, j].T @ poses[k, j])
            assert float((torch.from_numpy(w)[:, None] * logs).sum(0).norm()) < 1e-12
            # scipy's weighted mean is the chordal one; for a 0.05 rad spread it agrees with the
            # geodesic mean to far below the jitter
            want = Rotation.from_matrix(poses[k, j].numpy()).mean(weights=w).as_matrix()
            assert float(_geodesic(smooth[t, j], torch.from_numpy(want))) < 1e-4
    for t in (0, 2, frames - 1):  # a cut kernel: a weighted straight-line fit's intercept (numpy's)
        k = np.arange(max(0, t - radius), min(frames, t + radius + 1))
        w = np.exp(-0.5 * ((k - t) / sigma) ** 2)
        want = [np.polyfit(k - t, transl[k, c].numpy(), 1, w=np.sqrt(w))[1] for c in range(3)]
        torch.testing.assert_close(smooth_t[t], torch.tensor(want, dtype=torch.float64))
        for j in range(3):
            logs = roma.rotmat_to_rotvec(smooth[t, j].T @ poses[k, j]).numpy()
            fit = np.stack([np.polyfit(k - t, logs[:, c], 1, w=np.sqrt(w))[1] for c in range(3)])
            assert np.abs(fit).max() < 1e-12  # the line through the tangent vectors passes through R


def test_smoothing_reduces_frame_to_frame_jitter():
    g = torch.Generator().manual_seed(1)
    frames = 200
    angle = torch.linspace(0, 1.0, frames, dtype=torch.float64)
    clean = roma.rotvec_to_rotmat(angle[:, None, None] * torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64))
    noisy = clean @ roma.rotvec_to_rotmat(0.04 * torch.randn(frames, 1, 3, generator=g, dtype=torch.float64))
    transl = 0.015 * torch.randn(frames, 3, generator=g, dtype=torch.float64)
    smooth, smooth_t = smooth_poses(noisy, transl, 2.0)
    before, after = _geodesic(noisy, clean).pow(2).mean().sqrt(), _geodesic(smooth, clean).pow(2).mean().sqrt()
    # a Gaussian of σ = 2 frames keeps Σw² ≈ 1 / (2√π σ) of white noise's variance: √0.14 ≈ 0.38
    assert 0.3 < float(after / before) < 0.5
    assert 0.3 < float(smooth_t.pow(2).mean().sqrt() / transl.pow(2).mean().sqrt()) < 0.5


def test_smoothed_motion_and_bad_arguments():
    motion = _motion(frames=8)
    smooth = motion.smoothed(0.1)  # 1 frame at 10 fps
    torch.testing.assert_close(smooth.poses, smooth_poses(motion.poses, motion.transl, 1.0)[0])
    assert motion.smoothed(0.0).poses is motion.poses
    one = _motion(frames=1)
    assert one.smoothed(1.0).poses is one.poses  # nothing to average a single frame with
    with pytest.raises(ValueError, match="sigma_seconds"):
        motion.smoothed(-1.0)
    with pytest.raises(ValueError, match="sigma_frames"):
        smooth_poses(motion.poses, motion.transl, float("nan"))
    with pytest.raises(ValueError, match="transl"):
        smooth_poses(motion.poses, motion.transl[:-1], 1.0)
    with pytest.raises(ValueError, match="poses"):
        smooth_poses(motion.poses[..., :2], motion.transl, 1.0)
    with pytest.raises(ValueError, match="iterations"):
        smooth_poses(motion.poses, motion.transl, 1.0, iterations=0)


def test_pose_jitter_tells_noise_from_motion_and_auto_smoothing_follows_it():
    g = torch.Generator().manual_seed(5)
    frames, joints = 300, 4
    t = torch.arange(frames, dtype=torch.float64)[:, None, None] / 30.0
    # smooth motion at 30 fps: the joints swing at about one rate (one σ suits them all; joints much
    # faster than the others would want less), the root walks and bobs
    rates = torch.tensor([1.0, 1.2, 0.8, 1.1], dtype=torch.float64)[None, :, None]
    axes = torch.nn.functional.normalize(torch.randn(1, joints, 3, generator=g, dtype=torch.float64), dim=-1)
    clean = roma.rotvec_to_rotmat(0.6 * torch.sin(2 * math.pi * rates * t) * axes)
    walk = torch.cat([1.2 * t[:, 0], 0.03 * torch.sin(2 * math.pi * 2 * t[:, 0]), 0 * t[:, 0]], dim=1)
    still = pose_jitter(clean, walk)
    # a fast swing leaks a little into the noise estimate (the two lags differ beyond second order)
    assert still["rotation_noise"] < 2e-3 and still["transl_noise"] < 1e-3 and still["rotation_accel"] > 1e-3
    assert auto_smoothing(clean, walk) == 0.0  # exact poses are left as they are
    noisy = clean @ roma.rotvec_to_rotmat(0.04 * torch.randn(frames, joints, 3, generator=g, dtype=torch.float64))
    shaky = walk + 0.015 * torch.randn(frames, 3, generator=g, dtype=torch.float64)
    found = pose_jitter(noisy, shaky)
    assert found["rotation_noise"] == pytest.approx(0.04, rel=0.1)
    assert found["transl_noise"] == pytest.approx(0.015, rel=0.1)
    sigma = auto_smoothing(noisy, shaky)
    assert 0.5 <= sigma <= 3.0

    def error(s):
        return float(_geodesic(smooth_poses(noisy, shaky, s)[0], clean).pow(2).mean().sqrt())

    # the trade-off it picks is about the best of a grid (noise left against motion flattened)
    best = min(error(s) for s in (0.5, 0.75, 1.0, 1.5, 2.0, 3.0))
    assert error(sigma) < 1.1 * best < 0.9 * error(0.0)
    short = pose_jitter(noisy[:4], shaky[:4])
    assert set(short.values()) == {0.0}

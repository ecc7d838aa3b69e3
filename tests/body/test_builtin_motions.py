"""Built-in motions of the default subject: shapes, dynamics a skirt can swing with, held-out split."""

from __future__ import annotations

import pytest
import roma
import torch

from monocloth_warp.body.builtin_motions import HELD_OUT, builtin_motion, list_motions


def test_registry():
    assert list_motions() == ("walk", "turn_and_swing")
    assert set(list_motions(include_held_out=True)) == {"walk", "turn_and_swing", *HELD_OUT}
    assert HELD_OUT == ("jumping_jacks",)
    with pytest.raises(ValueError, match="unknown built-in motion 'dance'"):
        builtin_motion("dance", None)


@pytest.mark.parametrize("name", ["walk", "turn_and_swing", "jumping_jacks"])
def test_motion_poses_the_body(anny_star, name):
    motion = builtin_motion(name, anny_star, fps=30)
    assert motion.joint_names == anny_star.joint_names and motion.fps == 30.0
    assert motion.poses.dtype == anny_star.dtype and motion.num_frames > 60
    _, verts = anny_star.forward(motion.poses, transl=motion.transl)
    assert bool(torch.isfinite(verts).all())
    # It starts still (eased in), then moves fast enough to swing a loose skirt: the knee-level
    # vertices (where a hem hangs) pass 0.5 m/s relative to the root's translation.
    knees = (anny_star.template.verts[:, 1] > -0.45) & (anny_star.template.verts[:, 1] < -0.3)
    local = verts[:, knees] - motion.transl[:, None]
    speed = torch.linalg.norm(local[1:] - local[:-1], dim=-1) * motion.fps
    assert float(speed[0].max()) < 0.05
    assert float(speed.max()) > 0.5


def test_walk_and_turn_dynamics(anny_star):
    walk = builtin_motion("walk", anny_star)
    assert float(walk.transl[-1, 2]) > 4.0  # ~1.2 m/s forward for 4.4 s, eased in
    knee = anny_star.joint_index("lowerleg01.L")
    bend = roma.rotmat_to_rotvec(walk.poses[:, knee]).norm(dim=-1)
    assert float(bend.max()) > 0.9  # ~60° in swing
    turn = builtin_motion("turn_and_swing", anny_star)
    root = turn.poses[:, 0]
    step = roma.rotmat_geodesic_distance(root[1:], root[:-1]) * turn.fps
    assert float(step.max()) > 4.0  # rad/s about the vertical
    yaw = torch.atan2(root[:, 0, 2], root[:, 2, 2])
    assert float(yaw.max()) > 1.5 and float(yaw.min()) < -1.5  # ±100°


def test_resampling_a_builtin_matches_its_definition(anny_star):
    coarse = builtin_motion("turn_and_swing", anny_star.to(dtype=torch.float64), fps=30)
    fine = builtin_motion("turn_and_swing", anny_star.to(dtype=torch.float64), fps=60)
    resampled = coarse.resample(60)
    assert resampled.num_frames == fine.num_frames
    angle = roma.rotmat_geodesic_distance(resampled.poses, fine.poses)
    assert float(angle.max()) < 0.01  # slerp between 30 fps frames stays within 0.6° of the curve
    torch.testing.assert_close(resampled.transl, fine.transl, atol=1e-3, rtol=0)


def test_duration_and_fps(anny_star):
    motion = builtin_motion("walk", anny_star, fps=10, duration=1.0)
    assert motion.num_frames == 11 and motion.duration == pytest.approx(1.0)
    with pytest.raises(ValueError, match="fps"):
        builtin_motion("walk", anny_star, fps=0)
    with pytest.raises(ValueError, match="duration"):
        builtin_motion("walk", anny_star, duration=-1)

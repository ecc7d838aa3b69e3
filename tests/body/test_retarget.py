"""SMPL / SMPL-X axis-angle → Anny poses (monocloth_warp.body.retarget)."""

from __future__ import annotations

import itertools

import pytest
import roma
import torch

from monocloth_warp.body.retarget import TPOSE_DIRECTIONS, SmplRetarget, smpl_rotvecs
from monocloth_warp.body.rig import SEMANTIC_JOINTS, SEMANTIC_PARENTS


@pytest.fixture(scope="module")
def retarget(anny_rest64):
    return SmplRetarget(anny_rest64)


def _positions(body, pose):
    return body.skeleton.forward_kinematics(pose, body.rest_joints)[1]


def test_identity_smpl_pose_gives_a_t_pose(anny_rest64, retarget):
    body = anny_rest64
    joints = _positions(body, retarget.to_body(torch.zeros(1, 24, 3, dtype=torch.float64)))[0]
    for side, sign in (("left", 1.0), ("right", -1.0)):
        chain = [joints[body.data.bone(f"{side}_{j}")] for j in ("shoulder", "elbow", "wrist")]
        for a, b in itertools.pairwise(chain):
            direction = (b - a) / (b - a).norm()
            torch.testing.assert_close(
                direction, torch.tensor([sign, 0.0, 0.0], dtype=torch.float64), atol=1e-12, rtol=0
            )
        hip, knee = joints[body.data.bone(f"{side}_hip")], joints[body.data.bone(f"{side}_knee")]
        torch.testing.assert_close((knee - hip) / (knee - hip).norm(), torch.tensor([0.0, -1.0, 0.0]).double())
    # The arms moved from Anny's A-pose: the wrists rose to shoulder height.
    rest = body.rest_joints
    assert float(rest[body.data.bone("left_wrist"), 1]) < float(rest[body.data.bone("left_shoulder"), 1]) - 0.2


def test_round_trip_reproduces_segment_world_rotations(anny_rest64, retarget, gen):
    body = anny_rest64
    # A random Anny pose on every bone (twist bones included): only the segment bones must come back.
    pose = roma.rotvec_to_rotmat(0.4 * torch.randn(5, body.num_joints, 3, generator=gen, dtype=torch.float64))
    again = retarget.to_body(retarget.from_body(pose))
    segments = [body.data.bone(name, "segment") for name in SEMANTIC_JOINTS]
    want = body.skeleton.world_rotations(pose)[:, segments]
    got = body.skeleton.world_rotations(again)[:, segments]
    torch.testing.assert_close(got, want, atol=1e-10, rtol=0)


def test_segment_directions_are_the_t_pose_ones_turned_by_smpl(anny_rest64, retarget, gen):
    body = anny_rest64
    rotvec = 0.6 * torch.randn(4, 24, 3, generator=gen, dtype=torch.float64)
    joints = _positions(body, retarget.to_body(rotvec))
    # SMPL's world rotations, composed here independently of the module (axis-angle → matrix per joint).
    local = roma.rotvec_to_rotmat(rotvec)
    world = {"pelvis": local[:, 0]}
    for j, name in enumerate(SEMANTIC_JOINTS[1:], start=1):
        world[name] = world[SEMANTIC_PARENTS[name]] @ local[:, j]
    ends = {"left_hip": "left_knee", "left_knee": "left_ankle", "spine3": "neck", "left_shoulder": "left_elbow",
            "right_elbow": "right_wrist", "left_collar": "left_shoulder"}  # fmt: skip
    for name, end in ends.items():
        segment = joints[:, body.data.bone(end)] - joints[:, body.data.bone(name)]
        direction = torch.tensor(TPOSE_DIRECTIONS[name], dtype=torch.float64)
        torch.testing.assert_close(
            segment / segment.norm(dim=-1, keepdim=True), world[name] @ direction, atol=1e-10, rtol=0
        )


def test_layouts_agree_and_extra_joints_are_dropped(retarget, gen):
    rotvec = torch.randn(2, 55, 3, generator=gen, dtype=torch.float64)
    pose = retarget.to_body(rotvec)
    torch.testing.assert_close(retarget.to_body(rotvec[:, :24]), pose)
    torch.testing.assert_close(retarget.to_body(rotvec[:, :22]), pose)
    flat = smpl_rotvecs(rotvec[:, 0], rotvec[:, 1:24].reshape(2, 69))
    torch.testing.assert_close(flat, rotvec[:, :24])


def test_root_rotation_turns_the_whole_body(anny_rest64, retarget, gen):
    rotvec = torch.randn(3, 24, 3, generator=gen, dtype=torch.float64)
    root = roma.rotvec_to_rotmat(torch.randn(3, 3, generator=gen, dtype=torch.float64))
    turned = anny_rest64.skeleton.world_rotations(retarget.to_body(rotvec, root=root))
    plain = anny_rest64.skeleton.world_rotations(retarget.to_body(rotvec))
    torch.testing.assert_close(turned, root[:, None] @ plain, atol=1e-12, rtol=0)


def test_gradcheck(anny_rest64, retarget, gen):
    rotvec = (0.5 * torch.randn(2, 22, 3, generator=gen, dtype=torch.float64)).requires_grad_(True)
    names = ["root", "upperleg01.L", "upperleg02.L", "spine03", "upperarm01.R", "wrist.L", "neck01", "neck02"]
    picked = [anny_rest64.joint_index(n) for n in names]

    def f(r):
        return retarget.to_body(r)[:, picked]

    assert torch.autograd.gradcheck(f, (rotvec,), eps=1e-6, atol=1e-6)


def test_float32_and_batch_shape(retarget, gen):
    rotvec = torch.randn(7, 24, 3, generator=gen)
    pose = retarget.to_body(rotvec)
    assert pose.shape == (7, retarget.num_joints, 3, 3) and pose.dtype == torch.float32
    torch.testing.assert_close(pose.double(), retarget.to_body(rotvec.double()), atol=1e-5, rtol=0)


@pytest.mark.parametrize(
    "rotvec, message",
    [
        (
            torch.zeros(2, 23, 3),
            "expected [N, K, 3] axis-angle with K = 22 (body), 24 (SMPL) or 55 (SMPL-X), got [2, 23, 3]",
        ),
        (torch.zeros(2, 24), "got [2, 24]"),
        (torch.zeros(2, 24, 3, dtype=torch.int64), "rotvec"),
        (torch.full((1, 24, 3), float("nan")), "rotvec"),
    ],
)
def test_bad_inputs(retarget, rotvec, message):
    with pytest.raises((ValueError, TypeError)) as err:
        retarget.to_body(rotvec)
    assert message in str(err.value)
    if rotvec.dtype.is_floating_point and rotvec.isnan().any():
        assert "finite" in str(err.value) or "nan" in str(err.value).lower()


def test_bad_smpl_parameters_and_poses(retarget):
    with pytest.raises(ValueError, match=r"global_orient: expected \[N, 3\]"):
        smpl_rotvecs(torch.zeros(2, 4), torch.zeros(2, 69))
    with pytest.raises(ValueError, match=r"body_pose: expected \[2, 3·K\]"):
        smpl_rotvecs(torch.zeros(2, 3), torch.zeros(2, 68))
    with pytest.raises(ValueError, match=r"pose: expected \[N, 104, 3, 3\]"):
        retarget.from_body(torch.eye(3).expand(1, 24, 3, 3))


def test_smplx_joint_targets_from_the_users_model_file(tiny_subject, smplx_dir, smplx_cache, monkeypatch):
    import dataclasses

    from monocloth_warp.data import Body
    from monocloth_warp.training.retarget import joint_targets, smpl_motion

    from .conftest import synthetic_smplx_joints

    n, scale = len(tiny_subject), 2.0
    rot = roma.rotvec_to_rotmat(torch.tensor([0.2, -0.4, 0.1], dtype=torch.float64))
    similarity = torch.eye(4, dtype=torch.float64).repeat(n, 1, 1)
    similarity[:, :3, :3], similarity[:, :3, 3] = scale * rot, torch.tensor([0.4, 0.0, 2.0], dtype=torch.float64)
    transl = torch.linspace(0, 1, 3 * n, dtype=torch.float64).reshape(n, 3)
    poses = {"global_orient": torch.zeros(n, 3), "body_pose": torch.zeros(n, 63), "transl": transl}
    subject = dataclasses.replace(
        tiny_subject, poses={**poses, "body_to_world": similarity}, body=Body("smplx", {"betas": torch.zeros(10)})
    )
    motion = smpl_motion(subject)
    targets = joint_targets(subject, motion, model_path=str(smplx_dir))
    # T-pose joints of the synthetic model, moved by SMPL-X's translation and the metric similarity.
    rest = torch.as_tensor(synthetic_smplx_joints()[:22])
    expected = (rot @ (rest + transl[:, None])[..., None])[..., 0] + torch.tensor([0.2, 0.0, 1.0], dtype=torch.float64)
    torch.testing.assert_close(targets, expected, atol=1e-6, rtol=0)
    monkeypatch.delenv("MONOCLOTH_SMPLX_DIR", raising=False)
    assert joint_targets(subject, motion) is None  # no model file: no joint term
    smpl = dataclasses.replace(subject, body=Body("smpl", {}))
    assert joint_targets(smpl, motion, model_path=str(smplx_dir)) is None  # the SMPL hook

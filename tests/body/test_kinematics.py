"""Forward kinematics against smplx's, rotation helpers, and parent validation."""

from __future__ import annotations

import math

import pytest
import roma
import torch
from smplx.lbs import batch_rigid_transform

from monocloth_warp.body.kinematics import Skeleton, relative_bone_transforms, rotation_6d, slerp

from .conftest import SMPLX_PARENTS, synthetic_smplx_joints


def test_forward_kinematics_matches_smplx(device):
    g = torch.Generator().manual_seed(0)
    pose = roma.rotvec_to_rotmat(torch.randn(4, 55, 3, generator=g, dtype=torch.float64))
    joints = torch.from_numpy(synthetic_smplx_joints())
    skeleton = Skeleton(SMPLX_PARENTS, [str(j) for j in range(55)], device)
    rot, pos = skeleton.forward_kinematics(pose.to(device), joints.to(device))
    posed_joints, transforms = batch_rigid_transform(pose, joints.expand(4, -1, -1), torch.tensor(SMPLX_PARENTS))
    torch.testing.assert_close(pos.cpu(), posed_joints)
    rest_transforms = relative_bone_transforms(
        rot, pos, torch.eye(3, dtype=torch.float64, device=device), joints.to(device)
    )
    torch.testing.assert_close(rest_transforms.cpu(), transforms)
    torch.testing.assert_close(skeleton.world_rotations(pose.to(device)).cpu(), rot.cpu())


def test_translation_moves_everything():
    skeleton = Skeleton([-1, 0, 1], ["a", "b", "c"])
    joints = torch.tensor([[0.0, 0, 0], [0, 1, 0], [0, 2, 0]])
    pose = roma.rotvec_to_rotmat(torch.tensor([[[0.0, 0, math.pi / 2], [0, 0, 0], [0, 0, 0]]]))
    _, pos = skeleton.forward_kinematics(pose, joints, torch.tensor([[1.0, 0, 0]]))
    torch.testing.assert_close(pos[0], torch.tensor([[1.0, 0, 0], [0, 0, 0], [-1, 0, 0]]))


@pytest.mark.parametrize(
    "parents,match",
    [([0, 0], "root joint first"), ([-1, 2, 1], "listed before it"), ([-1, 0], "one per joint name")],
)
def test_bad_parents(parents, match):
    names = ["a", "b", "c"][: len(parents)] if match != "one per joint name" else ["a", "b", "c"]
    with pytest.raises(ValueError, match=match):
        Skeleton(parents, names)


def test_slerp_is_geodesic():
    axis = torch.tensor([0.3, -0.5, 0.8], dtype=torch.float64)
    axis = axis / axis.norm()
    r0 = roma.rotvec_to_rotmat(0.2 * axis)
    r1 = roma.rotvec_to_rotmat(1.4 * axis)
    t = torch.tensor([0.0, 0.25, 1.0], dtype=torch.float64)
    out = slerp(r0.expand(3, 3, 3), r1.expand(3, 3, 3), t)
    torch.testing.assert_close(out, roma.rotvec_to_rotmat(torch.stack([0.2 * axis, 0.5 * axis, 1.4 * axis])))


def test_rotation_6d_round_trip():
    rot = roma.random_rotmat(5, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    six = rotation_6d(rot)
    assert six.shape == (5, 6)
    torch.testing.assert_close(roma.special_gramschmidt(six.reshape(5, 3, 2)), rot)

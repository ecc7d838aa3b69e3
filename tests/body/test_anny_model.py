"""The Anny backend against Anny itself: frame, skinning, shapes, part labels, templates, bad input."""

from __future__ import annotations

import numpy as np
import pytest
import roma
import torch

from monocloth_warp.body import FACE, LEFT_HAND, RIGHT_HAND, anny_model
from monocloth_warp.kernels import skin_points


def _random_pose(body, batch: int, scale: float, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    rotvec = scale * torch.randn(batch, body.num_joints, 3, generator=g, dtype=torch.float64)
    transl = torch.randn(batch, 3, generator=g, dtype=torch.float64)
    return roma.rotvec_to_rotmat(rotvec).to(body.device, body.dtype), transl.to(body.device, body.dtype)


def _anny_world(vertices: torch.Tensor) -> np.ndarray:
    return vertices.detach().double().numpy() @ anny_model.ANNY_TO_WORLD.T


def test_rig_matches_anny(anny_star, anny_instance):
    assert anny_star.num_joints == 104 == len(anny_instance.bone_labels)
    assert anny_star.template.num_verts == 13718
    assert anny_star.template.faces.shape == (27420, 3)
    assert anny_star.template.skin_indices.shape == (13718, 9)
    assert anny_star.joint_names == tuple(anny_instance.bone_labels)
    assert anny_star.parents == tuple(anny_instance.bone_parents)
    torch.testing.assert_close(anny_star.template.skin_weights.sum(1), torch.ones(13718), atol=1e-6, rtol=0)


def test_world_frame(anny_star):
    """y up, facing +z, x toward the body's left, ~1.6 m tall (rest pose)."""
    rest = anny_star.forward(anny_star.identity_pose())[1][0]
    height = float(rest[:, 1].max() - rest[:, 1].min())
    assert 1.5 < height < 1.75
    joints = dict(zip(anny_star.joint_names, anny_star.rest_joints, strict=True))
    assert joints["head"][1] > joints["root"][1] > joints["foot.L"][1]  # y up
    assert joints["upperarm01.L"][0] > 0 > joints["upperarm01.R"][0]  # the body's left at +x
    assert joints["toe3-1.L"][2] > joints["foot.L"][2]  # toes point +z
    nose = rest[anny_star.template.part_labels == FACE][:, 2].max()
    back_of_head = rest[(rest[:, 1] > joints["head"][1])][:, 2].min()
    assert nose > back_of_head + 0.15  # the face looks +z


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["f64", "f32"])
def test_skin_points_reproduces_anny_forward(anny_rest64, anny_instance, device, dtype):
    """skin_points(template, bone_transforms) == Anny's own forward, for random poses (< 1e-5 m)."""
    body = anny_rest64.to(device, dtype)
    pose, transl = _random_pose(body, batch=3, scale=0.5, seed=1)
    bone_transforms, verts = body.forward(pose, transl=transl)
    tpl = body.template
    skinned, _ = skin_points(tpl.verts, bone_transforms, tpl.skin_weights, tpl.skin_indices)
    torch.testing.assert_close(skinned, verts, atol=0, rtol=0)
    rest = anny_rest64.rest_transforms(pose.cpu().double(), transl=transl.cpu().double())
    deltas = anny_model.to_anny_pose(anny_instance, rest, np.full(6, 0.5))
    with torch.no_grad():
        expected = _anny_world(anny_instance(pose_parameters=deltas)["vertices"])
    assert np.abs(skinned.detach().cpu().double().numpy() - expected).max() < 1e-5


def test_shapes_reproduce_anny_forward(anny_rest64, anny_instance):
    pose, transl = _random_pose(anny_rest64, batch=2, scale=0.3, seed=2)
    phenotypes = torch.rand(2, 6, generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    _, verts = anny_rest64.forward(pose, phenotypes, transl)
    rest = anny_rest64.rest_transforms(pose, phenotypes, transl)
    for b in range(2):
        values = phenotypes[b].numpy()
        deltas = anny_model.to_anny_pose(anny_instance, rest[b : b + 1], values)
        kwargs = dict(zip(anny_model.PHENOTYPES, values.tolist(), strict=True))
        with torch.no_grad():
            expected = _anny_world(anny_instance(pose_parameters=deltas, phenotype_kwargs=kwargs)["vertices"][0])
        assert np.abs(verts[b].numpy() - expected).max() < 1e-5


def test_star_template_is_anny_posed(anny_star, anny_instance):
    """The star template is Anny's own mesh in the canonical pose; skinning from it stays close to Anny's."""
    body = anny_star.to(dtype=torch.float64)
    tpl = body.template
    rest = body.rest_transforms(body.canonical_pose[None])
    deltas = anny_model.to_anny_pose(anny_instance, rest, np.full(6, 0.5))
    with torch.no_grad():
        expected = _anny_world(anny_instance(pose_parameters=deltas)["vertices"][0])
    assert np.abs(tpl.verts.numpy() - expected).max() < 1e-5
    bone_transforms, verts = body.forward(body.canonical_pose[None])
    torch.testing.assert_close(bone_transforms[0], torch.eye(4, dtype=torch.float64).expand(104, 4, 4))
    torch.testing.assert_close(verts[0], tpl.verts)
    # Re-resting the rig in the star pose moves skinned vertices by millimetres only, near hips and shoulders.
    pose, transl = _random_pose(body, batch=2, scale=0.3, seed=4)
    _, verts = body.forward(pose, transl=transl)
    deltas = anny_model.to_anny_pose(anny_instance, body.rest_transforms(pose, transl=transl), np.full(6, 0.5))
    with torch.no_grad():
        anny_verts = _anny_world(anny_instance(pose_parameters=deltas)["vertices"])
    gap = np.linalg.norm(verts.numpy() - anny_verts, axis=-1)
    assert gap.max() < 0.02 and np.median(gap) < 1e-3


def test_star_pose_separates_limbs(anny_star):
    joints = dict(zip(anny_star.joint_names, anny_star.canonical_joints, strict=True))
    feet_apart = float(joints["foot.L"][0] - joints["foot.R"][0])
    assert feet_apart > 0.5  # legs abducted 15° each
    arm = joints["lowerarm01.L"] - joints["upperarm01.L"]
    elevation = np.degrees(np.arctan2(float(arm[1]), float(arm[0])))
    assert abs(elevation + 30.0) < 0.5


def test_part_labels(anny_star):
    """Hands are the vertices beyond the wrists; the face is the front of the head."""
    tpl = anny_star.template
    rest = anny_star.forward(anny_star.identity_pose())[1][0]
    joints = dict(zip(anny_star.joint_names, anny_star.rest_joints, strict=True))
    for side, label in (("L", LEFT_HAND), ("R", RIGHT_HAND)):
        wrist, elbow = joints[f"wrist.{side}"], joints[f"lowerarm01.{side}"]
        axis = (wrist - elbow) / torch.linalg.norm(wrist - elbow)
        beyond = (rest - wrist) @ axis
        near_arm = torch.linalg.norm(rest - wrist, dim=1) < 0.3
        hand = tpl.part_labels == label
        assert beyond[hand].min() > -0.01  # no hand vertex behind the wrist
        assert bool(hand[near_arm & (beyond > 0.02)].all())  # every vertex 2 cm past the wrist is hand
        assert int(hand.sum()) == 1609
    face = tpl.part_labels == FACE
    head_joint = joints["head"]
    assert bool((rest[face][:, 2] > head_joint[2]).all())  # all in front of the head joint
    neck = [anny_star.joint_index(n) for n in ("neck01", "neck02", "neck03")]
    assert not bool(tpl.bone_region(neck)[face].any())  # none on the neck
    head_region = (rest[:, 1] > head_joint[1]) & (torch.linalg.norm(rest[:, [0, 2]] - head_joint[[0, 2]], dim=1) < 0.15)
    nose = torch.argmax(torch.where(head_region, rest[:, 2], -torch.inf))
    assert bool(face[nose])
    back = torch.argmin(torch.where(head_region, rest[:, 2], torch.inf))
    top = torch.argmax(torch.where(head_region, rest[:, 1], -torch.inf))
    assert not bool(face[back]) and not bool(face[top])  # scalp and back of the head are body


def test_bone_regions_partition_the_template(anny_star):
    tpl = anny_star.template
    regions = torch.stack([tpl.bone_region([j]) for j in range(anny_star.num_joints)])
    assert bool((regions.sum(0) == 1).all())
    hand_bones = [
        j
        for j, n in enumerate(anny_star.joint_names)
        if n.endswith(".L") and n.startswith(("finger", "metacarpal", "wrist"))
    ]
    hand = tpl.part_mask("left_hand")
    assert float(tpl.bone_region(hand_bones)[hand].double().mean()) > 0.95


def test_upsampled_template(anny_star):
    base, up = anny_star.template, anny_star.upsampled
    assert anny_star.upsample_steps == 1 and abs(up.num_verts - 50_000) < 10_000
    assert up.faces.shape[0] == 4 * base.faces.shape[0]
    # Euler characteristic is preserved by subdivision.
    euler = base.num_verts - base.edges.shape[0] + base.faces.shape[0]
    assert up.num_verts - up.edges.shape[0] + up.faces.shape[0] == euler
    torch.testing.assert_close(up.verts[: base.num_verts], base.verts)  # base vertices come first, unmoved
    torch.testing.assert_close(up.part_labels[: base.num_verts], base.part_labels)
    torch.testing.assert_close(up.skin_weights.sum(1), torch.ones(up.num_verts), atol=1e-6, rtol=0)
    assert up.skin_indices.shape[1] == 9
    # New vertices lie near the midpoints of base edges (the canonical pose bends them by under 2 mm).
    a, b = up.edges[:, 0], up.edges[:, 1]
    assert float(torch.linalg.norm(up.verts[a] - up.verts[b], dim=1).max()) < 0.6 * float(
        torch.linalg.norm(base.verts[base.edges[:, 0]] - base.verts[base.edges[:, 1]], dim=1).max()
    )
    for part in ("face", "left_hand", "right_hand"):
        ratio = float(up.part_mask(part).sum()) / float(base.part_mask(part).sum())
        assert 3.0 < ratio < 4.5


def test_upsampled_forward_matches_skinning(anny_star, device):
    body = anny_star.to(device)
    pose, transl = _random_pose(body, batch=2, scale=0.3, seed=5)
    bone_transforms, verts = body.forward(pose, transl=transl, upsampled=True)
    tpl = body.upsampled
    expected, _ = skin_points(tpl.verts, bone_transforms, tpl.skin_weights, tpl.skin_indices)
    torch.testing.assert_close(verts, expected, atol=0, rtol=0)
    base_verts = body.forward(pose, transl=transl)[1]
    torch.testing.assert_close(verts[:, : body.template.num_verts], base_verts, atol=1e-5, rtol=0)


def test_shape_paths_agree(anny_star):
    """The default shape given explicitly equals the precomputed default (base and upsampled)."""
    pose, transl = _random_pose(anny_star, batch=2, scale=0.2, seed=6)
    for upsampled in (False, True):
        t0, v0 = anny_star.forward(pose, None, transl, upsampled=upsampled)
        t1, v1 = anny_star.forward(pose, anny_star.default_shape[None], transl, upsampled=upsampled)
        torch.testing.assert_close(t1, t0, atol=2e-6, rtol=0)
        torch.testing.assert_close(v1, v0, atol=2e-6, rtol=0)
    taller = anny_star.canonical_verts(anny_star.shape_from_named({"height": 1.0}))
    shorter = anny_star.canonical_verts(anny_star.shape_from_named({"height": 0.0}))
    assert float(np.ptp(taller[0, :, 1].numpy())) > float(np.ptp(shorter[0, :, 1].numpy())) + 0.1


def test_posed_bones_are_forwards_without_the_mesh(anny_star):
    """posed_bones gives forward's bone transforms and the posed joints, for the default shape and another."""
    pose, transl = _random_pose(anny_star, batch=2, scale=0.2, seed=8)
    for shape in (None, anny_star.shape_from_named({"height": 0.8})):
        transforms, joints = anny_star.posed_bones(pose, shape, transl)
        assert torch.equal(transforms, anny_star.forward(pose, shape, transl).bone_transforms)
        assert torch.equal(joints, anny_star.joints(pose, shape, transl))


def test_gradients_flow(anny_star):
    pose, transl = _random_pose(anny_star, batch=1, scale=0.2, seed=7)
    rotvec = roma.rotmat_to_rotvec(pose).requires_grad_()
    shape = anny_star.default_shape[None].clone().requires_grad_()
    transl.requires_grad_()
    _, verts = anny_star.forward(roma.rotvec_to_rotmat(rotvec), shape, transl, upsampled=True)
    verts.square().sum().backward()
    for name, t in (("pose", rotvec), ("shape", shape), ("transl", transl)):
        assert t.grad is not None and bool(torch.isfinite(t.grad).all()) and float(t.grad.abs().sum()) > 0, name


def test_pose_feature(anny_star):
    assert len(anny_star.pose_feature_joints) == 21
    feature = anny_star.pose_feature(anny_star.identity_pose(2))
    assert feature.shape == (2, 126)
    torch.testing.assert_close(feature, torch.tensor([1.0, 0, 0, 1, 0, 0]).repeat(2, 21))
    # A bend spread over a segment's two bones is one rotation of that joint's feature.
    bend = roma.rotvec_to_rotmat(torch.tensor([0.3, 0.0, 0.0]))
    pose = anny_star.pose_from_named({"lowerleg01.L": bend, "lowerleg02.L": bend})
    feature = anny_star.pose_feature(pose).reshape(21, 3, 2)
    knee = anny_star.pose_feature_joints.index("left_knee")
    torch.testing.assert_close(feature[knee], (bend @ bend)[:, :2])
    others = [j for j in range(21) if j != knee]
    torch.testing.assert_close(feature[others], torch.eye(3)[:, :2].expand(20, 3, 2))


def test_bad_inputs(anny_star, load_anny):
    body = anny_star
    pose = body.identity_pose(2)
    with pytest.raises(ValueError, match="axis-angle"):
        body.forward(torch.zeros(2, body.num_joints, 3))
    with pytest.raises(ValueError, match=r"pose: expected shape \[B, J, 3, 3\] with J=104"):
        body.forward(pose[:, :50])
    with pytest.raises(ValueError, match="pose: expected finite values"):
        body.forward(torch.full_like(pose, float("nan")))
    with pytest.raises(ValueError, match="not a rotation matrix"):
        body.forward(2.0 * pose)
    with pytest.raises(ValueError, match=r"transl: expected shape \[B, 3\]"):
        body.forward(pose, transl=torch.zeros(3, 3))
    with pytest.raises(ValueError, match=r"weight = 1\.5 .* outside"):
        body.forward(pose, body.shape_from_named({"weight": 1.5}))
    with pytest.raises(ValueError, match="shape: expected finite values"):
        body.forward(pose, torch.full((2, 6), float("nan")))
    with pytest.raises(ValueError, match=r"shape: expected \[B, 6\]"):
        body.forward(pose, torch.full((3, 6), 0.5))
    with pytest.raises(TypeError, match="expected float32 on cpu like the body model"):
        body.forward(pose.double())
    with pytest.raises(ValueError, match=r"unknown joint name 'upperleg01\.X'.*did you mean"):
        body.pose_from_named({"upperleg01.X": torch.eye(3)})
    with pytest.raises(ValueError, match="unknown shape parameter"):
        body.shape_from_named({"hight": 0.5})
    with pytest.raises(ValueError, match=r"phenotype: age = 2\.0 is outside"):
        load_anny(phenotype={"age": 2.0})
    with pytest.raises(ValueError, match="phenotype: unknown names"):
        load_anny(phenotype={"race": 0.5})
    with pytest.raises(ValueError, match="canonical"):
        load_anny(canonical="t-pose")

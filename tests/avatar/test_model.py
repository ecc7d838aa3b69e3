"""The Gaussian avatar: its template, canonical attributes, cloth set, posing, rendering and file."""

from __future__ import annotations

import pytest
import torch

from monocloth_warp.avatar import AvatarConfig, GaussianAvatar, render, template_from_body
from monocloth_warp.avatar.closim import CloSim, CloSimConfig
from monocloth_warp.avatar.io import VERSION, avatar_file, load_avatar
from monocloth_warp.avatar.posing import rotate_quats, vertex_normals

SMALL = AvatarConfig(triplane_resolution=16, closim=CloSimConfig(hidden=8, mlp_hidden=8))


@pytest.fixture
def avatar(template):
    torch.manual_seed(0)
    return GaussianAvatar(template, SMALL)


def front_camera(size: int):
    K = torch.tensor([[1.3 * size, 0.0, size / 2], [0.0, 1.3 * size, size / 2], [0.0, 0.0, 1.0]])[None]
    # Camera at z = +2.6 looking back at the body's front (OpenCV): x = world x, y = −world y, z = −world z.
    view = torch.eye(4)
    view[:3, :3] = torch.diag(torch.tensor([1.0, -1.0, -1.0]))
    view[:3, 3] = torch.tensor([0.0, 0.2, 2.6])
    return view[None], K


def test_template_from_body(anny_star, template):
    assert template.num_verts == anny_star.template.num_verts
    assert template.feature_influence.shape == (template.num_verts, 21)
    total = template.feature_influence.sum(1)
    assert torch.all(total <= 1 + 1e-5) and (total > 0.5).float().mean() > 0.99
    # Hands are driven by the wrists: a hand vertex hears its own wrist most.
    left = template.part_mask("left_hand")
    wrist = anny_star.pose_feature_joints.index("left_wrist")
    assert (template.feature_influence[left].argmax(1) == wrist).float().mean() > 0.9
    up = template_from_body(anny_star)
    assert up.num_verts == anny_star.upsampled.num_verts and up.edges.shape[0] > 2.9 * up.num_verts


def test_canonical_pose_leaves_gaussians_in_place(anny_star, avatar):
    bt, _ = anny_star.forward(anny_star.canonical_pose[None])
    torch.testing.assert_close(bt, torch.eye(4).expand_as(bt), atol=1e-5, rtol=0)
    g = avatar.posed(bt)
    torch.testing.assert_close(g.means, avatar.canonical_positions(), atol=1e-5, rtol=0)
    torch.testing.assert_close(
        torch.nn.functional.normalize(g.quats, dim=-1)[:, 0].abs(), torch.ones(avatar.num_gaussians), atol=1e-5, rtol=0
    )
    assert g.scales.shape == (avatar.num_gaussians, 3) and torch.all(g.opacities > 0.9)


def test_posed_orientations_follow_the_bones(anny_star, avatar):
    pose = anny_star.identity_pose(1)
    elbow = anny_star.data.bone("left_elbow")
    pose[0, elbow] = torch.tensor([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    bt, _ = anny_star.forward(pose)
    g = avatar.posed(bt)
    hand = avatar.part_mask("left_hand")
    # Hand Gaussians' orientations rotate with the forearm (rigidly skinned there): q ⊗ identity = q(R).
    lin = bt[0, avatar.t_skin_indices[hand, 0], :3, :3]
    expected = rotate_quats(lin, torch.tensor([1.0, 0.0, 0.0, 0.0]).expand(int(hand.sum()), 4))
    agree = (g.quats[hand] * expected).sum(-1).abs()
    assert (agree > 0.999).float().mean() > 0.8


def test_cloth_set_builds_the_garment_graph(avatar):
    y = avatar.t_verts[:, 1]
    mask = (y > 0.0) & (y < 0.3)
    avatar.set_cloth(mask)
    n = int(mask.sum())
    assert avatar.cloth_edges.max() < n and avatar.cloth_faces.max() < n
    inside = avatar.t_edges[mask[avatar.t_edges].all(1)]
    assert avatar.cloth_edges.shape[0] == inside.shape[0]
    assert not (avatar.part_mask("body") & mask).any()


def test_render_channels(anny_star, avatar):
    bt, _ = anny_star.forward(anny_star.canonical_pose[None])
    g = avatar.posed(bt)
    view, K = front_camera(48)
    out = render(g, view, K, 48, 48, torch.ones(3))
    assert out.rgb.shape == (1, 48, 48, 3) and out.normal.shape == (1, 48, 48, 3)
    assert out.alpha.max() > 0.9 and out.alpha.min() < 0.1  # the body covers part of the image
    centre = out.alpha[0, 20:28, 20:28, 0] > 0.9
    # Seen from the front, normals point at the camera (camera-frame z < 0).
    assert (out.normal[0, 20:28, 20:28, 2][centre] < 0).float().mean() > 0.8
    rgb_only = render(g, view, K, 48, 48, torch.ones(3), channels="rgb")
    torch.testing.assert_close(rgb_only.rgb, out.rgb, atol=1e-5, rtol=0)


def test_vertex_normals_of_a_tetrahedron():
    verts = torch.tensor([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    faces = torch.tensor([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    n = vertex_normals(verts, faces)
    torch.testing.assert_close(n[0], -torch.ones(3) / 3**0.5)
    assert torch.allclose(n.norm(dim=1), torch.ones(4))


def test_avatar_file_round_trip(tmp_path, avatar):
    avatar.set_cloth(avatar.t_verts[:, 1] > 0.2)
    with torch.no_grad():
        avatar.color.normal_()
    path = tmp_path / "a.pt"
    torch.save(avatar_file(avatar, "anny", {"canonical": "star"}, {"name": "x", "fps": 30.0}), path)
    loaded, info = load_avatar(path)
    assert info["body"] == {"model": "anny", "options": {"canonical": "star"}}
    for (k, a), (_, b) in zip(avatar.state_dict().items(), loaded.state_dict().items(), strict=True):
        assert torch.equal(a, b), k
    assert loaded.config == avatar.config


def test_avatar_file_round_trip_with_the_closim_extensions(tmp_path, template):
    import dataclasses

    closim = CloSimConfig(hidden=8, mlp_hidden=8, root_motion=True, motion_basis=3, motion_hidden=4)
    avatar = GaussianAvatar(template, dataclasses.replace(SMALL, closim=closim))
    path = tmp_path / "a.pt"
    torch.save(avatar_file(avatar, "anny", {}, {"name": "x", "fps": 30.0}), path)
    loaded, _ = load_avatar(path)
    assert loaded.config.closim == closim
    for (k, a), (_, b) in zip(avatar.state_dict().items(), loaded.state_dict().items(), strict=True):
        assert torch.equal(a, b), k
    # A file written before the options holds no such keys: the paper's CloSim.
    data = torch.load(path, weights_only=False)
    for key in ("root_motion", "motion_basis", "motion_hidden"):
        del data["config"]["closim"][key]
    assert CloSimConfig(**data["config"]["closim"]) == CloSimConfig(hidden=8, mlp_hidden=8)


def test_avatar_file_errors(tmp_path, avatar):
    with pytest.raises(FileNotFoundError, match="no such avatar file"):
        load_avatar(tmp_path / "missing.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a file")
    with pytest.raises(ValueError, match="not an avatar file"):
        load_avatar(tmp_path / "junk.pt")
    torch.save({"format": "something-else"}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not a monocloth avatar file"):
        load_avatar(tmp_path / "other.pt")
    data = avatar_file(avatar, "anny", {}, {})
    data["version"] = VERSION + 1
    torch.save(data, tmp_path / "future.pt")
    with pytest.raises(ValueError, match=rf"version {VERSION + 1}; this monocloth_warp reads versions"):
        load_avatar(tmp_path / "future.pt")


def test_drive_frame_with_cloth_and_hidden_state(anny_star, avatar):
    from monocloth_warp.avatar.drive import drive_frame, window_indices

    assert window_indices(0, 3, 10) == [0, 0, 3] and window_indices(8, 3, 10) == [5, 8, 9]
    avatar.set_cloth((avatar.t_verts[:, 1] > 0.0) & (avatar.t_verts[:, 1] < 0.3))
    pose = anny_star.identity_pose(3)
    frame = drive_frame(avatar, anny_star, pose, pose[:1], torch.zeros(1, 3), 0.5)
    n_cloth = int(avatar.cloth.sum())
    assert frame.offsets.shape == (3, n_cloth, 7) and frame.hidden.shape[0] == n_cloth
    assert frame.gaussians.means.shape == (avatar.num_gaussians, 3)
    again = drive_frame(avatar, anny_star, pose, pose[:1], torch.zeros(1, 3), 0.5, hidden=frame.hidden)
    assert not torch.equal(again.offsets, frame.offsets)  # the recurrent state carries over
    lbs_only = drive_frame(avatar, anny_star, pose, pose[:1], torch.zeros(1, 3), 0.5, use_closim=False)
    assert lbs_only.offsets is None


def test_drive_frame_feeds_the_roots_motion_to_closim(anny_star, template):
    import dataclasses

    from monocloth_warp.avatar.drive import drive_frame

    torch.manual_seed(0)
    closim = CloSimConfig(hidden=16, mlp_hidden=16, init_scale=1.0, root_motion=True)
    avatar = GaussianAvatar(template, dataclasses.replace(SMALL, closim=closim))
    avatar.set_cloth((avatar.t_verts[:, 1] > 0.0) & (avatar.t_verts[:, 1] < 0.3))
    pose, still = anny_star.identity_pose(3), torch.zeros(3, 3)
    with torch.no_grad():
        base = drive_frame(avatar, anny_star, pose, pose[1:2], still[1:2], 0.5, window_transl=still)
        # The whole window moved somewhere else: nothing moves relative to the centre frame.
        shifted = drive_frame(avatar, anny_star, pose, pose[1:2], still[1:2], 0.5,
                              window_transl=still + torch.tensor([0.3, 0.0, -1.0]))  # fmt: skip
        steps = torch.tensor([[0.0, 0.0, -0.2], [0.0, 0.0, 0.0], [0.0, 0.0, 0.2]])
        walking = drive_frame(avatar, anny_star, pose, pose[1:2], still[1:2], 0.5, window_transl=steps)
    torch.testing.assert_close(shifted.offsets, base.offsets)
    assert not torch.allclose(walking.offsets, base.offsets)
    with pytest.raises(ValueError, match=r"window_transl: expected the window's root translations \[3, 3\]"):
        drive_frame(avatar, anny_star, pose, pose[1:2], still[1:2], 0.5)
    # The paper's input ignores the window's translations.
    avatar.closim = CloSim(CloSimConfig(hidden=16, mlp_hidden=16))
    with torch.no_grad():
        a = drive_frame(avatar, anny_star, pose, pose[1:2], still[1:2], 0.5)
        b = drive_frame(avatar, anny_star, pose, pose[1:2], still[1:2], 0.5, window_transl=torch.randn(3, 3))
    torch.testing.assert_close(a.offsets, b.offsets)


def test_split_first_layers_are_the_concatenated_formulation(template):
    """The body offsets' and the classifier's first layers (computed as a sum of two products) and CloSim
    on the avatar's cloth graph against the concatenated inputs they replace: float64, every gradient."""
    from monocloth_warp.avatar.closim import forward_as_written, from_rest, pose_features
    from monocloth_warp.avatar.model import _positional_encoding
    from monocloth_warp.body.kinematics import rotation_6d

    torch.manual_seed(0)
    avatar = GaussianAvatar(template, SMALL).double()
    with torch.no_grad():  # random weights, biases included: no fold may hide behind a zero
        for p in avatar.parameters():
            p.add_(0.2 * torch.randn_like(p))
    avatar.set_cloth((avatar.t_verts[:, 1] > 0.0) & (avatar.t_verts[:, 1] < 0.3))
    q, _ = torch.linalg.qr(torch.randn(3, 21, 3, 3, dtype=torch.float64))
    joints = rotation_6d(q * torch.linalg.det(q)[..., None, None].sign()).requires_grad_()
    features = avatar.canonical_features()
    index = avatar.cloth_index

    def as_concatenated():
        feat_pose = pose_features(joints[1:2], avatar.t_feature_influence)[0]
        body = avatar.body_mlp(torch.cat([features, feat_pose], dim=1)) * (~avatar.cloth)[:, None]
        logits = avatar.classifier(torch.cat([features, _positional_encoding(avatar.t_verts)], dim=1))[:, 0]
        influence = avatar.t_feature_influence[index]
        offsets, _ = forward_as_written(
            avatar.closim, features[index], from_rest(joints), influence, avatar.cloth_edges
        )
        return body, logits, offsets

    def as_computed():
        offsets, _ = avatar.cloth_offsets(joints, features)
        return avatar.body_offsets(joints[1], features), avatar.cloth_logits(features), offsets

    leaves = [joints, *avatar.parameters()]
    results = []
    for forward in (as_concatenated, as_computed):
        outputs = forward()
        gen = torch.Generator().manual_seed(1)
        cotangents = [torch.randn(o.shape, generator=gen, dtype=o.dtype) for o in outputs]
        grads = torch.autograd.grad(outputs, leaves, cotangents, allow_unused=True, retain_graph=True)
        results.append((outputs, grads))
    (theirs, their_grads), (ours, our_grads) = results
    for a, b in zip([*ours, *our_grads], [*theirs, *their_grads], strict=True):
        if b is None:
            assert a is None or not a.any()
        else:
            torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12)


def test_triplane_product_is_grid_sample():
    """The CPU triplane's sparse product against ``grid_sample`` (:func:`sample_planes`), float64: values and
    the planes' gradient, points inside, on the border and outside the box (clamped)."""
    from monocloth_warp.avatar.triplane import Triplane, sample_planes

    torch.manual_seed(0)
    plane = Triplane(torch.tensor([-1.0, -0.5, 0.0]), torch.tensor([1.0, 1.5, 0.5]), channels=4, resolution=9).double()
    points = torch.cat([torch.rand(50, 3) * 2.4 - 1.2, torch.tensor([[1.0, 1.5, 0.5], [-1.0, -0.5, 0.0]])]).double()
    cotangent = torch.randn(points.shape[0], 12, dtype=torch.float64)
    ours = plane(points)
    theirs = sample_planes(plane.planes, points, plane.bounds_min, plane.bounds_max)
    torch.testing.assert_close(ours, theirs, rtol=1e-12, atol=1e-12)
    (g_ours,) = torch.autograd.grad(ours, plane.texels, cotangent)
    (g_theirs,) = torch.autograd.grad(theirs, plane.texels, cotangent)
    torch.testing.assert_close(g_ours, g_theirs, rtol=1e-12, atol=1e-12)
    assert plane(points) is not ours and plane._matrix[0] is points  # the matrix is kept for the same points
    moved = points + 0.01
    torch.testing.assert_close(plane(moved), sample_planes(plane.planes, moved, plane.bounds_min, plane.bounds_max))


def test_triplane_state_dict_keeps_the_file_layout():
    """The planes are learned channel-last (``texels [3, R, R, C]``) but saved and loaded as the avatar file's
    ``planes [3, C, R, R]``: a state dict of contiguous planes (files written before) loads to the same features."""
    from monocloth_warp.avatar.triplane import Triplane

    torch.manual_seed(1)
    box = (torch.tensor([-1.0, -0.5, 0.0]), torch.tensor([1.0, 1.5, 0.5]))
    plane = Triplane(*box, channels=4, resolution=9)
    state = plane.state_dict()
    assert set(state) == {"planes", "bounds_min", "bounds_max"} and state["planes"].shape == (3, 4, 9, 9)
    assert plane.texels.is_contiguous() and plane.texels.shape == (3, 9, 9, 4)
    old = {**state, "planes": state["planes"].contiguous()}  # as a file of the earlier layout holds it
    other = Triplane(*box, channels=4, resolution=9)
    other.load_state_dict(old)
    points = torch.rand(20, 3)
    torch.testing.assert_close(other(points), plane(points), rtol=0, atol=0)
    assert other.texels.is_contiguous()


def test_a_triplane_with_its_matrix_copies_and_pickles(tmp_path):
    """The CPU triplane's cached sparse matrix is left out of copies and pickles (torch cannot copy a CSR
    tensor's storage): the copy samples the same features, building its own matrix."""
    import copy
    import pickle

    from monocloth_warp.avatar.triplane import Triplane

    torch.manual_seed(0)
    plane = Triplane(torch.tensor([-1.0, -1.0, -1.0]), torch.tensor([1.0, 1.0, 1.0]), channels=2, resolution=5)
    points = torch.rand(20, 3) * 2 - 1
    want = plane(points)
    assert plane._matrix is not None
    for clone in (copy.deepcopy(plane), pickle.loads(pickle.dumps(plane))):
        assert clone._matrix is None
        torch.testing.assert_close(clone(points), want, rtol=0, atol=0)
    torch.save(plane, tmp_path / "plane.pt")
    assert plane._matrix is not None  # the original keeps its matrix


def test_feature_products_in_bfloat16_follow_the_float32_ones(template, monkeypatch):
    """``model.avatar.matmul = "bfloat16"`` on the CPU: the cloth classifier's logits and the body offsets (and
    their gradients) within bfloat16's precision of float32's, not equal to them; float32 is exactly today's
    ``addmm`` of the unsplit layer; ``auto`` follows the CPU; a bad value is refused by name."""
    import monocloth_warp.avatar.model as model_module

    torch.manual_seed(0)
    avatar = GaussianAvatar(template, AvatarConfig())
    with torch.no_grad():
        avatar.body_mlp[-1].weight.normal_(0.0, 0.5)  # offsets of a trained size (they start near zero)
    joint_6d = torch.randn(21, 6) * 0.3
    results = {}
    for matmul in ("float32", "bfloat16"):
        avatar.config = AvatarConfig(matmul=matmul)
        features = avatar.canonical_features()
        logits, offsets = avatar.cloth_logits(features), avatar.body_offsets(joint_6d, features)
        params = [avatar.classifier[0].weight, avatar.body_mlp[0].weight, avatar.triplane.texels]
        grads = torch.autograd.grad(logits.square().sum() + offsets.square().sum(), params)
        results[matmul] = (logits.detach(), offsets.detach(), grads)
    (l32, o32, g32), (l16, o16, g16) = results["float32"], results["bfloat16"]
    features = avatar.canonical_features().detach()
    first = avatar.classifier[0]
    width = features.shape[1]
    encoded = torch.nn.functional.linear(model_module._positional_encoding(avatar.t_verts), first.weight[:, width:])
    unsplit = avatar.classifier[1:](features @ first.weight[:, :width].t() + encoded + first.bias)[:, 0]
    torch.testing.assert_close(l32, unsplit.detach(), rtol=1e-5, atol=1e-5)
    for a, b in ((l16, l32), (o16, o32), *zip(g16, g32, strict=True)):
        rel = float((a - b).norm() / b.norm())
        assert 0 < rel < 2e-2  # bfloat16's three digits, and not the float32 path
    import monocloth_warp.avatar.closim as closim_module

    for native in (True, False):
        monkeypatch.setattr(closim_module, "native_bfloat16", lambda native=native: native)
        assert AvatarConfig(matmul="auto").low_precision() is native
    assert AvatarConfig(matmul="bfloat16").low_precision() and not AvatarConfig().low_precision()
    with pytest.raises(ValueError, match=r"model\.avatar\.matmul: expected one of"):
        AvatarConfig(matmul="half")

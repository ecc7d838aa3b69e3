"""Per-frame pose corrections and test-time pose fitting (monocloth_warp.body.refine)."""

from __future__ import annotations

import pytest
import roma
import torch

from monocloth_warp.body import rig
from monocloth_warp.body.refine import FittedPoses, PoseCorrections, PoseFitConfig, fit_poses, knot_basis


def random_poses(frames: int, joints: int, gen: torch.Generator, scale: float = 0.4, dtype=torch.float32):
    rotvec = scale * torch.randn(frames, joints, 3, generator=gen, dtype=torch.float64)
    return roma.rotvec_to_rotmat(rotvec).to(dtype), torch.randn(frames, 3, generator=gen, dtype=torch.float64).to(dtype)


@pytest.fixture(scope="module")
def anny(anny_star):
    return anny_star


def perturbed(body, gen: torch.Generator, frames: int = 2, noise: float = 0.08, shift: float = 0.03):
    """True poses of the body joints, and estimates off by ``noise`` rad per body joint and ``shift`` m."""
    joints = [body.data.bone(name) for name in rig.SEMANTIC_JOINTS]
    device = body.device
    true = body.identity_pose(frames)
    true[:, joints] = roma.rotvec_to_rotmat(0.3 * torch.randn(frames, len(joints), 3, generator=gen)).to(device)
    true_transl = torch.tensor([[0.0, 0.9, 0.0]], device=device).repeat(frames, 1)
    estimate = true.clone()
    noise_rotation = roma.rotvec_to_rotmat(noise * torch.randn(frames, len(joints), 3, generator=gen)).to(device)
    estimate[:, joints] = noise_rotation @ true[:, joints]
    estimate_transl = true_transl + shift * torch.randn(frames, 3, generator=gen).to(device)
    return joints, (true, true_transl), (estimate, estimate_transl)


# ----------------------------------------------------------------------------------- the module


def test_identity_at_init(device, dtype, gen):
    pose, transl = random_poses(5, 7, gen, dtype=dtype)
    corrections = PoseCorrections(pose.to(device), transl.to(device), [0, 3, 5])
    out_pose, out_transl = corrections([4, 0, 2])
    assert out_pose.dtype == dtype and out_pose.device.type == device.type
    assert torch.equal(out_pose.cpu(), pose[[4, 0, 2]])
    assert torch.equal(out_transl.cpu(), transl[[4, 0, 2]])
    assert corrections.regularizer(smoothness=1.0).item() == 0.0
    every_pose, _ = corrections()
    assert every_pose.shape == (5, 7, 3, 3)


def test_corrections_compose_on_the_left_of_the_chosen_joints(device, gen):
    pose, transl = random_poses(4, 6, gen, dtype=torch.float64)
    corrections = PoseCorrections(pose.to(device), transl.to(device), [1, 4])
    delta = 0.2 * torch.randn(4, 2, 3, generator=gen, dtype=torch.float64)
    shift = torch.randn(4, 3, generator=gen, dtype=torch.float64)
    with torch.no_grad():
        corrections.rotations.copy_(delta)
        corrections.translations.copy_(shift)
    out_pose, out_transl = (t.cpu() for t in corrections(torch.tensor([2, 3])))
    expected = pose[[2, 3]].clone()
    expected[:, [1, 4]] = roma.rotvec_to_rotmat(delta[[2, 3]]) @ expected[:, [1, 4]]
    torch.testing.assert_close(out_pose, expected, rtol=0, atol=1e-12)
    torch.testing.assert_close(out_transl, transl[[2, 3]] + shift[[2, 3]], rtol=0, atol=1e-12)


def test_gradcheck_of_corrected_pose(gen):
    pose, transl = random_poses(3, 4, gen, dtype=torch.float64)
    corrections = PoseCorrections(pose, transl, [0, 2])
    index = corrections.check_frames([2, 0])
    rot = 0.3 * torch.randn(2, 2, 3, generator=gen, dtype=torch.float64)
    tra = torch.randn(2, 3, generator=gen, dtype=torch.float64)
    rot.requires_grad_(True)
    tra.requires_grad_(True)
    assert torch.autograd.gradcheck(lambda r, t: corrections.compose(index, r, t), (rot, tra))


def test_knot_basis_interpolates_linearly_between_knots():
    basis = knot_basis(10, 4)  # knots at frames 0, 4, 8, 12
    assert basis.shape == (10, 4) and torch.allclose(basis.sum(1), torch.ones(10, dtype=torch.float64))
    assert torch.equal(basis[[0, 4, 8]], torch.eye(4, dtype=torch.float64)[:3])
    assert basis[6].tolist() == [0.0, 0.5, 0.5, 0.0] and basis[9].tolist() == [0.0, 0.0, 0.75, 0.25]
    assert knot_basis(9, 4).shape == (9, 3) and knot_basis(1, 4).tolist() == [[1.0]]
    assert torch.equal(knot_basis(5, 1), torch.eye(5, dtype=torch.float64))


def test_knotted_corrections_interpolate_and_train_their_two_knots(device, gen):
    pose, transl = random_poses(10, 6, gen, dtype=torch.float64)
    corrections = PoseCorrections(pose.to(device), transl.to(device), [1, 4], knot_spacing=4)
    assert corrections.rotations.shape == (4, 2, 3) and corrections.translations.shape == (4, 3)
    assert corrections.num_frames == 10
    knots = 0.2 * torch.randn(4, 2, 3, generator=gen, dtype=torch.float64)
    shifts = torch.randn(4, 3, generator=gen, dtype=torch.float64)
    with torch.no_grad():
        corrections.rotations.copy_(knots)
        corrections.translations.copy_(shifts)
    # Frame 6 lies half-way between the knots of frames 4 and 8: the same as a per-frame correction
    # that holds the knots' mean.
    per_frame = PoseCorrections(pose.to(device), transl.to(device), [1, 4])
    with torch.no_grad():
        per_frame.rotations[6] = (knots[1] + knots[2]) / 2
        per_frame.translations[6] = (shifts[1] + shifts[2]) / 2
    for got, want in zip(corrections([6]), per_frame([6]), strict=True):
        torch.testing.assert_close(got, want)
    # A knot frame takes its knot's correction alone.
    with torch.no_grad():
        per_frame.rotations[4], per_frame.translations[4] = knots[1], shifts[1]
    for got, want in zip(corrections([4]), per_frame([4]), strict=True):
        torch.testing.assert_close(got, want)
    # Gradients of one frame reach its two knots and no other; the regularizer sees every frame's value.
    p, t = corrections([6])
    (p.sum() + t.sum()).backward()
    touched = corrections.rotations.grad.abs().sum((1, 2)) > 0
    assert touched.tolist() == [False, True, True, False]
    rotations, translations = corrections.frame_corrections()
    assert rotations.shape == (10, 2, 3) and translations.shape == (10, 3)
    expected = (rotations.square().sum((-1, -2)) + (translations / 0.1).square().sum(-1)).mean()
    torch.testing.assert_close(corrections.regularizer(), expected)
    assert "knots=4 (every 4 frames)" in repr(corrections)
    # Test-time fitting fits one correction per frame.
    with pytest.raises(ValueError, match="knots every 4 frames"):
        fit_poses(corrections, lambda pose, transl, index: pose.sum(), [0])
    for bad in (0, 2.5, True):
        with pytest.raises(ValueError, match="knot_spacing"):
            PoseCorrections(pose, transl, knot_spacing=bad)


def test_root_correction_turns_the_body_about_the_root(anny):
    """In the body module's parameterisation a correction of the root turns the whole posed body about
    the (translated) root joint, after the estimate."""
    gen = torch.Generator().manual_seed(3)
    _, _, (pose, transl) = perturbed(anny, gen, frames=1)
    corrections = PoseCorrections.for_body(anny, pose, transl)
    turn = torch.tensor([0.1, -0.25, 0.05])
    with torch.no_grad():
        corrections.rotations[0, 0] = turn  # the first corrected joint is the root (pelvis)
    corrected_pose, corrected_transl = corrections()
    before = anny(pose, transl=transl).verts[0]
    after = anny(corrected_pose, transl=corrected_transl).verts[0]
    root = anny.joints(pose, transl=transl)[0, 0]
    expected = (before - root) @ roma.rotvec_to_rotmat(turn).T + root
    torch.testing.assert_close(after, expected, rtol=0, atol=2e-5)


def test_joint_selection_by_name(anny):
    pose, transl = anny.identity_pose(2), torch.zeros(2, 3)
    body = PoseCorrections.for_body(anny, pose, transl)
    drive = [anny.data.bone(name) for name in rig.SEMANTIC_JOINTS]
    assert body.joint_indices.tolist() == drive and body.rotations.shape == (2, 22, 3)
    names = [anny.joint_names[j] for j in drive]
    assert not [n for n in names if n.startswith(("finger", "metacarpal", "eye"))], names
    assert PoseCorrections.for_body(anny, pose, transl, "all").rotations.shape == (2, anny.num_joints, 3)
    named = PoseCorrections.for_body(anny, pose, transl, ["head", "neck01"], translation=False)
    assert named.joint_indices.tolist() == [anny.joint_index("head"), anny.joint_index("neck01")]
    assert not named.translations.requires_grad
    with pytest.raises(ValueError, match="unknown joint name 'hed'"):
        PoseCorrections.for_body(anny, pose, transl, ["hed"])
    with pytest.raises(ValueError, match="'body', 'all' or a list"):
        PoseCorrections.for_body(anny, pose, transl, "hands")


def test_state_dict_round_trip(gen):
    pose, transl = random_poses(3, 5, gen)
    a = PoseCorrections(pose, transl)
    with torch.no_grad():
        a.rotations.normal_(0, 0.1, generator=gen)
    b = PoseCorrections(torch.eye(3).expand(3, 5, 3, 3).clone(), torch.zeros(3, 3))
    b.load_state_dict(a.state_dict())
    assert all(torch.equal(x, y) for x, y in zip(a(), b(), strict=True))


# ----------------------------------------------------------------------------------- the regulariser


def test_regularizer_value_and_smoothness_gradient(gen):
    pose, transl = random_poses(6, 4, gen, dtype=torch.float64)
    corrections = PoseCorrections(pose, transl, [0, 1], translation_scale=0.2)
    with torch.no_grad():
        corrections.rotations.normal_(0, 0.1, generator=gen)
        corrections.translations.normal_(0, 0.05, generator=gen)
    rot, tra = corrections.rotations, corrections.translations / 0.2
    frames = torch.tensor([1, 4])
    expected = (rot[frames].square().sum((1, 2)) + tra[frames].square().sum(1)).mean()
    torch.testing.assert_close(corrections.regularizer(frames), expected)
    # Over all frames the smoothness gradient is that of the squared differences of consecutive frames / F.
    corrections.regularizer(smoothness=1.0).backward()
    grad = corrections.rotations.grad.clone()
    corrections.rotations.grad = None
    magnitude_only = torch.autograd.grad(corrections.regularizer(), corrections.rotations)[0]
    rotations = corrections.rotations.detach().clone().requires_grad_(True)
    differences = (rotations[1:] - rotations[:-1]).square().sum() / 6
    torch.testing.assert_close(grad - magnitude_only, torch.autograd.grad(differences, rotations)[0])
    # On a batch, only the batch's frames get a gradient (neighbours are constants).
    corrections.rotations.grad = None
    corrections.regularizer(frames, smoothness=1.0).backward()
    touched = corrections.rotations.grad.abs().sum((1, 2)) > 0
    assert touched.tolist() == [False, True, False, False, True, False]


def test_regularizer_pulls_toward_zero(device, gen):
    pose, transl = random_poses(4, 5, gen)
    corrections = PoseCorrections(pose.to(device), transl.to(device))
    with torch.no_grad():
        corrections.rotations.normal_(0, 0.1, generator=gen)
        corrections.translations.normal_(0, 0.05, generator=gen)
    start = corrections.regularizer().item()
    untouched = corrections.rotations[2].detach().clone()

    def no_data(pose, transl, frames):
        return 0.0 * pose.sum() + 0.0 * transl.sum()

    config = PoseFitConfig(steps=150, rotation_lr=5e-3, translation_lr=2e-3, regularization=1.0)
    fit_poses(corrections, no_data, [0, 1, 3], config)
    assert corrections.regularizer([0, 1, 3]).item() < 1e-2 * start
    assert torch.equal(corrections.rotations[2].detach(), untouched)


# ----------------------------------------------------------------------------------- fitting


def test_fit_recovers_a_pose_perturbation_from_posed_vertices(anny, device):
    anny = anny.to(device)
    gen = torch.Generator().manual_seed(0)
    joints, (true, true_transl), (estimate, estimate_transl) = perturbed(anny, gen)
    with torch.no_grad():
        target = anny(true, transl=true_transl).verts
    calls = []

    def vertex_loss(pose, transl, frames):
        calls.append(frames.tolist())
        verts = anny(pose, transl=transl, check_values=False).verts
        return (verts - target[frames]).square().sum(-1).mean()

    corrections = PoseCorrections.for_body(anny, estimate, estimate_transl)
    with torch.no_grad():
        pose0, transl0 = corrections()
        error0 = (anny(pose0, transl=transl0).verts - target).norm(dim=-1).mean()
    config = PoseFitConfig(steps=100, rotation_lr=0.02, translation_lr=4e-3)
    result = fit_poses(corrections, vertex_loss, [1, 0], config)
    assert isinstance(result, FittedPoses) and result.losses.shape == (1, 100)
    assert calls[0] == [1, 0] and len(calls) == 100
    assert result.losses[0, -1] < 1e-3 * result.losses[0, 0]
    error = (anny(result.pose, transl=result.transl).verts - target[[1, 0]]).norm(dim=-1).mean()
    assert error < error0 / 30, (error0, error)
    angle0 = roma.rotmat_geodesic_distance(estimate[:, joints], true[:, joints]).mean()
    angle = roma.rotmat_geodesic_distance(result.pose[:, joints], true[[1, 0]][:, joints]).mean()
    assert angle < 0.7 * angle0, (angle0, angle)
    transl_error0 = (estimate_transl - true_transl)[[1, 0]].norm(dim=-1)
    assert bool(((result.transl - true_transl[[1, 0]]).norm(dim=-1) < 0.3 * transl_error0).all())
    # Written back: the module now gives the fitted poses.
    torch.testing.assert_close(corrections([1, 0])[0].detach(), result.pose)


def test_fit_moves_only_the_given_frames_chunk_by_chunk(gen):
    pose, transl = random_poses(5, 3, gen)
    target = roma.rotvec_to_rotmat(0.2 * torch.randn(5, 3, 3, generator=gen)) @ pose
    corrections = PoseCorrections(pose, transl, translation=False)
    seen = []

    def loss_fn(p, t, frames):
        seen.append(frames.tolist())
        return (p - target[frames]).square().sum()

    result = fit_poses(corrections, loss_fn, [4, 1, 2], PoseFitConfig(steps=80, rotation_lr=0.02, chunk_size=2))
    assert result.losses.shape == (2, 80)
    assert seen[0] == [4, 1] and seen[-1] == [2]
    assert corrections.rotations[[0, 3]].abs().max() == 0 and corrections.translations.abs().max() == 0
    assert (result.pose - target[[4, 1, 2]]).abs().max() < 0.02
    assert torch.equal(result.transl, transl[[4, 1, 2]])


# ----------------------------------------------------------------------------------- bad inputs


def test_bad_inputs(gen):
    pose, transl = random_poses(3, 4, gen)
    corrections = PoseCorrections(pose, transl)
    with pytest.raises(ValueError, match=r"frame_indices: expected indices in \[0, 3\)"):
        corrections([0, 3])
    with pytest.raises(ValueError, match=r"frame_indices: expected indices in \[0, 3\)"):
        corrections(torch.tensor([-1]))
    with pytest.raises(TypeError, match="frame_indices: expected integer"):
        corrections(torch.tensor([0.0]))
    with pytest.raises(ValueError, match="1-D"):
        corrections(torch.zeros(2, 2, dtype=torch.int64))
    with pytest.raises(ValueError, match=r"pose: expected a 4-D tensor of shape \[F, J, 3, 3\]"):
        PoseCorrections(pose[..., 0], transl)
    with pytest.raises(ValueError, match=r"transl: expected shape \[F, 3\] with F=3"):
        PoseCorrections(pose, transl[:2])
    with pytest.raises(TypeError, match="transl: expected dtype float32"):
        PoseCorrections(pose, transl.double())
    with pytest.raises(ValueError, match=r"pose: entry \[1, 2\] is not a rotation matrix"):
        bad = pose.clone()
        bad[1, 2] *= 2.0
        PoseCorrections(bad, transl)
    with pytest.raises(ValueError, match=r"joints: expected indices in \[0, 4\)"):
        PoseCorrections(pose, transl, [0, 4])
    with pytest.raises(ValueError, match="joints: expected unique"):
        PoseCorrections(pose, transl, [1, 1])
    with pytest.raises(ValueError, match="at least one frame"):
        PoseCorrections(pose[:0], transl[:0])
    with pytest.raises(ValueError, match="translation_scale"):
        PoseCorrections(pose, transl, translation_scale=0.0)


def test_bad_fits(gen):
    pose, transl = random_poses(3, 4, gen)
    corrections = PoseCorrections(pose, transl)

    def good(p, t, frames):
        return p.sum() + t.sum()

    with pytest.raises(ValueError, match="unique frames"):
        fit_poses(corrections, good, [0, 0])
    with pytest.raises(ValueError, match=r"frame_indices: expected indices in \[0, 3\)"):
        fit_poses(corrections, good, [5])
    with pytest.raises(TypeError, match=r"loss_fn: expected a scalar tensor, got \[1, 4, 3, 3\]"):
        fit_poses(corrections, lambda p, t, f: p, [0])
    with pytest.raises(TypeError, match="loss_fn: expected a scalar tensor, got float"):
        fit_poses(corrections, lambda p, t, f: 1.0, [0])
    with pytest.raises(ValueError, match="does not depend on pose or transl"):
        fit_poses(corrections, lambda p, t, f: torch.tensor(1.0), [0])
    for field, value in (("steps", 0), ("rotation_lr", 0.0), ("smoothness", -1.0), ("chunk_size", 0)):
        with pytest.raises(ValueError, match=field):
            PoseFitConfig(**{field: value})

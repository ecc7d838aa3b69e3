"""The SMPL-X backend on a tiny synthetic model file, read through the smplx package's own loader."""

from __future__ import annotations

import numpy as np
import pytest
import roma
import smplx
import torch

from monocloth_warp.body import FACE, LEFT_HAND, RIGHT_HAND, load_body_model
from monocloth_warp.body.smplx_model import SMPLX_JOINTS, SmplxFileError

from .conftest import smplx_lbs, write_synthetic_smplx


def _load(folder, **options):
    return load_body_model("smplx", model_path=folder, dtype=torch.float64, upsample_vertices=0, **options)


def _random(batch: int, seed: int):
    g = torch.Generator().manual_seed(seed)
    rotvec = 0.5 * torch.randn(batch, 55, 3, generator=g, dtype=torch.float64)
    betas = torch.randn(batch, 10, generator=g, dtype=torch.float64)
    transl = torch.randn(batch, 3, generator=g, dtype=torch.float64)
    return rotvec, betas, transl


def test_matches_smplx_lbs(smplx_dir, smplx_cache, device):
    """canonical='rest': our forward equals smplx's own LBS (posedirs are zero in the file)."""
    body = _load(smplx_dir, canonical="rest").to(device)
    reference = smplx.SMPLX(model_path=str(smplx_dir / "SMPLX_NEUTRAL.npz"), use_pca=False, dtype=torch.float64)
    rotvec, betas, transl = _random(3, seed=0)
    pose = roma.rotvec_to_rotmat(rotvec)
    expected, joints = smplx_lbs(reference, betas, pose, transl)
    _, verts = body.forward(pose.to(device), betas.to(device), transl.to(device))
    torch.testing.assert_close(verts.cpu(), expected, atol=1e-10, rtol=0)
    torch.testing.assert_close(body.joints(pose.to(device), betas.to(device), transl.to(device)).cpu(), joints)
    assert body.joint_names == SMPLX_JOINTS and body.shape_names[0] == "beta0"


def test_star_canonical(smplx_dir, smplx_cache):
    body = _load(smplx_dir)
    joints = dict(zip(body.joint_names, body.canonical_joints, strict=True))
    arm = joints["left_elbow"] - joints["left_shoulder"]
    assert abs(np.degrees(np.arctan2(float(arm[1]), float(arm[0]))) + 30.0) < 1e-6  # T-pose arms lowered to -30°
    leg = joints["left_knee"] - joints["left_hip"]
    rest_leg = body.rest_joints[4] - body.rest_joints[1]
    angle = np.degrees(np.arccos(float(leg @ rest_leg / (leg.norm() * rest_leg.norm()))))
    assert abs(angle - 15.0) < 1e-6
    _, verts = body.forward(body.canonical_pose[None])
    torch.testing.assert_close(verts[0], body.template.verts)


def test_gradcheck(smplx_dir, smplx_cache):
    """float64 gradcheck through FK, shape and skinning (a chain of joints, some betas, transl)."""
    body = _load(smplx_dir)
    rotvec, betas, transl = _random(1, seed=1)
    chain = [0, 3, 6, 9, 13, 16, 18, 20, 25]  # pelvis … left wrist, index finger
    sub_rotvec = (0.5 * rotvec[:, chain]).requires_grad_()
    sub_betas = betas[:, :3].clone().requires_grad_()
    transl.requires_grad_()
    # A few random projections of the outputs keep the number of backward passes small.
    g = torch.Generator().manual_seed(2)
    project = torch.randn(body.template.num_verts * 3, 4, generator=g, dtype=torch.float64)

    def run(r, b, t):
        full_rotvec = rotvec.index_copy(1, torch.tensor(chain), r)
        full_betas = torch.cat([b, betas[:, 3:]], 1)
        bone_transforms, verts = body.forward(roma.rotvec_to_rotmat(full_rotvec), full_betas, t, check_values=False)
        return verts.reshape(-1) @ project, bone_transforms[0, [20, 25], :3].reshape(-1)

    assert torch.autograd.gradcheck(run, (sub_rotvec, sub_betas, transl), eps=1e-6, atol=1e-5)


def test_labels_from_weights(smplx_dir, smplx_cache):
    body = _load(smplx_dir)
    labels = body.template.part_labels
    cluster = labels.reshape(55, 6)  # one octahedron per joint
    for side, label in (("left", LEFT_HAND), ("right", RIGHT_HAND)):
        hand = [SMPLX_JOINTS.index(f"{side}_wrist")] + [
            j for j, n in enumerate(SMPLX_JOINTS) if n.startswith(f"{side}_") and n[-1].isdigit()
        ]
        assert bool((cluster[hand] == label).all())
        assert int((labels == label).sum()) == 6 * 16
    head = cluster[SMPLX_JOINTS.index("head")]
    assert head[4] == FACE and head[5] != FACE  # octahedron tip +z is the face, -z the back of the head
    assert bool((cluster[SMPLX_JOINTS.index("jaw")] == FACE).any())


def test_labels_from_correspondence_files(smplx_with_correspondences, smplx_cache):
    body = _load(smplx_with_correspondences)
    cluster = body.template.part_labels.reshape(55, 6)
    assert bool((cluster[20] == LEFT_HAND).all()) and bool((cluster[21] == RIGHT_HAND).all())
    assert int((body.template.part_labels == LEFT_HAND).sum()) == 6  # the MANO file, not the weights
    assert not bool((cluster[SMPLX_JOINTS.index("jaw")] == FACE).any())  # FLAME file: head cluster only
    assert cluster[SMPLX_JOINTS.index("head")][4] == FACE


def test_environment_variable_and_cache(smplx_dir, smplx_cache, monkeypatch):
    monkeypatch.setenv("MONOCLOTH_SMPLX_DIR", str(smplx_dir))
    first = load_body_model("smplx", upsample_vertices=1000)
    entries = sorted(p.name for p in (smplx_cache / "body").iterdir())
    assert len(entries) == 2 and any("shape" in e for e in entries)
    second = load_body_model("smplx", upsample_vertices=1000)
    torch.testing.assert_close(second.upsampled.verts, first.upsampled.verts)
    assert first.upsampled.num_verts > 1000 * 0.6


def test_builtin_motions_run_on_smplx(smplx_dir, smplx_cache):
    from monocloth_warp.body.builtin_motions import builtin_motion

    body = _load(smplx_dir)
    motion = builtin_motion("walk", body, fps=10, duration=1.0)
    _, verts = body.forward(motion.poses, transl=motion.transl)
    assert verts.shape == (11, body.template.num_verts, 3)


def test_missing_file(tmp_path, monkeypatch):
    monkeypatch.delenv("MONOCLOTH_SMPLX_DIR", raising=False)
    with pytest.raises(SmplxFileError, match=r"SMPLX_NEUTRAL\.npz.*smpl-x\.is\.tue\.mpg\.de"):
        load_body_model("smplx")
    with pytest.raises(SmplxFileError, match=r"SMPLX_FEMALE\.npz.*registration|register at https://smpl-x"):
        load_body_model("smplx", model_path=tmp_path, gender="female")
    with pytest.raises(ValueError, match="gender"):
        load_body_model("smplx", model_path=tmp_path, gender="other")


def test_malformed_files(tmp_path, smplx_cache):
    path = tmp_path / "SMPLX_NEUTRAL.npz"
    path.write_bytes(b"not a zip file")
    with pytest.raises(SmplxFileError, match=r"not a readable \.npz"):
        load_body_model("smplx", model_path=tmp_path)
    arrays = write_synthetic_smplx(path)
    np.savez(path, **{k: v for k, v in arrays.items() if k != "J_regressor"})
    with pytest.raises(SmplxFileError, match=r"lacks the SMPL-X arrays \['J_regressor'\]"):
        load_body_model("smplx", model_path=tmp_path)
    np.savez(path, **{**arrays, "weights": arrays["weights"][:, :40]})
    with pytest.raises(SmplxFileError, match="'weights' has shape"):
        load_body_model("smplx", model_path=tmp_path)
    with pytest.raises(SmplxFileError, match="correspondence file not found"):
        write_synthetic_smplx(path)
        load_body_model("smplx", model_path=tmp_path, flame_vertex_ids=str(tmp_path / "missing.npy"))


def test_betas_baked_into_templates(smplx_dir, smplx_cache):
    """betas=: canonical='rest' poses smplx's own LBS at those betas without a shape argument; the
    star templates equal the model's re-posing of that shape (base and upsampled)."""
    reference = smplx.SMPLX(model_path=str(smplx_dir / "SMPLX_NEUTRAL.npz"), use_pca=False, dtype=torch.float64)
    rotvec, _, transl = _random(2, seed=3)
    betas = torch.linspace(2.0, -1.0, 10, dtype=torch.float64)
    body = _load(smplx_dir, canonical="rest", betas=betas.tolist())
    torch.testing.assert_close(body.default_shape, betas)
    pose = roma.rotvec_to_rotmat(rotvec)
    expected, _ = smplx_lbs(reference, betas, pose, transl)
    torch.testing.assert_close(body.forward(pose, transl=transl).verts, expected, atol=1e-10, rtol=0)
    shaped = load_body_model("smplx", model_path=smplx_dir, dtype=torch.float64, upsample_vertices=600, betas=betas)
    for upsampled, tpl in ((False, shaped.template), (True, shaped.upsampled)):
        torch.testing.assert_close(tpl.verts, shaped.canonical_verts(betas[None], upsampled=upsampled)[0])
    mean = load_body_model("smplx", model_path=smplx_dir, dtype=torch.float64, upsample_vertices=600)
    assert not torch.allclose(shaped.template.verts, mean.template.verts)
    with pytest.raises(ValueError, match=r"betas: 12 values, but num_betas=10 has 10 shape coefficients"):
        _load(smplx_dir, betas=np.ones(12))

"""Clothing transfer between avatars: A's garment, CloSim and features on B's body; the posed attachment refit."""

from __future__ import annotations

import pytest
import torch

from monocloth_warp.avatar import GaussianAvatar, template_from_body
from monocloth_warp.avatar.cloth_binding import TransferConfig, vertex_frames
from monocloth_warp.avatar.cloth_skinning import hip_skinning, leg_bones
from monocloth_warp.avatar.clothing_transfer import RefitConfig, check_compatible, refit_attachment, transfer_avatar
from monocloth_warp.avatar.drive import drive_frame
from monocloth_warp.avatar.io import avatar_file, load_avatar, save_avatar
from monocloth_warp.avatar.posing import rotate_quats, vertex_normals
from monocloth_warp.avatar.shading import ShadingConfig
from monocloth_warp.body import builtin_motion
from monocloth_warp.errors import UserError

HEAVY = {"phenotype": {"weight": 0.9, "muscle": 0.8}, "upsample_vertices": 0}  # body_b's options


@pytest.fixture
def a(tiny_avatar_path):
    return load_avatar(tiny_avatar_path)[0]


def make_b(body_b, config, cloth: bool = True) -> GaussianAvatar:
    """Avatar B: a heavier body wearing 'trousers' 1 cm off its legs, in colours of its own."""
    torch.manual_seed(3)
    b = GaussianAvatar(template_from_body(body_b, upsampled=False), config)
    legs = (b.t_verts[:, 1] < -0.5) & (b.t_parts == 0)
    with torch.no_grad():
        b.color.normal_()
        if cloth:
            b.offset[legs] = 0.01 * vertex_normals(b.t_verts, b.t_faces)[legs]
    if cloth:
        b.set_cloth(legs)
    return b


def test_the_new_avatar_combines_a_garment_and_b_body(a, body_b, device):
    a, b = a.to(device), make_b(body_b, a.config).to(device)
    c, result = transfer_avatar(a, b, TransferConfig(steps=10))
    assert c.t_verts.device == b.t_verts.device
    idx, rest = result.indices, ~a.cloth
    assert torch.equal(idx, torch.nonzero(a.cloth).flatten())
    assert torch.equal(c.t_verts, b.t_verts) and torch.equal(c.t_skin_weights, b.t_skin_weights)
    assert torch.equal(c.cloth, a.cloth | b.cloth) and c.cloth_faces.shape[0] > 0
    torch.testing.assert_close(c.canonical_positions()[idx], result.positions, rtol=0, atol=1e-6)
    assert result.report.inside_after == 0.0
    for name in ("color", "log_scale", "opacity"):
        assert torch.equal(getattr(c, name)[idx], getattr(a, name)[idx]), name
        assert torch.equal(getattr(c, name)[rest], getattr(b, name)[rest]), name
    assert torch.equal(c.offset[rest], b.offset[rest]) and torch.equal(c.rotation[rest], b.rotation[rest])
    turn = vertex_frames(b.t_verts, b.t_faces)[idx] @ vertex_frames(a.t_verts, a.t_faces)[idx].mT
    torch.testing.assert_close(c.rotation[idx], rotate_quats(turn, a.rotation[idx]))
    assert not torch.allclose(turn, torch.eye(3, device=device).expand_as(turn), atol=1e-3)  # the shapes differ
    for key, value in a.closim.state_dict().items():
        assert torch.equal(c.closim.state_dict()[key], value), key
    for key, value in b.triplane.state_dict().items():
        assert torch.equal(c.triplane.state_dict()[key], value), key
    with torch.no_grad():
        features = c.canonical_features()
        torch.testing.assert_close(features[idx], a.canonical_features()[idx], rtol=0, atol=0)
        torch.testing.assert_close(features[rest], b.canonical_features()[rest], rtol=0, atol=0)


def test_the_garment_keeps_its_rig(a, body_b, anny_star):
    legs, root = leg_bones(anny_star)
    hung = GaussianAvatar(a.template, a.config)
    hung.set_cloth(a.cloth)
    hung.load_state_dict(a.state_dict())
    hung.t_skin_indices = hip_skinning(a.t_skin_indices, a.cloth, legs, root)
    hung.set_cloth(a.cloth)
    assert not torch.equal(hung.t_skin_indices, a.t_skin_indices), "the tiny avatar's garment has no leg weights"
    b = make_b(body_b, a.config)
    c, result = transfer_avatar(hung, b, TransferConfig(steps=0))
    idx = result.indices
    assert torch.equal(c.t_skin_indices[idx], hung.t_skin_indices[idx])
    rest = torch.ones(c.num_gaussians, dtype=torch.bool)
    rest[idx] = False
    assert torch.equal(c.t_skin_indices[rest], b.t_skin_indices[rest])
    assert torch.equal(c.cloth_skin_indices, c.t_skin_indices[c.cloth])


def test_a_closim_drives_the_garment_as_on_a(a, body_b, anny_star):
    """With nothing of B's garment in the graph, C's CloSim sees exactly A's inputs for A's garment."""
    b = make_b(body_b, a.config, cloth=False)
    c, _ = transfer_avatar(a, b, TransferConfig(steps=0))
    assert torch.equal(c.cloth, a.cloth)
    torch.testing.assert_close(c.t_feature_influence, a.t_feature_influence, rtol=0, atol=1e-6)
    motion = builtin_motion("jumping_jacks", anny_star)
    window, pose, transl = motion.poses[[10, 16, 22]], motion.poses[16:17], motion.transl[16:17]
    with torch.no_grad():
        frame_a = drive_frame(a, anny_star, window, pose, transl, 0.5)
        frame_c = drive_frame(c, body_b, window, pose, transl, 0.5)
    torch.testing.assert_close(frame_c.offsets, frame_a.offsets, rtol=0, atol=1e-6)


def test_transfers_compose_and_survive_the_file(a, body_b, tmp_path):
    b = make_b(body_b, a.config)
    c, _ = transfer_avatar(a, b, TransferConfig(steps=0))
    save_avatar(tmp_path / "c.pt", avatar_file(c, "anny", HEAVY, {"name": "c"}, 0.2))
    loaded, _ = load_avatar(tmp_path / "c.pt")
    with torch.no_grad():
        torch.testing.assert_close(loaded.canonical_features(), c.canonical_features(), rtol=0, atol=0)
    # B's own garment back onto C: C's override stays where B's garment does not replace it.
    d, _ = transfer_avatar(b, loaded, TransferConfig(steps=0))
    kept = a.cloth & ~b.cloth
    with torch.no_grad():
        torch.testing.assert_close(d.canonical_features()[kept], a.canonical_features()[kept], rtol=0, atol=0)
    assert set(d.feature_override_index.tolist()) == set(torch.nonzero(a.cloth | b.cloth).flatten().tolist())


def test_incompatible_avatars_are_refused(a, body_b, anny_star):
    b = make_b(body_b, a.config)
    upsampled = GaussianAvatar(template_from_body(anny_star), a.config)
    with pytest.raises(UserError, match="same template"):
        transfer_avatar(a, upsampled)
    import dataclasses

    iso = GaussianAvatar(template_from_body(body_b, upsampled=False), dataclasses.replace(a.config, isotropic=True))
    with pytest.raises(UserError, match="isotropic is False for the garment's avatar and True"):
        check_compatible(a, iso)
    with pytest.raises(UserError, match="no cloth Gaussians"):
        check_compatible(make_b(body_b, a.config, cloth=False), b)
    lit = make_b(body_b, dataclasses.replace(a.config, shading=ShadingConfig(model="lambert")))
    with pytest.raises(UserError, match=r"shading\.model is 'none' for the garment's avatar and 'lambert'"):
        check_compatible(a, lit)


def test_a_lit_garment_takes_the_light_of_b(a, body_b):
    import dataclasses

    config = dataclasses.replace(a.config, shading=ShadingConfig(model="lambert"))
    a_lit = GaussianAvatar(a.template, config)
    a_lit.set_cloth(a.cloth)
    a_lit.load_state_dict(a.state_dict(), strict=False)  # A's Gaussians and networks; a light of its own
    a_lit.shading.set_light(torch.tensor([1.0, 0.0, 0.0]), 0.5)
    b = make_b(body_b, config)
    b.shading.set_light(torch.tensor([0.0, 0.6, 0.8]), 0.2)
    c, _ = transfer_avatar(a_lit, b, TransferConfig(steps=0))
    torch.testing.assert_close(c.shading.direction(), b.shading.direction())
    torch.testing.assert_close(c.shading.ambient_share(), b.shading.ambient_share())
    torch.testing.assert_close(c.color[a.cloth], a.color[a.cloth])  # the garment's albedo


def test_refit_clears_the_posed_body_and_moves_only_the_garment(a, body_b, device):
    body_b = body_b.to(device)
    b = make_b(body_b, a.config).to(device)
    c, _ = transfer_avatar(a.to(device), b, TransferConfig(steps=0))
    before = c.offset.detach().clone()
    flags = {name: p.requires_grad for name, p in c.named_parameters()}
    config = RefitConfig(steps=4, poses=2, lr=1e-3)
    report = refit_attachment(c, body_b, 0.2, config)
    assert report.steps == 4 and report.within_margin_before > 0
    assert report.within_margin_after < report.within_margin_before
    assert report.max_depth_after <= report.max_depth_before
    moved = (c.offset.detach() - before).norm(dim=1)
    assert float(moved[~c.cloth].max()) == 0.0 and float(moved[c.cloth].max()) > 0
    assert report.max_displacement == pytest.approx(float(moved.max()))
    assert float(moved.max()) <= config.lr * config.steps  # each step moves a point at most ~lr
    assert {name: p.requires_grad for name, p in c.named_parameters()} == flags


def test_refit_runs_only_where_needed(a, body_b):
    loose = make_b(body_b, a.config, cloth=False)
    crown = loose.t_verts[:, 1] > loose.t_verts[:, 1].max() - 0.08
    loose.set_cloth(crown)
    with torch.no_grad():  # a hat 5 cm above the head: nothing comes near the body in any pose
        loose.offset[crown] = 0.05 * vertex_normals(loose.t_verts, loose.t_faces)[crown]
    before = loose.offset.detach().clone()
    report = refit_attachment(loose, body_b, 0.2, RefitConfig(steps=3, poses=2))
    assert report.steps == 0 and report.within_margin_before == 0 == report.within_margin_after
    assert torch.equal(loose.offset, before)

"""The avatar's garment mesh: fitted to cloth masks, attached, posed on its simulation, saved, transferred."""

from __future__ import annotations

import math

import pytest
import roma
import torch

from monocloth_warp.avatar import AvatarConfig, GaussianAvatar, template_from_body
from monocloth_warp.avatar.animate import drive_motion
from monocloth_warp.avatar.closim import CloSimConfig
from monocloth_warp.avatar.cloth_skinning import LegGapEvidence
from monocloth_warp.avatar.clothing_transfer import transfer_avatar, without_garment
from monocloth_warp.avatar.garment import (
    PHYSICS,
    GarmentConfig,
    SearchMotion,
    _skinning,
    fit_hanging_garment,
    resolve_cloth_layer,
    simulate_garment,
    surface_rotations,
)
from monocloth_warp.avatar.io import avatar_file, load_avatar, save_avatar
from monocloth_warp.body import builtin_motion
from monocloth_warp.cloth.garments import make_hanging
from monocloth_warp.cloth.wearing import build_pose, garment_body
from monocloth_warp.kernels import body_signed_distance, rasterize_gaussians, skin_points

SMALL = AvatarConfig(triplane_resolution=16, closim=CloSimConfig(hidden=8, mlp_hidden=8))
COARSE = GarmentConfig(spacing=0.06, hem_shifts=(0.0, 0.1), flares=(0.0, 0.5), search_frames=3, substeps=3)


def cameras(count: int, size: int = 64):
    """``count`` cameras 2.6 m away around the body (OpenCV), at 0°, 60°, … about the vertical axis."""
    K = torch.tensor([[1.2 * size, 0.0, size / 2], [0.0, 1.2 * size, size / 2], [0.0, 0.0, 1.0]])
    views = []
    for i in range(count):
        turn = roma.rotvec_to_rotmat(torch.tensor([0.0, math.radians(60 * i), 0.0]))
        view = torch.eye(4)
        view[:3, :3] = torch.diag(torch.tensor([1.0, -1.0, -1.0])) @ turn.T
        view[:3, 3] = torch.tensor([0.0, 0.1, 2.6])
        views.append(view)
    return torch.stack(views), K.expand(count, 3, 3)


@pytest.fixture(scope="module")
def cloth_rows(template):
    """A dress-like cloth set on the base template: the torso from the chest down and the thighs."""
    v = template.verts
    return (v[:, 1] < 0.42) & (v[:, 1] > -0.25) & (v[:, 0].abs() < 0.3) & (template.parts == 0)


def silhouettes(body, verts, k, views, Ks, poses):
    indices, weights, _ = _skinning(body, verts, k)
    bones, _ = body.forward(poses)
    posed, _ = skin_points(verts, bones, weights, indices)
    masks = []
    for c in range(poses.shape[0]):
        n = posed.shape[1]
        _, alpha, _, _ = rasterize_gaussians(
            posed[c], torch.tensor([1.0, 0, 0, 0]).expand(n, 4), torch.full((n, 3), 0.6 * COARSE.spacing),
            torch.ones(n), torch.ones(n, 1), views[c : c + 1], Ks[c : c + 1], 64, 64,
        )  # fmt: skip
        masks.append((alpha[0, ..., 0] > 0.5).float())
    return masks


@pytest.fixture(scope="module")
def fitted(anny_star, template, cloth_rows):
    """The hanging garment recovered from the silhouettes of a known one (hem 10 cm below the cloth
    set, flare 0.5) in three turned poses, and the candidate it came from."""
    body = anny_star
    y = template.verts[cloth_rows, 1].double()
    top, lowest = float(torch.quantile(y, 0.99)), float(torch.quantile(y, 0.01))
    described = garment_body(body, build_pose(body))
    waist = described.landmarks.waist[1]
    truth = make_hanging(
        "truth", described, top, lowest - 0.1, ease=COARSE.ease, fitted_above=waist, flare=0.5,
        spacing=COARSE.spacing, pin_above=waist, attachment="",
    )  # fmt: skip
    views, Ks = cameras(3)
    poses = body.canonical_pose[None].repeat(3, 1, 1, 1)
    masks = silhouettes(body, truth.verts, template.skin_indices.shape[1], views, Ks, poses)
    frames = [(poses[c : c + 1], torch.zeros(1, 3), views[c], Ks[c], masks[c]) for c in range(3)]
    logged = []
    garment = fit_hanging_garment(
        body, template.verts[cloth_rows], frames, COARSE, template.skin_indices.shape[1], logged.append
    )
    return garment, truth, logged


def dressed_avatar(template, cloth_rows, garment) -> GaussianAvatar:
    torch.manual_seed(0)
    avatar = GaussianAvatar(template, SMALL)
    with torch.no_grad():
        avatar.offset.normal_(0.0, 0.01)
        avatar.color.normal_()
    avatar.set_cloth(cloth_rows)
    avatar.attach_garment(garment)
    return avatar


def test_config_is_validated():
    for bad in ({"layer": "mesh"}, {"spacing": 0.0}, {"flares": ()}, {"flares": (-0.1,)}, {"search_frames": 0}):
        with pytest.raises(ValueError, match=r"model\.garment"):
            GarmentConfig(**bad)
    assert GarmentConfig(hem_shifts=[0, 0.1]).hem_shifts == (0.0, 0.1)


def test_cloth_layer_follows_the_video():
    assert resolve_cloth_layer("auto", LegGapEvidence(40, 36, 9)) == "garment"
    assert resolve_cloth_layer("auto", LegGapEvidence(40, 0, 9)) == "template"
    assert resolve_cloth_layer("auto", LegGapEvidence(0, 0, 0)) == "template"
    assert resolve_cloth_layer("garment") == "garment"
    assert resolve_cloth_layer("template", LegGapEvidence(9, 9, 9)) == "template"
    with pytest.raises(ValueError, match="layer"):
        resolve_cloth_layer("mesh")
    with pytest.raises(ValueError, match="leg-gap evidence"):
        resolve_cloth_layer("auto")


def test_the_fit_recovers_length_and_flare_from_silhouettes(fitted):
    garment, truth, logged = fitted
    assert garment.verts.shape == truth.verts.shape
    torch.testing.assert_close(garment.verts, truth.verts, atol=1e-5, rtol=0)
    assert "rigid IoU 1.000" in logged[0] and "10 cm below" in logged[0]
    assert garment.faces.shape[1] == 3 and garment.pinned.numel() > 0
    assert garment.skin_weights.shape == garment.skin_indices.shape
    torch.testing.assert_close(garment.skin_weights.sum(1), torch.ones(garment.verts.shape[0]))


def test_the_simulated_stage_drapes_the_candidates_and_fits_the_physics(anny_star, template, cloth_rows):
    body = anny_star
    motion = builtin_motion("turn_and_swing", body, duration=0.3)
    views, Ks = cameras(2)
    picks = torch.tensor([3, 8])
    masks = silhouettes(body, body.template.verts, template.skin_indices.shape[1], views, Ks, motion.poses[picks])
    frames = [
        (motion.poses[i : i + 1], motion.transl[i : i + 1], views[c], Ks[c], masks[c]) for c, i in enumerate(picks)
    ]
    config = GarmentConfig(spacing=0.06, hem_shifts=(0.0,), flares=(0.0, 0.5), simulated=2, bend_scales=(1.0, 50.0),
                           search_frames=2, substeps=2, settle_seconds=0.2)  # fmt: skip
    logged = []
    garment = fit_hanging_garment(
        body, template.verts[cloth_rows], frames, config, 9, logged.append, SearchMotion(
            motion.poses, motion.transl, motion.fps, picks)
    )  # fmt: skip
    assert "simulated IoU" in logged[0] and "flares 0." in logged[0] and "1 physics variants" in logged[0]
    bend = garment.physics[PHYSICS.index("bend_compliance")].item()
    assert bend in (2000.0, 100000.0) and f"bend compliance {bend:g}" in logged[0]


def test_a_cloth_set_too_short_for_a_garment_is_refused(anny_star, template):
    rows = (template.verts[:, 1] - 0.2).abs() < 0.02
    views, Ks = cameras(1)
    frame = (anny_star.canonical_pose[None], torch.zeros(1, 3), views[0], Ks[0], torch.zeros(64, 64))
    with pytest.raises(ValueError, match="too short for a hanging garment"):
        fit_hanging_garment(anny_star, template.verts[rows], [frame], COARSE, 9)


def test_attach_grows_the_avatar_and_makes_the_garment_the_cloth_set(template, cloth_rows, fitted):
    garment = fitted[0]
    avatar = dressed_avatar(template, cloth_rows, garment)
    n, v = template.num_verts, garment.verts.shape[0]
    assert avatar.num_gaussians == n + v and avatar.has_garment and int(avatar.garment_start) == n
    assert torch.equal(avatar.cloth, torch.arange(n + v) >= n)
    assert torch.equal(avatar.garment_index, torch.arange(n, n + v))
    assert torch.equal(avatar.garment_faces, garment.faces) and torch.equal(avatar.cloth_faces, garment.faces)
    assert torch.equal(avatar.offset[:n][cloth_rows], torch.zeros(int(cloth_rows.sum()), 3))
    assert avatar.offset[:n][~cloth_rows].abs().sum() > 0, "only the old cloth rows go back to the skin"
    for name in ("offset", "color", "log_scale", "rotation", "opacity"):
        assert getattr(avatar, name).shape[0] == n + v
    with pytest.raises(ValueError, match="already has a garment"):
        avatar.attach_garment(garment)


def test_garment_gaussians_ride_the_simulated_mesh(anny_star, template, cloth_rows, fitted):
    avatar = dressed_avatar(template, cloth_rows, fitted[0])
    rows = avatar.garment_index
    rest = avatar.t_verts[rows]
    turn = roma.rotvec_to_rotmat(torch.tensor([0.3, -0.5, 0.2]))
    moved = rest @ turn.T + torch.tensor([0.1, 0.2, -0.3])
    bones, _ = anny_star.forward(anny_star.canonical_pose[None])
    g = avatar.posed(bones, garment=moved)
    torch.testing.assert_close(surface_rotations(rest, moved, avatar.garment_faces, avatar.garment_neighbour),
                               turn.expand(rows.numel(), 3, 3), atol=1e-4, rtol=0)  # fmt: skip
    torch.testing.assert_close(g.means[rows], moved + avatar.offset[rows] @ turn.T, atol=1e-5, rtol=0)
    skinned = avatar.posed(bones)
    torch.testing.assert_close(g.means[: rows[0]], skinned.means[: rows[0]])  # the body is unchanged
    torch.testing.assert_close(skinned.means[rows], avatar.canonical_positions()[rows], atol=1e-5, rtol=0)


def test_state_and_file_round_trip(tmp_path, anny_star, template, cloth_rows, fitted):
    avatar = dressed_avatar(template, cloth_rows, fitted[0])
    fresh = GaussianAvatar(template, SMALL)
    fresh.load_state_dict(avatar.state_dict())  # a fresh avatar takes the garment's sizes from the state
    assert fresh.has_garment and torch.equal(fresh.garment_faces, avatar.garment_faces)
    bones, _ = anny_star.forward(anny_star.canonical_pose[None])
    moved = avatar.t_verts[avatar.garment_index] + 0.01
    for a, b in ((avatar.posed(bones, garment=moved), fresh.posed(bones, garment=moved)),):
        torch.testing.assert_close(a.means, b.means, rtol=0, atol=0)
    save_avatar(tmp_path / "a.pt", avatar_file(avatar, "anny", {}, {"name": "t", "fps": 30.0}))
    loaded, _ = load_avatar(tmp_path / "a.pt")
    assert loaded.has_garment and torch.equal(loaded.garment_physics, avatar.garment_physics)
    torch.testing.assert_close(loaded.posed(bones, garment=moved).means, avatar.posed(bones, garment=moved).means)


def test_simulation_keeps_the_pins_on_the_body_and_the_rest_outside(anny_star, template, cloth_rows, fitted):
    avatar = dressed_avatar(template, cloth_rows, fitted[0])
    motion = builtin_motion("turn_and_swing", anny_star, duration=0.3)
    track = simulate_garment(avatar, anny_star, motion.poses, motion.transl, motion.fps)
    rows = avatar.garment_index
    assert track.shape == (motion.num_frames, rows.numel(), 3) and bool(torch.isfinite(track).all())
    bones, body_verts = anny_star.forward(motion.poses, transl=motion.transl)
    pins = avatar.garment_pinned
    skinned, _ = skin_points(avatar.t_verts[rows][pins], bones, avatar.t_skin_weights[rows][pins],
                             avatar.t_skin_indices[rows][pins])  # fmt: skip
    torch.testing.assert_close(track[:, pins], skinned, atol=1e-4, rtol=0)
    free = torch.ones(rows.numel(), dtype=torch.bool)
    free[pins] = False
    depth = -body_signed_distance(track[-1][free], body_verts[-1], anny_star.template.faces)
    assert float((depth > 0.01).float().mean()) < 0.01, "free garment vertices stay out of the body"
    with pytest.raises(ValueError, match="no garment mesh"):
        simulate_garment(GaussianAvatar(template, SMALL), anny_star, motion.poses, motion.transl, motion.fps)


def test_animation_simulates_the_garment(anny_star, template, cloth_rows, fitted):
    avatar = dressed_avatar(template, cloth_rows, fitted[0])
    motion = builtin_motion("turn_and_swing", anny_star, duration=0.2)
    with torch.no_grad():
        with pytest.raises(ValueError, match="fps"):
            next(drive_motion(avatar, anny_star, motion.poses, motion.transl, 2))
        frames = list(drive_motion(avatar, anny_star, motion.poses, motion.transl, 2, use_closim=False, fps=motion.fps))
        track = simulate_garment(avatar, anny_star, motion.poses, motion.transl, motion.fps)
    rows = avatar.garment_index
    assert len(frames) == motion.num_frames
    for t, frame in enumerate(frames):
        expected = track[t] + (avatar.garment_rotations(track[t]) @ avatar.offset[rows][..., None])[..., 0]
        torch.testing.assert_close(frame.gaussians.means[rows], expected, atol=1e-5, rtol=0)


def test_transfer_moves_the_garment_onto_another_body(anny_star, body_b, template, cloth_rows, fitted):
    a = dressed_avatar(template, cloth_rows, fitted[0])
    b = GaussianAvatar(template_from_body(body_b, upsampled=False), SMALL)
    c, result = transfer_avatar(a, b)
    n = b.num_gaussians
    assert c.num_gaussians == n + a.garment_index.numel() and int(c.garment_start) == n
    torch.testing.assert_close(c.t_verts[:n], b.t_verts)
    moved = c.t_verts[c.garment_index]
    assert not torch.allclose(moved, a.t_verts[a.garment_index]), "the garment takes the heavier body's shape"
    inside = body_signed_distance(moved, b.t_verts, b.t_faces) < 0
    assert float(inside.float().mean()) < 0.01 and result.report.inside_after <= result.report.inside_before
    torch.testing.assert_close(c.color[c.garment_index], a.color[a.garment_index])
    for p, q in zip(c.closim.parameters(), a.closim.parameters(), strict=True):
        assert torch.equal(p, q)
    # C's garment's CloSim keeps A's features; its body is B's, and C without its garment is B again.
    torch.testing.assert_close(c.canonical_features()[c.garment_index], a.canonical_features()[a.garment_index])
    back = without_garment(c)
    assert back.num_gaussians == n and not back.has_garment and not bool(back.cloth.any())
    torch.testing.assert_close(back.color, b.color)
    again, _ = transfer_avatar(a, c)  # onto a body that wears a garment mesh: B's garment is replaced
    assert again.num_gaussians == c.num_gaussians

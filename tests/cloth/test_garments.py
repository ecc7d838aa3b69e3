"""Garment templates on the proxy body: topology, orientation, clearance, UVs, weights, attachments."""

from __future__ import annotations

import pytest
import torch
from proxy_body import NUM_BONES

from monocloth_warp.cloth import make_garment, make_skirt
from monocloth_warp.kernels import bending_stencils, body_signed_distance

NAMES = ["skirt", "dress", "shorts", "trousers", "tshirt"]


@pytest.mark.parametrize("name", NAMES)
def test_garment_is_a_clean_outward_mesh_clear_of_the_body(name, body, garments):
    g = garments[name]
    assert g.name == name
    bending_stencils(g.faces)  # manifold and consistently oriented, or it raises
    x = g.verts.double().requires_grad_(True)
    d = body_signed_distance(x, body.verts.double(), body.faces)
    assert float(d.detach().min()) > 0.005, "garment starts inside or touching the body"
    (outward,) = torch.autograd.grad(d.sum(), x)
    tri = g.verts.double()[g.faces]
    normal = torch.linalg.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    facing = (normal * outward[g.faces].mean(dim=1)).sum(-1)
    assert float((facing > 0).double().mean()) > 0.95


@pytest.mark.parametrize("name", NAMES)
def test_garment_uvs_weights_and_pins(name, garments):
    g = garments[name]
    assert g.uv_faces.shape == g.faces.shape
    assert int(g.uv_faces.max()) < g.uvs.shape[0]
    assert float(g.uvs.min()) >= 0.0 and float(g.uvs.max()) <= 1.0
    uv_tri = g.uvs[g.uv_faces]
    uv_area = (uv_tri[:, 1] - uv_tri[:, 0])[:, 0] * (uv_tri[:, 2] - uv_tri[:, 0])[:, 1] - (uv_tri[:, 1] - uv_tri[:, 0])[
        :, 1
    ] * (uv_tri[:, 2] - uv_tri[:, 0])[:, 0]
    assert bool((uv_area.abs() > 0).all()), "a triangle collapses in UV space"
    assert g.skin_weights.shape == (g.verts.shape[0], NUM_BONES)
    torch.testing.assert_close(g.skin_weights.sum(1), torch.ones(g.verts.shape[0]))
    assert g.pinned.numel() > 0 and g.pinned.unique().numel() == g.pinned.numel()
    assert int(g.pinned.max()) < g.verts.shape[0]
    assert g.attachment


def test_pin_targets_follow_the_bones(garments):
    g = garments["skirt"]
    identity = torch.eye(4).expand(1, NUM_BONES, 4, 4)
    torch.testing.assert_close(g.pin_targets(identity)[0], g.verts[g.pinned])
    moved = identity.clone()
    moved[..., :3, 3] = torch.tensor([0.1, 0.2, 0.3])
    torch.testing.assert_close(g.pin_targets(moved)[0], g.verts[g.pinned] + torch.tensor([0.1, 0.2, 0.3]))
    assert g.skinned(moved).shape == (1, g.verts.shape[0], 3)


def test_waistband_follows_the_torso(garments):
    """The skirt's pinned waistband borrows its weights from the torso bone (0), not the arms or legs."""
    g = garments["skirt"]
    assert float(g.skin_weights[g.pinned, 0].mean()) > 0.9


def test_dress_is_longer_and_looser_than_the_skirt(garments):
    skirt, dress = garments["skirt"], garments["dress"]
    assert float(dress.verts[:, 1].max()) > float(skirt.verts[:, 1].max())
    hem_width = lambda g: float(g.verts[:, 0].max() - g.verts[:, 0].min())  # noqa: E731
    assert hem_width(dress) > hem_width(skirt)


def test_spacing_controls_resolution(body, garments):
    fine = make_skirt(body, spacing=0.035)
    assert fine.verts.shape[0] > 1.5 * garments["skirt"].verts.shape[0]


def test_unknown_garment_is_rejected(body):
    with pytest.raises(ValueError, match="name"):
        make_garment("cape", body)

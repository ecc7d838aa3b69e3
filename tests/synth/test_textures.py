"""Procedural textures and baking 3D positions into texture space."""

from __future__ import annotations

import numpy as np
import torch

from monocloth_warp.kernels.uvbake import uv_positions
from monocloth_warp.synth import textures
from monocloth_warp.synth.shapes import tube
from monocloth_warp.synth.textures import dilate


def test_fabrics_and_skin_are_deterministic_and_in_range():
    size = (64, 64)
    for make in (textures.stripes, textures.checks, textures.floral_print, textures.skin, textures.hair):
        a, b = make(size=size, seed=2), make(size=size, seed=2)
        assert a.shape == (64, 64, 3) and a.dtype == np.float32 and np.array_equal(a, b)
        assert a.min() >= 0 and a.max() <= 1 and a.std() > 0.005, make.__name__
    assert not np.array_equal(textures.skin(size=size, seed=1), textures.skin(size=size, seed=2))


def test_noise_tiles_seamlessly():
    n = textures.noise((64, 48), 4, seed=0)
    inner = np.abs(np.diff(n, axis=1)).max()
    wrap = np.abs(n[:, 0] - n[:, -1]).max()
    assert wrap <= 1.5 * inner and np.abs(n[0] - n[-1]).max() <= 1.5 * np.abs(np.diff(n, axis=0)).max()


def test_uv_positions_of_a_tube():
    radius, height = 0.1, 0.5
    verts, faces, uvs, uv_faces = tube([radius, radius], [0.0, height], segments=64)
    pos, covered = uv_positions(verts, faces, uvs, uv_faces, (128, 32))
    assert covered.all()
    rows, cols = np.mgrid[0:32, 0:128] + 0.5
    u, v = cols / 128, 1 - rows / 32
    assert np.allclose(pos[..., 1], v * height, atol=1e-5)
    angle = np.arctan2(pos[..., 0], pos[..., 2]) % (2 * np.pi)
    assert np.allclose(angle, 2 * np.pi * u, atol=2e-2)  # chords of a 64-gon
    assert np.allclose(np.hypot(pos[..., 0], pos[..., 2]), radius, atol=2e-4)


def test_dilate_fills_a_border():
    tex = np.zeros((8, 8, 3), np.float32)
    covered = np.zeros((8, 8), bool)
    tex[2:6, 2:6], covered[2:6, 2:6] = 0.7, True
    out = dilate(tex, covered, 2)
    assert np.allclose(out[0:8, 0:8], 0.7)


def test_face_and_hand_detail_land_by_position():
    # A head: a sphere-like tube of radius 0.09 facing +z, baked at fine resolution.
    heights = np.linspace(-0.09, 0.09, 40)
    radii = np.sqrt(np.maximum(0.09**2 - heights**2, 1e-6))
    verts, faces, uvs, uv_faces = tube(radii, heights, segments=96)
    pos, covered = uv_positions(verts, faces, uvs, uv_faces, (512, 256))
    base = np.full((256, 512, 3), 0.8, np.float32)
    face = textures.paint_face(base.copy(), pos, covered, textures.HeadFrame(centre=(0, 0, 0)), iris=(0.0, 0.3, 0.9))
    dist = lambda p: np.linalg.norm(pos - np.asarray(p), axis=-1)  # noqa: E731
    eye = np.unravel_index(np.argmin(dist((0.032, 0.012, 0.085)) + 9 * ~covered), covered.shape)
    mouth = np.unravel_index(np.argmin(dist((0.0, -0.045, 0.075)) + 9 * ~covered), covered.shape)
    back = np.unravel_index(np.argmin(dist((0.0, 0.0, -0.09))), covered.shape)
    assert face[eye][2] > face[eye][0] + 0.2 or face[eye].max() < 0.15  # blue iris or the pupil
    assert face[mouth][0] > face[mouth][2] + 0.15  # lips
    assert np.allclose(face[back], 0.8)  # nothing painted on the back of the head
    dark = (0.1, 0.05, 0.02)
    haired = textures.paint_hair(face.copy(), pos, covered, textures.HeadFrame(centre=(0, 0, 0)), color=dark)
    top = np.unravel_index(np.argmin(dist((0.0, 0.085, 0.02))), covered.shape)
    assert haired[back].max() < 0.3 and haired[top].max() < 0.3  # hair on the crown and the back
    assert np.allclose(haired[eye], face[eye]) and np.allclose(haired[mouth], face[mouth])  # the face stays
    # A finger along +y with its nail on +z.
    verts, faces, uvs, uv_faces = tube([0.008, 0.008], [0.0, 0.06], segments=48, cap=True)
    pos, covered = uv_positions(verts, faces, uvs, uv_faces, (256, 256))
    base = np.full((256, 256, 3), 0.5, np.float32)
    hand = textures.paint_hands(base.copy(), pos, covered, np.array([[0, 0.06, 0]]), np.array([[0, 1.0, 0]]),
                                np.array([[0, 0, 1.0]]), nail=(1.0, 0.2, 0.2))  # fmt: skip
    nail = np.unravel_index(np.argmin(np.linalg.norm(pos - [0, 0.053, 0.008], axis=-1)), covered.shape)
    palm = np.unravel_index(np.argmin(np.linalg.norm(pos - [0, 0.053, -0.008], axis=-1)), covered.shape)
    assert hand[nail][0] > 0.8 and np.allclose(hand[palm], 0.5)


def test_tube_shapes():
    verts, faces, uvs, uv_faces = tube([0.1, 0.2, 0.1], [0, 1, 2], segments=8, cap=True)
    assert verts.shape == (25, 3) and faces.shape == (40, 3) and uv_faces.shape == faces.shape
    assert int(uv_faces.max()) < uvs.shape[0] and int(faces.max()) < verts.shape[0]
    n = torch.linalg.cross(verts[faces[:, 1]] - verts[faces[:, 0]], verts[faces[:, 2]] - verts[faces[:, 0]])
    side = n[:32]
    centre = verts[faces[:32]].mean(1)
    assert ((side[:, [0, 2]] * centre[:, [0, 2]]).sum(1) > 0).all()  # outward


def test_body_texture_composes_skin_face_and_nails():
    heights = np.linspace(-0.09, 0.09, 24)
    radii = np.sqrt(np.maximum(0.09**2 - heights**2, 1e-6))
    verts, faces, uvs, uv_faces = tube(radii, heights, segments=48)
    tex = textures.body_texture(verts, faces, uvs, uv_faces, head=textures.HeadFrame(centre=(0, 0, 0)), size=(128, 64))
    plain = textures.body_texture(verts, faces, uvs, uv_faces, size=(128, 64))
    assert tex.shape == (64, 128, 3) and np.array_equal(plain, textures.skin((128, 64)))
    assert np.abs(tex - plain).max() > 0.3  # face and hair were painted

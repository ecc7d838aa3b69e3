"""Geometry priors: the inflated silhouette against closed forms, and how the cues combine."""

from __future__ import annotations

import numpy as np
import pytest

from monocloth_warp.data.geometry_priors import geometry_priors, height_normals, inflate


def _disc(size: int, radius: float) -> np.ndarray:
    yy, xx = np.mgrid[:size, :size] + 0.5
    return (xx - size / 2) ** 2 + (yy - size / 2) ** 2 < radius**2


def test_a_strip_inflates_to_a_half_cylinder():
    mask = np.zeros((400, 81), bool)
    mask[2:-2, 20:61] = True  # columns 20..60: half-width 21 about the centre column 40 (h = 0 one past each edge)
    heights = inflate(mask)
    x = np.arange(20, 61) - 40.0
    expected = np.sqrt(21.0**2 - x**2)
    # Far from the strip's ends the cross-section is the half circle √(R² − x²) (the 5-point
    # Laplacian is exact on quadratics, so the only error is the strip's finite length).
    assert np.abs(heights[200, 20:61] - expected).max() < 0.01 * 21.0
    assert heights[~mask].max() == 0.0


def test_a_disc_inflates_to_a_dome_whose_normals_turn_outward():
    mask = _disc(64, 24.0)
    normals = height_normals(inflate(mask), mask)
    norms = np.linalg.norm(normals, axis=-1)
    assert np.allclose(norms[mask], 1.0, atol=1e-5) and np.all(norms[~mask] == 0.0)
    assert np.all(normals[mask][:, 2] < 0.0)  # facing the camera (OpenCV: z forward)
    np.testing.assert_allclose(normals[32, 32], [0.0, 0.0, -1.0], atol=0.05)  # the top faces the camera
    # Near the outline the normal lies almost in the image plane and points away from the centre.
    right, bottom = normals[32, 32 + 22], normals[32 + 22, 32]
    assert right[0] > 0.8 and abs(right[1]) < 0.1
    assert bottom[1] > 0.8 and abs(bottom[0]) < 0.1


def test_an_empty_mask_gives_no_heights_and_a_bad_mask_is_refused():
    assert not inflate(np.zeros((8, 8), bool)).any()
    with pytest.raises(ValueError, match=r"mask: expected \[H, W\]"):
        inflate(np.zeros((4, 4, 3), bool))


def test_the_cues_combine_per_pixel():
    h, w = 32, 32
    mask = np.zeros((h, w), bool)
    mask[4:28, 8:24] = True
    cloth = np.zeros((h, w), bool)
    cloth[16:28, 8:24] = True  # the lower half is garment
    hit = np.zeros((h, w), bool)
    hit[4:24, 10:22] = True  # the body covers less than the mask
    body_n = np.zeros((h, w, 3), np.float32)
    body_n[hit] = (0.6, 0.0, -0.8)
    body_d = np.where(hit, 2.5, 0.0).astype(np.float32)
    normals, depth = geometry_priors(mask, cloth, body_n, body_d, hit)
    silhouette = height_normals(inflate(mask), mask)
    skin_hit, cloth_hit, missed = hit & ~cloth, hit & cloth, mask & ~hit
    np.testing.assert_allclose(normals[skin_hit], body_n[skin_hit], atol=1e-6)
    np.testing.assert_allclose(normals[missed], silhouette[missed], atol=1e-6)
    mixed = body_n[cloth_hit] + silhouette[cloth_hit]
    np.testing.assert_allclose(normals[cloth_hit], mixed / np.linalg.norm(mixed, axis=-1, keepdims=True), atol=1e-6)
    assert np.all(normals[~mask] == 0.0)
    # Depth only where the body shows: skin hit by it; unknown (0) on the garment and elsewhere.
    assert np.all(depth[skin_hit] == 2.5) and np.all(depth[~skin_hit] == 0.0)

"""The preview: meshes land where the camera says, the nearer mesh wins, strips tile, PNGs are written atomically."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import trimesh

from monocloth_warp.atomic import write_png
from monocloth_warp.data.cameras import intrinsics_from_fov, look_at
from monocloth_warp.synth.preview import render, render_strip


def test_render_puts_a_sphere_at_the_image_centre():
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=0.2)
    view = look_at((0.0, 0.0, 2.0), (0.0, 0.0, 0.0))
    image = render([(sphere.vertices, sphere.faces, (1.0, 0.0, 0.0))], view, intrinsics_from_fov(35.0, 64, 48), 64, 48)
    assert image.shape == (48, 64, 3) and image.dtype == np.uint8
    rgb = image.astype(np.int32)
    red = rgb[..., 0] > rgb[..., 1] + 40
    ys, xs = np.nonzero(red)
    assert red[24, 32] and not red[0, 0]
    assert abs(xs.mean() - 31.5) < 1.0 and abs(ys.mean() - 23.5) < 1.0
    # Focal length 0.5·48/tan(17.5°) ≈ 76 px: the sphere's silhouette radius is about 76·0.2/2 ≈ 7.7 px.
    assert 6.5 < np.sqrt(red.sum() / np.pi) < 8.5


def test_nearer_mesh_wins_and_strip_tiles(tmp_path):
    far = trimesh.creation.box(extents=(1.0, 1.0, 0.1))
    near = trimesh.creation.icosphere(subdivisions=1, radius=0.2)
    near.apply_translation((0.0, 0.9, 0.5))
    far.apply_translation((0.0, 0.9, 0.0))
    frame = [(far.vertices, far.faces, (0.0, 0.0, 1.0)), (near.vertices, near.faces, (1.0, 0.0, 0.0))]
    strip = render_strip([frame, frame], width=40, height=60, eye=(0.0, 0.9, 3.0), target=(0.0, 0.9, 0.0), follow=False)
    assert strip.shape == (60, 80, 3)
    assert strip[30, 20, 0] > strip[30, 20, 2], "the sphere in front should hide the box"
    np.testing.assert_array_equal(strip[:, :40], strip[:, 40:])
    path = tmp_path / "sub" / "strip.png"
    write_png(path, strip)
    np.testing.assert_array_equal(cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB), strip)
    assert [p.name for p in path.parent.iterdir()] == ["strip.png"]


def test_write_png_rejects_a_bad_image(tmp_path):
    with pytest.raises((OSError, cv2.error)):
        write_png(tmp_path / "bad.png", np.zeros((0, 0, 3), dtype=np.uint8))
    assert list(tmp_path.iterdir()) == []

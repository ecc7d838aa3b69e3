"""Clothes painted onto the body (``synth/outfit.py``): the regions on the template, the label texture,
and the ``tight`` subject generated tiny — garment labels where the clothes are, skin elsewhere."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree

from monocloth_warp.avatar.cloth_skinning import resolve_cloth_skinning
from monocloth_warp.body.parts import FACE, LEFT_HAND
from monocloth_warp.data import DEFAULT_LABEL_MAP, load_subject
from monocloth_warp.synth import make_default_subject
from monocloth_warp.synth.anny_appearance import anny_appearance
from monocloth_warp.synth.default_subject import subject_preset
from monocloth_warp.synth.dressing import fabric_texture, skin_texture
from monocloth_warp.synth.outfit import OUTFIT_LABELS, paint_outfit
from monocloth_warp.training.data import FitData, video_leg_gap

SMALL = {"width": 48, "height": 48, "frames": 4, "texture_size": 256, "supersample": 1, "novel_views": 1}
TIGHT = dataclasses.replace(subject_preset("tight"), **SMALL, test_fraction=0.25)
BODY, UPPER, LOWER, SHOES = (DEFAULT_LABEL_MAP[n] for n in ("body", "upper_garment", "lower_garment", "shoes"))


@pytest.fixture(scope="module")
def body(load_anny):
    return load_anny(phenotype=dict(TIGHT.phenotype))


@pytest.fixture(scope="module")
def outfit(body):
    appearance = anny_appearance(body)
    skin = skin_texture(body, appearance, 256, TIGHT.skin_tone)
    return paint_outfit(body, appearance, skin, fabric_texture("stripes", 128), DEFAULT_LABEL_MAP), skin, appearance


@pytest.fixture(scope="module")
def tight(body, tmp_path_factory):
    return load_subject(make_default_subject(tmp_path_factory.mktemp("tight") / "subject", TIGHT))


def _nearest_vertex(body, at: np.ndarray) -> int:
    return int(cKDTree(body.template.verts.numpy()).query(at)[1])


def test_regions_on_the_template(body, outfit):
    """Head and hands are skin; chest, shoulders and upper arms wear the shirt, hips and thighs the
    trousers, the feet shoes; forearms are bare."""
    painted, _, _ = outfit
    labels = painted.vertex_labels
    parts = body.template.part_labels.numpy()
    assert set(np.unique(labels).tolist()) == {BODY, UPPER, LOWER, SHOES}
    assert (labels[parts == FACE] == BODY).all() and (labels[parts == LEFT_HAND] == BODY).all()
    joints = body.canonical_joints.numpy()

    def at(name: str, *, shift=(0.0, 0.0, 0.0)) -> int:
        return labels[_nearest_vertex(body, joints[body.data.bone(name)] + np.asarray(shift))]

    assert at("spine3", shift=(0.0, 0.0, 0.12)) == UPPER  # the chest
    assert at("left_shoulder", shift=(0.0, 0.06, 0.0)) == UPPER  # the top of the shoulder
    shoulder, elbow = joints[body.data.bone("left_shoulder")], joints[body.data.bone("left_elbow")]
    assert labels[_nearest_vertex(body, 0.75 * shoulder + 0.25 * elbow)] == UPPER  # inside the sleeve
    assert labels[_nearest_vertex(body, 0.5 * elbow + 0.5 * joints[body.data.bone("left_wrist")])] == BODY
    hip, knee = joints[body.data.bone("left_hip")], joints[body.data.bone("left_knee")]
    assert labels[_nearest_vertex(body, 0.5 * hip + 0.5 * knee)] == LOWER
    assert at("pelvis", shift=(0.0, 0.0, -0.12)) == LOWER  # the seat
    assert at("left_foot") == SHOES


def test_label_texture_agrees_with_the_vertices_and_the_paint(body, outfit):
    """At each triangle corner's UV the label texture says what the corner vertex's label says (but for
    a few along the garments' borders); the clothes change the texture, the skin is left as it was."""
    painted, skin, appearance = outfit
    h, w = painted.labels.shape
    uv = appearance.uvs[appearance.uv_faces.reshape(-1)]  # row for row the template's triangles
    corners = painted.vertex_labels[body.template.faces.numpy().reshape(-1)]
    cols = np.clip((uv[:, 0] * w).astype(int), 0, w - 1)
    rows = np.clip(((1.0 - uv[:, 1]) * h).astype(int), 0, h - 1)
    assert set(np.unique(painted.labels).tolist()) == {DEFAULT_LABEL_MAP[n] for n in OUTFIT_LABELS}
    assert (painted.labels[rows, cols] == corners).mean() > 0.95
    clothes = np.isin(painted.labels, (UPPER, LOWER, SHOES))
    changed = np.abs(painted.texture - skin).max(-1) > 0.02
    assert changed[clothes].mean() > 0.9 and changed[painted.labels == BODY].mean() < 0.05


def test_tight_subject_has_garment_labels_where_the_clothes_are(tight):
    """Every frame: shirt, trousers, shoes and skin labels; each labelled pixel's surface point lies on
    the ground-truth mesh of its class (the body's faces under that garment), skin pixels on neither."""
    meshes = tight.meshes
    assert set(meshes) == {"body", "tshirt", "trousers"}
    assert (meshes["tshirt"].label, meshes["trousers"].label) == ("upper_garment", "lower_garment")
    v = tight.frames
    assert torch.equal(v.masks, v.labels > 0)
    for i in range(len(tight)):
        f = tight.frame(i)
        assert {BODY, UPPER, LOWER} <= set(f.labels.unique().tolist())
        rows, cols = torch.nonzero(f.mask, as_tuple=True)
        z = f.depth[rows, cols].double()
        pix = torch.stack([cols + 0.5, rows + 0.5, torch.ones_like(z)], dim=1).double()
        cam = (torch.linalg.inv(f.K.double()) @ pix.T).T * z[:, None]
        world = ((cam - f.viewmat[:3, 3].double()) @ f.viewmat[:3, :3].double()).numpy()
        labels = f.labels[rows, cols].numpy()
        dist = {name: cKDTree(meshes[name].verts[i].numpy()).query(world)[0] for name in ("body", "tshirt", "trousers")}
        on_shirt, on_trousers = dist["tshirt"] < 0.015, dist["trousers"] < 0.015
        assert on_shirt[labels == UPPER].mean() > 0.9 and on_trousers[labels == LOWER].mean() > 0.9
        assert (~on_shirt & ~on_trousers)[labels == BODY].mean() > 0.8


def test_tight_trousers_keep_the_body_skinning(tight, body):
    assert tight.metadata["garment"]["name"] == "tshirt_trousers"  # the record, read here only to check
    data = FitData.from_subject(tight, body, torch.device("cpu"))
    evidence = video_leg_gap(data, body)  # what the fit reads: the video's labels between the legs
    assert resolve_cloth_skinning("auto", evidence) == "body" and evidence.covered <= 0.2 * evidence.points
    config = tight.metadata["default_subject"]["config"]
    assert config["shadow_samples"] == 0 and config["ambient"] == TIGHT.ambient


def test_bad_inputs(body, outfit):
    _, skin, appearance = outfit
    with pytest.raises(ValueError, match=r"label_map: expected the classes .* missing \['shoes'\]"):
        paint_outfit(body, appearance, skin, skin, {"body": 1, "upper_garment": 2, "lower_garment": 3})
    with pytest.raises(ValueError, match=r"skin, fabric: expected \[H, W, 3\]"):
        paint_outfit(body, appearance, skin[..., 0], skin, DEFAULT_LABEL_MAP)

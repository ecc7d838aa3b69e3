"""Loose-garment skinning: which bones are the legs, how the cloth rows are re-rigged, when auto picks it."""

from __future__ import annotations

import pytest
import torch

from monocloth_warp.avatar.cloth_skinning import (
    CLOTH_SKINNING,
    LegGapEvidence,
    hip_skinning,
    leg_bones,
    leg_gap_evidence,
    resolve_cloth_skinning,
    resolve_upsampled,
)
from monocloth_warp.cli.fit import CLOTH_SKINNING as CLI_CHOICES
from monocloth_warp.data.cameras import look_at


def test_leg_bones_of_anny(anny_star):
    legs, root = leg_bones(anny_star)
    names = anny_star.joint_names
    assert names[root] == "root"
    expected = {n for n in names if n.startswith(("upperleg", "lowerleg", "foot", "toe"))}
    assert {names[j] for j in torch.nonzero(legs)[:, 0].tolist()} == expected
    assert not legs[names.index("pelvis.L")] and not legs[names.index("spine01")]


def test_hip_skinning_moves_only_the_cloth_rows_leg_weights_to_the_root():
    legs = torch.tensor([False, False, True, True, False])  # bones 2 and 3 are a leg
    indices = torch.tensor([[2, 1, 4], [3, 2, 0], [1, 4, 0], [2, 3, 1]])
    cloth = torch.tensor([True, True, True, False])
    out = hip_skinning(indices, cloth, legs, root=0)
    assert out.tolist() == [[0, 1, 4], [0, 0, 0], [1, 4, 0], [2, 3, 1]]
    assert out.dtype == indices.dtype and indices.tolist()[0] == [2, 1, 4]  # input untouched


def test_hip_skinning_bad_inputs():
    legs = torch.tensor([False, True])
    with pytest.raises(ValueError, match="root"):
        hip_skinning(torch.zeros(3, 2, dtype=torch.int64), torch.ones(3, dtype=torch.bool), legs, root=1)
    with pytest.raises(ValueError, match="cloth"):
        hip_skinning(torch.zeros(3, 2, dtype=torch.int64), torch.ones(4, dtype=torch.bool), legs, root=0)


def test_resolve_cloth_skinning():
    assert CLI_CHOICES == CLOTH_SKINNING
    loose, tight, unseen = LegGapEvidence(40, 36, 9), LegGapEvidence(40, 2, 9), LegGapEvidence(5, 5, 1)
    assert resolve_cloth_skinning("auto", loose) == "hips"
    assert resolve_cloth_skinning("auto", tight) == "body"
    assert resolve_cloth_skinning("auto", unseen) == "body"  # too few points to tell: the legs' skinning
    assert resolve_cloth_skinning("body", loose) == "body" and resolve_cloth_skinning("hips") == "hips"
    with pytest.raises(ValueError, match=r"model\.cloth_skinning"):
        resolve_cloth_skinning("legs", loose)
    with pytest.raises(ValueError, match="leg-gap evidence"):
        resolve_cloth_skinning("auto")
    assert "90% of 40 points" in loose.describe() and "skirt or dress" in loose.describe()
    assert "follows the legs" in tight.describe() and "too few" in unseen.describe()


def test_resolve_upsampled():
    loose, tight, unseen = LegGapEvidence(40, 36, 9), LegGapEvidence(40, 2, 9), LegGapEvidence(5, 5, 1)
    assert resolve_upsampled("auto", tight) is True  # clothing that follows the body: the dense template
    assert resolve_upsampled("auto", loose) is False  # a skirt or dress: the base mesh
    assert resolve_upsampled("auto", unseen) is True  # too few points to tell: as the legs' skinning
    assert resolve_upsampled(True, loose) is True and resolve_upsampled(False) is False
    with pytest.raises(ValueError, match=r"model\.upsampled: expected true, false or 'auto'"):
        resolve_upsampled("yes", tight)
    with pytest.raises(ValueError, match="leg-gap evidence"):
        resolve_upsampled("auto")


def _star_frames(body, eyes):
    """The star-posed body (legs apart) seen from each eye: camera-frame vertices, hips and knees, K, 64²."""
    pose = body.identity_pose(1)
    out = body(pose)
    joints = body.joints(pose)[0, [body.data.bone(n) for n in ("left_hip", "right_hip", "left_knee", "right_knee")]]
    verts, legs = [], []
    for eye in eyes:
        view = look_at(eye, (0.0, -0.2, 0.0)).float()
        verts.append(out.verts[0] @ view[:3, :3].T + view[:3, 3])
        legs.append(joints @ view[:3, :3].T + view[:3, 3])
    K = torch.tensor([[70.0, 0.0, 32.0], [0.0, 70.0, 32.0], [0.0, 0.0, 1.0]]).expand(len(eyes), 3, 3)
    return torch.stack(verts), torch.stack(legs), K


def test_leg_gap_evidence_reads_the_cloth_between_the_legs(anny_star):
    verts, legs, K = _star_frames(anny_star, [(0.0, 0.0, 3.0), (0.3, 0.1, -3.0)])  # front and back
    dress = torch.ones(2, 64, 64, dtype=torch.bool)  # cloth everywhere: over the gap too
    trousers = torch.zeros(2, 64, 64, dtype=torch.bool)
    rows = torch.arange(64)[:, None].expand(64, 64)
    a, b, c = (leg_gap_evidence(verts, legs, K, m) for m in (dress, trousers, (rows < 33).expand(2, 64, 64)))
    assert a.points == b.points == c.points >= 12 and a.frames == 2
    assert a.covered == a.points and a.loose
    assert b.covered == 0 and not b.loose
    assert 0 < c.covered < c.points  # the hips' end of the gap is cloth, the knees' end is not
    # A wider margin leaves fewer points; the side view, where the legs overlap, leaves none.
    assert leg_gap_evidence(verts, legs, K, dress, margin=0.12).points < a.points
    side = leg_gap_evidence(*_star_frames(anny_star, [(3.0, 0.0, 0.0)]), dress[:1])
    assert side.points == 0 and not side.loose and "too few" in side.describe()


def test_leg_gap_evidence_bad_inputs(anny_star):
    verts, legs, K = _star_frames(anny_star, [(0.0, 0.0, 3.0)])
    mask = torch.ones(1, 64, 64, dtype=torch.bool)
    for args, match in (
        ((verts[0], legs, K, mask), "verts"),
        ((verts, legs[:, :3], K, mask), "legs"),
        ((verts, legs, K[0], mask), "Ks"),
        ((verts, legs, K, mask[0]), "cloth_masks"),
    ):
        with pytest.raises(ValueError, match=match):
            leg_gap_evidence(*args)
    with pytest.raises(ValueError, match="margin"):
        leg_gap_evidence(verts, legs, K, mask, margin=0.0)

"""Loose-garment skinning: which bones are the legs, how the cloth rows are re-rigged, when auto picks it."""

from __future__ import annotations

import pytest
import torch

from monocloth_warp.avatar.rigging import CLOTH_SKINNING, hip_skinning, leg_bones, resolve_cloth_skinning
from monocloth_warp.cli.fit import CLOTH_SKINNING as CLI_CHOICES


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
    assert resolve_cloth_skinning("auto", {"garment": {"name": "dress"}}) == "hips"
    assert resolve_cloth_skinning("auto", {"garment": {"name": "skirt", "vertices": 10}}) == "hips"
    assert resolve_cloth_skinning("auto", {"garment": {"name": "trousers"}}) == "body"
    assert resolve_cloth_skinning("auto", {"generator": "frames"}) == "body"
    assert resolve_cloth_skinning("auto", {"garment": "dress"}) == "body"  # not the generators' record
    assert resolve_cloth_skinning("body", {"garment": {"name": "dress"}}) == "body"
    assert resolve_cloth_skinning("hips", {}) == "hips"
    with pytest.raises(ValueError, match=r"model\.cloth_skinning"):
        resolve_cloth_skinning("legs", {})

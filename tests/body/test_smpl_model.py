"""The SMPL backend on tiny synthetic model files (.npz and a chumpy-style .pkl), against the smplx
package's own SMPL model built from the arrays the fixture wrote (not from our reader)."""

from __future__ import annotations

import os
import sys

import numpy as np
import pytest
import roma
import smplx
import torch
from smplx.joint_names import SMPLH_JOINT_NAMES
from smplx.utils import Struct

from monocloth_warp.body import FACE, LEFT_HAND, RIGHT_HAND, load_body_model
from monocloth_warp.body.rig import SEMANTIC_JOINTS
from monocloth_warp.body.smpl_model import SMPL_JOINTS, SmplFileError

from .conftest import smplx_lbs, write_synthetic_smpl


def _load(path, **options):
    return load_body_model("smpl", model_path=path, dtype=torch.float64, upsample_vertices=0, **options)


def _reference(arrays) -> smplx.SMPL:
    return smplx.SMPL(model_path="unused", data_struct=Struct(**arrays), dtype=torch.float64)


def _random(batch: int, seed: int):
    g = torch.Generator().manual_seed(seed)
    rotvec = 0.5 * torch.randn(batch, 24, 3, generator=g, dtype=torch.float64)
    betas = torch.randn(batch, 10, generator=g, dtype=torch.float64)
    transl = torch.randn(batch, 3, generator=g, dtype=torch.float64)
    return roma.rotvec_to_rotmat(rotvec), betas, transl


@pytest.mark.parametrize("suffix", [".pkl", ".npz"])
def test_matchessmplx_lbs(suffix, tmp_path, smplx_cache, device):
    """canonical='rest': our forward equals smplx's SMPL LBS for random poses, betas and transl."""
    arrays = write_synthetic_smpl(tmp_path / f"SMPL_NEUTRAL{suffix}")
    body = _load(tmp_path, canonical="rest").to(device)
    pose, betas, transl = _random(3, seed=0)
    expected, joints = smplx_lbs(_reference(arrays), betas, pose, transl)
    _, verts = body.forward(pose.to(device), betas.to(device), transl.to(device))
    torch.testing.assert_close(verts.cpu(), expected, atol=1e-10, rtol=0)
    torch.testing.assert_close(body.joints(pose.to(device), betas.to(device), transl.to(device)).cpu(), joints)
    assert body.name == "smpl" and body.joint_names == SMPL_JOINTS and body.joint_names[:22] == SEMANTIC_JOINTS
    assert list(SEMANTIC_JOINTS) == SMPLH_JOINT_NAMES[:22]  # smplx's names of SMPL's body joints
    assert "chumpy" not in sys.modules


def test_betas_baked_into_templates(tmp_path, smplx_cache):
    """betas=: the rig is smplx's shaped rest and poses from it by default; the star templates equal
    the model's re-posing of that shape through the mean-shape basis (base and upsampled)."""
    arrays = write_synthetic_smpl(tmp_path / "SMPL_NEUTRAL.pkl")
    reference = _reference(arrays)
    pose, other, transl = _random(2, seed=1)
    betas = torch.linspace(-1.5, 2.0, 10, dtype=torch.float64)
    body = _load(tmp_path, canonical="rest", betas=betas)
    torch.testing.assert_close(body.default_shape, betas)
    rest, _ = smplx_lbs(reference, betas[None], torch.eye(3, dtype=torch.float64).expand(1, 24, 3, 3), transl[:1] * 0)
    torch.testing.assert_close(body.template.verts, rest[0], atol=1e-12, rtol=0)
    expected, _ = smplx_lbs(reference, betas[None], pose, transl)
    torch.testing.assert_close(body.forward(pose, transl=transl).verts, expected, atol=1e-10, rtol=0)
    expected, _ = smplx_lbs(reference, other, pose, transl)  # other betas still pose from the mean basis
    torch.testing.assert_close(body.forward(pose, other, transl).verts, expected, atol=1e-10, rtol=0)

    shaped = load_body_model("smpl", model_path=tmp_path, dtype=torch.float64, upsample_vertices=600, betas=betas)
    mean = load_body_model("smpl", model_path=tmp_path, dtype=torch.float64, upsample_vertices=600)
    for upsampled, tpl in ((False, shaped.template), (True, shaped.upsampled)):
        torch.testing.assert_close(tpl.verts, shaped.canonical_verts(betas[None], upsampled=upsampled)[0])
    assert not torch.allclose(shaped.template.verts, mean.template.verts)
    entries = [p.name for p in (smplx_cache / "body").iterdir()]
    assert sum(e.startswith("smpl-shape-") for e in entries) == 1  # the basis is shared
    assert sum(not e.startswith("smpl-shape-") for e in entries) == 3  # rest, star, star + betas


def test_part_labels_and_motions(smpl_dir, smplx_cache):
    from monocloth_warp.body.builtin_motions import builtin_motion

    body = _load(smpl_dir)
    cluster = body.template.part_labels.reshape(24, 6)  # one octahedron per joint
    for label, joints in ((LEFT_HAND, ("left_wrist", "left_hand")), (RIGHT_HAND, ("right_wrist", "right_hand"))):
        assert bool((cluster[[SMPL_JOINTS.index(j) for j in joints]] == label).all())
        assert int((body.template.part_labels == label).sum()) == 12
    head = cluster[SMPL_JOINTS.index("head")]
    assert head[4] == FACE and head[5] != FACE  # octahedron tip +z is the face, -z the back of the head
    motion = builtin_motion("walk", body, fps=10, duration=1.0)
    assert body.forward(motion.poses, transl=motion.transl).verts.shape == (11, 144, 3)


@pytest.mark.parametrize(
    "where, gender",
    [
        ("SMPL_FEMALE.npz", "female"),
        ("smpl/SMPL_MALE.pkl", "male"),
        ("basicModel_f_lbs_10_207_0_v1.0.0.pkl", "female"),
        ("smpl/basicmodel_m_lbs_10_207_0_v1.0.0.pkl", "male"),
        ("basicModel_neutral_lbs_10_207_0_v1.0.0.pkl", "neutral"),
    ],
)
def test_finds_the_file(where, gender, tmp_path, smplx_cache, monkeypatch):
    path = tmp_path / where
    path.parent.mkdir(exist_ok=True)
    write_synthetic_smpl(path)
    monkeypatch.setenv("MONOCLOTH_SMPL_DIR", str(tmp_path))
    assert str(path.resolve()) in load_body_model("smpl", gender=gender, upsample_vertices=0).source
    assert str(path.resolve()) in _load(path, gender="neutral").source  # a file is taken as given


def test_missing_file(tmp_path, monkeypatch):
    monkeypatch.delenv("MONOCLOTH_SMPL_DIR", raising=False)
    with pytest.raises(SmplFileError, match=r"No SMPL model given.*SMPL_NEUTRAL\.pkl.*smpl\.is\.tue\.mpg\.de"):
        load_body_model("smpl")
    with pytest.raises(FileNotFoundError, match=r"basicModel_f_lbs_10_207_0_v1\.0\.0\.pkl in .*MONOCLOTH_SMPL_DIR"):
        load_body_model("smpl", model_path=tmp_path, gender="female")
    with pytest.raises(ValueError, match="gender"):
        load_body_model("smpl", model_path=tmp_path, gender="other")
    with pytest.raises(ValueError, match="apply to name='smplx' only"):
        load_body_model("smpl", model_path=tmp_path, mano_vertex_ids="x.pkl")
    with pytest.raises(ValueError, match="betas apply to name='smpl' or 'smplx' only"):
        load_body_model("anny", betas=[1.0])


class _Evil:
    def __init__(self, target):
        self.target = target

    def __reduce__(self):
        return os.system, (f"touch {self.target}",)


def test_malformed_files(tmp_path, smplx_cache):
    npz, pkl = tmp_path / "SMPL_NEUTRAL.npz", tmp_path / "a" / "SMPL_NEUTRAL.pkl"
    pkl.parent.mkdir()
    arrays = write_synthetic_smpl(npz)
    np.savez(npz, **{k: v for k, v in arrays.items() if k != "J_regressor"})
    with pytest.raises(SmplFileError, match=r"lacks the SMPL arrays \['J_regressor'\]"):
        _load(npz)
    np.savez(npz, **{**arrays, "weights": arrays["weights"][:, :20]})
    with pytest.raises(SmplFileError, match=r"array 'weights' has shape \[144, 20\], expected \['V', 24\]"):
        _load(npz)
    np.savez(npz, **{**arrays, "f": arrays["f"] + 1000})
    with pytest.raises(SmplFileError, match=r"'f' indexes vertices outside \[0, 144\)"):
        _load(npz)
    write_synthetic_smpl(npz)
    with pytest.raises(ValueError, match=r"betas: 11 values, but .* has 10 shape coefficients"):
        _load(npz, betas=np.ones(11), num_betas=11)

    marker = tmp_path / "pwned"
    write_synthetic_smpl(pkl, extra={"evil": _Evil(marker)})
    with pytest.raises(SmplFileError, match=r"holds posix\.system, which is not part of a SMPL model; refusing"):
        _load(pkl)
    assert not marker.exists()
    write_synthetic_smpl(pkl, extra={"weights": {"not": "an array"}})
    with pytest.raises(SmplFileError, match="array 'weights' is a dict, expected a numeric array"):
        _load(pkl)
    write_synthetic_smpl(pkl, extra=lambda ch: {"shapedirs": ch()})  # a chumpy object with no stored x
    with pytest.raises(SmplFileError, match="array 'shapedirs' is a chumpy expression, not a stored array"):
        _load(pkl)
    pkl.write_bytes(b"not a pickle")
    with pytest.raises(SmplFileError, match="not a readable SMPL pickle"):
        _load(pkl)

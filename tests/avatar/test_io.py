"""The avatar file: version 2's window and feature override, reading version 1, refusing newer ones, the body
reference (version 3's shading: tests/avatar/test_shading.py)."""

from __future__ import annotations

import pytest
import torch

from monocloth_warp.avatar import AvatarConfig, GaussianAvatar, template_from_body
from monocloth_warp.avatar.closim import CloSimConfig
from monocloth_warp.avatar.io import (
    DEFAULT_WINDOW_SECONDS,
    VERSION,
    avatar_file,
    load_avatar,
    load_body_of,
    save_avatar,
)
from monocloth_warp.errors import UserError

SMALL = AvatarConfig(triplane_resolution=16, closim=CloSimConfig(hidden=8, mlp_hidden=8))


@pytest.fixture
def avatar(anny_star):
    torch.manual_seed(0)
    avatar = GaussianAvatar(template_from_body(anny_star, upsampled=False), SMALL)
    avatar.set_cloth(avatar.t_verts[:, 1] < -0.4)
    return avatar


def test_window_and_override_round_trip(tmp_path, avatar):
    index = torch.nonzero(avatar.cloth).flatten()[:50]
    values = torch.randn(50, 96, generator=torch.Generator().manual_seed(1))
    avatar.set_feature_override(index, values)
    path = tmp_path / "a.pt"
    save_avatar(path, avatar_file(avatar, "anny", {}, {"name": "a"}, window_seconds=0.1))
    loaded, info = load_avatar(path)
    assert info["window_seconds"] == 0.1 and info["version"] == VERSION == 3
    assert torch.equal(loaded.feature_override_index, index) and torch.equal(loaded.feature_override, values)
    features = loaded.canonical_features()
    torch.testing.assert_close(features[index], values, rtol=0, atol=0)
    others = torch.ones(avatar.num_gaussians, dtype=torch.bool)
    others[index] = False
    torch.testing.assert_close(features[others], loaded.triplane(loaded.t_verts)[others])
    assert list(tmp_path.iterdir()) == [path]  # written atomically: no temporary left behind


def test_no_window_stored_reads_as_the_default(tmp_path, avatar):
    save_avatar(tmp_path / "a.pt", avatar_file(avatar, "anny", {}, {}))
    info = load_avatar(tmp_path / "a.pt")[1]
    assert info["window_seconds"] == DEFAULT_WINDOW_SECONDS == 0.2 and info["closim"] is True
    save_avatar(tmp_path / "lbs.pt", avatar_file(avatar, "anny", {}, {}, closim=False))
    assert load_avatar(tmp_path / "lbs.pt")[1]["closim"] is False
    save_avatar(tmp_path / "b.pt", avatar_file(avatar, "anny", {}, {}, window_seconds=0.0))
    assert load_avatar(tmp_path / "b.pt")[1]["window_seconds"] == 0.0
    with pytest.raises(ValueError, match="window_seconds"):
        avatar_file(avatar, "anny", {}, {}, window_seconds=-1.0)
    assert load_avatar(tmp_path / "a.pt")[1]["pose_smoothing"] == 0.0
    save_avatar(tmp_path / "c.pt", avatar_file(avatar, "anny", {}, {}, pose_smoothing=0.05))
    assert load_avatar(tmp_path / "c.pt")[1]["pose_smoothing"] == 0.05
    data = avatar_file(avatar, "anny", {}, {})
    del data["pose_smoothing"]  # written before the fit could low-pass its poses
    torch.save(data, tmp_path / "d.pt")
    assert load_avatar(tmp_path / "d.pt")[1]["pose_smoothing"] == 0.0
    with pytest.raises(ValueError, match="pose_smoothing"):
        avatar_file(avatar, "anny", {}, {}, pose_smoothing=float("nan"))


def test_version_1_files_are_upgraded(tmp_path, avatar):
    data = avatar_file(avatar, "anny", {"canonical": "star"}, {"name": "old", "fps": 30.0})
    del data["window_seconds"], data["closim"]
    for key in ("feature_override", "feature_override_index"):
        del data["state"][key]
    data["version"] = 1
    torch.save(data, tmp_path / "v1.pt")
    loaded, info = load_avatar(tmp_path / "v1.pt")
    assert info["version"] == 1 and info["window_seconds"] == DEFAULT_WINDOW_SECONDS and info["closim"] is True
    assert info["subject"] == {"name": "old", "fps": 30.0}
    assert loaded.feature_override_index.numel() == 0
    for key, value in avatar.state_dict().items():
        assert torch.equal(loaded.state_dict()[key], value), key


def test_malformed_and_newer_files_are_refused(tmp_path, avatar):
    data = avatar_file(avatar, "anny", {}, {})
    data["version"] = VERSION + 1
    torch.save(data, tmp_path / "future.pt")
    with pytest.raises(ValueError, match=rf"version {VERSION + 1}; this monocloth_warp reads versions \(1, 2, 3\)"):
        load_avatar(tmp_path / "future.pt")
    data = avatar_file(avatar, "anny", {}, {})
    data["state"]["feature_override"] = torch.zeros(3, 96)  # no index rows for them
    torch.save(data, tmp_path / "broken.pt")
    with pytest.raises(ValueError, match="malformed avatar file"):
        load_avatar(tmp_path / "broken.pt")


def test_feature_override_checks_its_arguments(avatar):
    with pytest.raises(ValueError, match=r"features: expected shape \[2, 96\]"):
        avatar.set_feature_override(torch.tensor([0, 1]), torch.zeros(2, 95))
    with pytest.raises(ValueError, match="indices in"):
        avatar.set_feature_override(torch.tensor([avatar.num_gaussians]), torch.zeros(1, 96))
    with pytest.raises(ValueError, match="distinct"):
        avatar.set_feature_override(torch.tensor([3, 3]), torch.zeros(2, 96))
    avatar.set_feature_override(torch.tensor([3]), torch.zeros(1, 96))
    avatar.set_feature_override(torch.zeros(0, dtype=torch.int64), torch.zeros(0, 96))
    torch.testing.assert_close(avatar.canonical_features(), avatar.triplane(avatar.t_verts))


def test_body_reference(anny_star):
    info = {"body": {"model": "anny", "options": {}}}
    assert load_body_of(info).template.num_verts == anny_star.template.num_verts
    with pytest.raises(UserError, match="body model 'nobody'"):
        load_body_of({"body": {"model": "nobody", "options": {}}})
    with pytest.raises(UserError, match="cannot be loaded"):
        load_body_of({"body": {"model": "anny", "options": {"colour": "blue"}}})


def test_state_dicts_without_an_override_load_with_none(avatar):
    """Checkpoints and files written before the override existed load, and clear any override."""
    state = {k: v for k, v in avatar.state_dict().items() if not k.startswith("feature_override")}
    avatar.set_feature_override(torch.tensor([1, 2]), torch.ones(2, 96))
    avatar.load_state_dict(state)
    assert avatar.feature_override_index.numel() == 0 and avatar.feature_override.shape == (0, 96)
    state = avatar.state_dict()
    del state["feature_override"]  # half of it is a broken state dict, not an old one
    with pytest.raises(RuntimeError, match="feature_override"):
        avatar.load_state_dict(state)

"""SMPL and SMPL-X subjects in the fit: the body from the user's model file at the subject's betas,
SMPL poses placed by NeuMan's ``body_to_world``, and a few fit steps of a NeuMan scene end to end."""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

TESTS = Path(__file__).resolve().parents[1]
for folder in (TESTS, TESTS / "data"):
    if str(folder) not in sys.path:
        sys.path.insert(0, str(folder))

from body.conftest import write_synthetic_smpl, write_synthetic_smplx  # noqa: E402
from subject_fixtures import neuman_scene  # noqa: E402

from monocloth_warp.body import load_body_model  # noqa: E402
from monocloth_warp.body.smpl_model import SmplFileError  # noqa: E402
from monocloth_warp.cli import main  # noqa: E402
from monocloth_warp.data import Body, load_subject  # noqa: E402
from monocloth_warp.data.poses import body_poses  # noqa: E402
from monocloth_warp.errors import UserError  # noqa: E402
from monocloth_warp.training.run import body_for_subject  # noqa: E402

BETAS = torch.linspace(-1.0, 1.0, 10, dtype=torch.float64)


@pytest.fixture
def model_dirs(tmp_path, monkeypatch):
    """Synthetic SMPL and SMPL-X files in the environment variables, and a fresh project cache."""
    for folder in ("smpl", "smplx"):
        (tmp_path / folder).mkdir()
    write_synthetic_smpl(tmp_path / "smpl" / "SMPL_NEUTRAL.pkl")
    write_synthetic_smplx(tmp_path / "smplx" / "SMPLX_FEMALE.npz")
    monkeypatch.setenv("MONOCLOTH_SMPL_DIR", str(tmp_path / "smpl"))
    monkeypatch.setenv("MONOCLOTH_SMPLX_DIR", str(tmp_path / "smplx"))
    monkeypatch.setenv("MONOCLOTH_CACHE_DIR", str(tmp_path / "cache"))
    return tmp_path


def _subject(model: str, gender: str = "neutral", **shape) -> SimpleNamespace:
    return SimpleNamespace(name="s", body=Body(model, shape, gender=gender))


def test_body_for_subject_smpl_and_smplx(model_dirs, monkeypatch):
    body, options = body_for_subject(_subject("smpl", betas=BETAS))
    assert body.name == "smpl" and options["model_path"] == str(model_dirs / "smpl")
    torch.testing.assert_close(body.default_shape, BETAS.float())
    rebuilt = load_body_model("smpl", **options)  # the options stored in the avatar file rebuild it
    torch.testing.assert_close(rebuilt.upsampled.verts, body.upsampled.verts)
    mean, _ = body_for_subject(_subject("smpl"))
    assert not torch.allclose(mean.template.verts, body.template.verts)

    body, options = body_for_subject(_subject("smplx", "female", betas=BETAS))
    assert body.name == "smplx" and options["gender"] == "female"
    torch.testing.assert_close(body.default_shape, BETAS.float())

    with pytest.raises(UserError, match="betas has NaN"):
        body_for_subject(_subject("smpl", betas=torch.full((10,), float("nan"))))
    monkeypatch.delenv("MONOCLOTH_SMPL_DIR")
    with pytest.raises(SmplFileError, match="MONOCLOTH_SMPL_DIR"):
        body_for_subject(_subject("smpl", betas=BETAS))


def _rigid(rng: np.random.Generator) -> np.ndarray:
    """NeuMan's [4, 3] alignment (world = [v, 1] · A) of a random rotation and translation."""
    rot = Rotation.from_rotvec(rng.normal(size=3)).as_matrix()
    return np.concatenate([rot.T, rng.normal(scale=0.3, size=(1, 3))])


def _neuman(root: Path, scale: float = 1.0) -> None:
    """The NeuMan fixture with rigid (or uniformly scaled) alignments and a parsing prior."""
    truth = neuman_scene(root)
    rng = np.random.default_rng(1)
    align = {name: _rigid(rng) * np.array([[scale], [scale], [scale], [1.0]]) for name in truth["names"]}
    np.save(root / "alignments.npy", align, allow_pickle=True)
    parsing = root / "priors" / "parsing"
    parsing.mkdir(parents=True)
    (parsing / "labels.json").write_text(json.dumps({"0": "background", "1": "body", "2": "upper_garment"}))
    for name, mask in zip(truth["names"], truth["masks"], strict=True):
        labels = mask.astype(np.uint8)
        labels[: mask.shape[0] // 2] *= 2  # the top half of the person is a shirt
        assert cv2.imwrite(str(parsing / name), labels)


def test_body_poses_place_smpl_by_body_to_world(model_dirs, tmp_path):
    _neuman(tmp_path / "scene")
    subject = load_subject(tmp_path / "scene")
    body, _ = body_for_subject(subject)
    pose, transl = body_poses(subject, body)
    body_frame = dataclasses.replace(subject, poses={k: v for k, v in subject.poses.items() if k != "body_to_world"})
    pose0, transl0 = body_poses(body_frame, body)
    assert pose.shape == (5, 24, 3, 3) and not transl0.any()
    align = subject.poses["body_to_world"]  # every posed point x lands at R x + t
    expected = body.forward(pose0, transl=transl0).verts.double() @ align[:, :3, :3].mT + align[:, None, :3, 3]
    torch.testing.assert_close(body.forward(pose, transl=transl).verts.double(), expected, atol=2e-5, rtol=0)

    scaled = dataclasses.replace(subject, poses={**subject.poses, "body_to_world": align * torch.tensor(1.5)})
    scaled.poses["body_to_world"][:, 3, 3] = 1.0
    with pytest.raises(UserError, match=r"frames \[0, 1, 2, 3, 4\] scale the body by \[1\.5, 1\.5, 1\.5\]"):
        body_poses(scaled, body)
    sheared = dataclasses.replace(subject, poses={**subject.poses, "body_to_world": align.clone()})
    sheared.poses["body_to_world"][2, 0, 1] += 0.3
    with pytest.raises(UserError, match=r"frames \[2\] are not a rotation, scale and translation"):
        body_poses(sheared, body)
    smplx_body, _ = body_for_subject(_subject("smplx", "female"))
    with pytest.raises(ValueError, match=r"body_pose has 23 joints \(69 values\), the 'smplx' body model expects 21"):
        body_poses(subject, smplx_body)


def test_fit_neuman_scene_with_smpl(model_dirs, tmp_path, capsys):
    _neuman(tmp_path / "scene")
    out = tmp_path / "run"
    args = ["fit", str(tmp_path / "scene"), "--preset", "fast", "--out", str(out), "-q", "--no-eval"]
    args += ["--threads", "1", "--set", "optim.steps=3", "--set", "optim.decomposition_steps=2"]
    assert main(args) == 0, capsys.readouterr().err
    assert capsys.readouterr().out.strip() == str(out / "avatar.pt")
    saved = torch.load(out / "avatar.pt", map_location="cpu", weights_only=False)
    options = saved["body"]["options"]
    assert saved["body"]["model"] == "smpl" and options["model_path"] == str(model_dirs / "smpl")
    betas = load_subject(tmp_path / "scene").body.shape["betas"]
    assert options["betas"] == pytest.approx(betas.tolist())  # NeuMan's mean betas, baked in


def test_scaled_neuman_scene_is_moved_into_metres_for_the_smpl_body(model_dirs, tmp_path, capsys):
    """NeuMan's scaled alignment: the fit on the user's SMPL divides the scene by the scale, so the
    body is placed rigidly and every camera sees it where the scaled alignment put it."""
    from monocloth_warp.training.retarget import metric_subject, subject_for_avatar

    _neuman(tmp_path / "scene", scale=2.5)
    subject = load_subject(tmp_path / "scene")
    metric = metric_subject(subject)
    assert metric.metadata["world_scale"] == pytest.approx(2.5)
    body, _ = body_for_subject(metric)
    pose, transl = body_poses(metric, body)  # rigid now: no refusal
    body_frame = dataclasses.replace(subject, poses={k: v for k, v in subject.poses.items() if k != "body_to_world"})
    pose0, transl0 = body_poses(body_frame, body)
    verts = body.forward(pose0, transl=transl0).verts.double()
    align = subject.poses["body_to_world"].double()
    scene = verts @ align[:, :3, :3].mT + align[:, None, :3, 3]  # the body in NeuMan's scene units

    def pixels(points, views):
        cam = points @ views.viewmats[:, :3, :3].mT + views.viewmats[:, None, :3, 3]
        uv = cam @ views.Ks.mT
        return uv[..., :2] / uv[..., 2:]

    placed = body.forward(pose, transl=transl).verts.double()
    torch.testing.assert_close(pixels(placed, metric.frames), pixels(scene, subject.frames), atol=2e-3, rtol=0)
    torch.testing.assert_close(metric.frames.viewmats[:, :3, 3], subject.frames.viewmats[:, :3, 3] / 2.5)
    # The fit and its evaluation read the same metric scene.
    out = tmp_path / "run"
    args = ["fit", str(tmp_path / "scene"), "--preset", "fast", "--out", str(out), "-q", "--no-eval"]
    args += ["--threads", "1", "--set", "optim.steps=2", "--set", "optim.decomposition_steps=1"]
    assert main(args) == 0, capsys.readouterr().err
    again = subject_for_avatar(subject, "smpl", out)
    torch.testing.assert_close(again.frames.viewmats, metric.frames.viewmats)

"""SMPL / SMPL-X subjects fitted on Anny: metric world, silhouette fit, cache, `monocloth fit` and `eval`."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import roma
import torch

from monocloth_warp.body.retarget import SmplRetarget
from monocloth_warp.body.rig import SEMANTIC_JOINTS
from monocloth_warp.cli import main
from monocloth_warp.data import Body, load_subject
from monocloth_warp.errors import UserError
from monocloth_warp.training import retarget as rt
from monocloth_warp.training import run


def _subject_fixtures():
    """tests/data/subject_fixtures.py (the dataset layouts' writers), imported by path: tests/ is no package."""
    if "subject_fixtures" not in sys.modules:
        path = Path(__file__).resolve().parents[1] / "data" / "subject_fixtures.py"
        spec = importlib.util.spec_from_file_location("subject_fixtures", path)
        module = importlib.util.module_from_spec(spec)
        sys.modules["subject_fixtures"] = module
        spec.loader.exec_module(module)
    return sys.modules["subject_fixtures"]


QUICK = rt.RetargetConfig(phenotypes=("height",), key_frames=4, centre_steps=10, steps=8, batch_frames=2)


@pytest.fixture(scope="module")
def anny_base(load_anny):
    return load_anny(upsample_vertices=0)


@pytest.fixture(scope="module")
def smpl_tiny(tiny_subject, anny_base):
    """``tiny_subject`` with its Anny motion written as SMPL (the inverse map), its pelvis placed as if
    SMPL's rest pelvis were 20 cm below Anny's default one, and the ground-truth semantic joints."""
    body64 = anny_base.to(dtype=torch.float64)
    pose, transl = tiny_subject.poses["pose"].double(), tiny_subject.poses["transl"].double()
    rotvec = SmplRetarget(anny_base).from_body(pose)
    shift = torch.tensor([0.0, -0.2, 0.0], dtype=torch.float64)
    n = len(tiny_subject)
    subject = dataclasses.replace(
        tiny_subject,
        poses={"global_orient": rotvec[:, 0], "body_pose": rotvec[:, 1:].reshape(n, -1), "transl": transl - shift},
        body=Body("smpl", {"betas": torch.zeros(10, dtype=torch.float64)}),
    )
    drive = [anny_base.data.bone(j) for j in SEMANTIC_JOINTS]
    return subject, body64.joints(pose, transl=transl)[:, drive]


def joint_error(body, pose, transl, phenotype, truth) -> float:
    body64 = body.to(dtype=torch.float64)
    drive = [body.data.bone(j) for j in SEMANTIC_JOINTS]
    return float(
        (body64.joints(pose.double(), phenotype.double()[None], transl.double())[:, drive] - truth).norm(dim=-1).mean()
    )


def test_fit_reduces_silhouette_and_joint_errors(smpl_tiny, anny_base):
    subject, truth = smpl_tiny
    motion = rt.smpl_motion(subject)
    pose0, base0 = rt.initial_poses(SmplRetarget(anny_base), anny_base.to(dtype=torch.float64), motion)
    before = joint_error(anny_base, pose0, base0, anny_base.default_shape, truth)
    assert before == pytest.approx(0.2, abs=1e-6)  # the retarget alone is exact; only the pelvis is off
    config = dataclasses.replace(QUICK, key_frames=8, centre_steps=40, steps=30, batch_frames=4)
    result = rt.fit_retarget(subject, anny_base, config)
    assert result.after < result.before
    assert joint_error(anny_base, result.pose, result.transl, result.phenotype, truth) < 0.5 * before
    assert result.pose.shape == (len(subject), anny_base.num_joints, 3, 3) and result.transl.shape == (len(subject), 3)
    assert result.world_scale == 1.0 and float(result.pelvis_offset[1]) < -0.1
    # SMPL's joints, where the user's model file gives them, pull the body onto them too.
    guided = rt.fit_retarget(subject, anny_base, config, joint_targets=truth)
    error = joint_error(anny_base, result.pose, result.transl, result.phenotype, truth)
    assert joint_error(anny_base, guided.pose, guided.transl, guided.phenotype, truth) < error


def test_neuman_similarity_becomes_a_metric_world(smpl_tiny):
    subject, _ = smpl_tiny
    n, scale = len(subject), 2.5
    g = torch.Generator().manual_seed(0)
    rot = roma.rotvec_to_rotmat(torch.randn(n, 3, generator=g, dtype=torch.float64))
    similarity = torch.eye(4, dtype=torch.float64).repeat(n, 1, 1)
    similarity[:, :3, :3], similarity[:, :3, 3] = scale * rot, torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64)
    scene = dataclasses.replace(subject, poses={**subject.poses, "body_to_world": similarity})
    motion = rt.smpl_motion(scene)
    assert motion.world_scale == pytest.approx(scale)
    torch.testing.assert_close(motion.root, rot)
    torch.testing.assert_close(motion.offset, torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64).expand(n, 3) / scale)
    result = rt.RetargetResult(
        torch.eye(3).expand(n, 104, 3, 3), torch.zeros(n, 3), torch.full((6,), 0.5, dtype=torch.float64),
        scale, torch.zeros(3, dtype=torch.float64), torch.arange(n), 0.0, 0.0,
    )  # fmt: skip
    metric = rt.apply_retarget(scene, result)
    torch.testing.assert_close(metric.frames.viewmats[:, :3, 3], scene.frames.viewmats[:, :3, 3] / scale)
    torch.testing.assert_close(metric.frames.viewmats[:, :3, :3], scene.frames.viewmats[:, :3, :3])
    torch.testing.assert_close(metric.frames.depths, scene.frames.depths / scale)
    assert metric.body.model == "anny" and set(metric.poses) == {"pose", "transl"}

    skewed = similarity.clone()
    skewed[0, 0, 1] += 0.5
    with pytest.raises(UserError, match=r"body_to_world\[0\] is not a similarity"):
        rt.smpl_motion(dataclasses.replace(scene, poses={**scene.poses, "body_to_world": skewed}))
    scales = similarity.clone()
    scales[1, :3, :3] *= 1.2
    with pytest.raises(UserError, match="expected one scene scale"):
        rt.smpl_motion(dataclasses.replace(scene, poses={**scene.poses, "body_to_world": scales}))


def test_bad_smpl_poses_are_user_errors(smpl_tiny):
    subject, _ = smpl_tiny
    with pytest.raises(UserError, match=r"smpl poses need \['body_pose'\]"):
        rt.smpl_motion(dataclasses.replace(subject, poses={"global_orient": subject.poses["global_orient"]}))
    nan = subject.poses["body_pose"].clone()
    nan[0, 0] = float("nan")
    with pytest.raises(UserError, match="rotvec"):
        rt.smpl_motion(dataclasses.replace(subject, poses={**subject.poses, "body_pose": nan}))
    with pytest.raises(ValueError, match=r"retarget\.phenotypes: unknown"):
        rt.RetargetConfig(phenotypes=("wingspan",))


def test_retarget_is_cached_in_the_run_folder(smpl_tiny, anny_base, tmp_path):
    subject, _ = smpl_tiny
    lines: list[str] = []
    first = rt.retarget_subject(subject, tmp_path, QUICK, body=anny_base, log=lines.append)
    assert (tmp_path / rt.CACHE_FILE).is_file() and first.body.model == "anny"
    again = rt.retarget_subject(subject, tmp_path, QUICK, body=anny_base, log=lines.append)
    assert lines[-1] == f"retarget: read {tmp_path / rt.CACHE_FILE}"
    torch.testing.assert_close(again.poses["pose"], first.poses["pose"], atol=0, rtol=0)
    torch.testing.assert_close(again.body.shape["phenotype"], first.body.shape["phenotype"], atol=0, rtol=0)
    assert rt.subject_for_avatar(subject, "anny", tmp_path).poses["transl"].equal(first.poses["transl"])
    renamed = dataclasses.replace(subject.frames, names=tuple(f"other{i}" for i in range(len(subject))))
    with pytest.raises(UserError, match="delete it to retarget again"):
        rt.load_retarget(tmp_path / rt.CACHE_FILE, dataclasses.replace(subject, frames=renamed))
    np.savez(tmp_path / "bad.npz", format=np.array(1), pose=np.zeros(1))
    with pytest.raises(UserError, match="retarget file without"):
        rt.load_retarget(tmp_path / "bad.npz", subject)
    with pytest.raises(UserError, match=r"no retarget\.npz beside the avatar file"):
        rt.subject_for_avatar(subject, "anny", tmp_path / "elsewhere")


def _parsing_prior(root, stems, masks) -> None:
    """A parsing prior (body, and a garment on the upper half of each mask) so the fit has cloth labels."""
    folder = root / "priors" / "parsing"
    folder.mkdir(parents=True)
    for stem, mask in zip(stems, masks, strict=True):
        labels = mask.astype(np.uint8)
        rows = np.nonzero(mask.any(1))[0]
        labels[: (rows[0] + rows[-1]) // 2 + 1][mask[: (rows[0] + rows[-1]) // 2 + 1]] = 2
        assert cv2.imwrite(str(folder / f"{stem}.png"), labels)
    (folder / "labels.json").write_text(json.dumps({"0": "background", "1": "body", "2": "upper_garment"}))


def _neuman(root):
    info = _subject_fixtures().neuman_scene(root)
    # Real alignments are similarities (the fixture's are random matrices): scale 2, a turn, a shift.
    rot = roma.rotvec_to_rotmat(torch.tensor([0.1, 0.3, -0.2], dtype=torch.float64)).numpy()
    align = {name: np.vstack([2.0 * rot.T, [0.0, 0.1, 0.0]]) for name in info["names"]}
    np.save(root / "alignments.npy", align, allow_pickle=True)
    _parsing_prior(root, [n[:-4] for n in info["names"]], info["masks"])


def _peoplesnapshot(root):
    info = _subject_fixtures().peoplesnapshot_subject(root)
    _parsing_prior(root, [f"image_{i:04d}" for i in range(len(info["masks"]))], info["masks"])


@pytest.mark.parametrize("layout", ["neuman", "peoplesnapshot"])
def test_fit_and_eval_commands_on_smpl_layouts(layout, tmp_path, monkeypatch, capsys, anny_base):
    root = tmp_path / layout
    (_neuman if layout == "neuman" else _peoplesnapshot)(root)
    assert load_subject(root).body.model == "smpl"
    monkeypatch.setattr(run, "DEFAULT_RETARGET", QUICK)
    out = tmp_path / "run"
    steps = ["--set", "optim.steps=4", "--set", "optim.decomposition_steps=2", "--set", "optim.checkpoint_every=2"]
    assert main(["fit", str(root), "--preset", "fast", "--out", str(out), "-q", "--no-eval", *steps]) == 0
    assert (out / "avatar.pt").is_file() and (out / rt.CACHE_FILE).is_file()
    capsys.readouterr()
    # Resuming reads the same retarget (no refit) and is done.
    assert main(["fit", str(root), "--preset", "fast", "--out", str(out), "--no-eval", "--resume", *steps]) == 0
    assert f"retarget: read {out / rt.CACHE_FILE}" in capsys.readouterr().err
    assert main(["eval", str(out / "avatar.pt"), "--subject", str(root), "--out", str(tmp_path / "eval"), "-q"]) == 0
    metrics = json.loads((tmp_path / "eval" / "metrics.json").read_text())
    assert metrics

"""Evaluation of a fitted avatar on the tiny subject: the metrics file, the protocol, pose fitting."""

from __future__ import annotations

import copy
import dataclasses
import json
import math

import pytest
import roma
import torch

from monocloth_warp.avatar import render
from monocloth_warp.avatar.drive import drive_frame, window_position
from monocloth_warp.body.refine import PoseCorrections, PoseFitConfig
from monocloth_warp.evaluation.protocol import EvalConfig, evaluate, evaluation_poses
from monocloth_warp.evaluation.report import summary_table
from monocloth_warp.metrics import LPIPS, on_background, psnr, silhouette_iou
from monocloth_warp.training.config import preset, with_overrides
from monocloth_warp.training.trainer import Trainer

QUIET = {"log": lambda _line: None}


@pytest.fixture(scope="module")
def fitted(tiny_subject, anny_star, tmp_path_factory):
    """A few steps of the fast preset: colours initialised from the images, a cloth set, CloSim."""
    config = with_overrides(preset("fast"), {"optim.steps": 6, "optim.decomposition_steps": 3, "optim.log_every": 1})
    trainer = Trainer(config, tiny_subject, anny_star, {}, tmp_path_factory.mktemp("fit"), **QUIET)
    trainer.fit()
    return trainer


def heldout_only(subject, test: list[int]):
    """The subject with only ``test`` held out and no novel views (keeps a test to a few renders)."""
    splits = {"train": subject.splits["train"], "test": torch.tensor(test, dtype=torch.int64)}
    return dataclasses.replace(subject, splits=splits, novel_views=None)


def test_metrics_file(fitted, tiny_subject, tmp_path):
    out = tmp_path / "eval"
    metrics = evaluate(
        fitted.avatar, fitted.body, tiny_subject, out, window=fitted.window, corrections=fitted.corrections,
        history=fitted.history, fit_seconds=fitted.fit_seconds, **QUIET,
    )  # fmt: skip
    assert json.loads((out / "metrics.json").read_text()) == json.loads(json.dumps(metrics))
    for name in ("comparison.png", "curves.png"):
        assert (out / name).stat().st_size > 0
    assert metrics["heldout"]["frames"] == 2 and metrics["novel_view"]["views"] == 8
    for section in ("heldout", "novel_view"):
        s = metrics[section]
        assert 10 < s["psnr_masked"] < s["psnr"] < 60 and 0 < s["ssim"] <= 1
        assert s["lpips"] is None or s["lpips"] >= 0
        assert 0 < s["silhouette_iou"] <= 1
        rows = s["per_frame" if section == "heldout" else "per_view"]
        assert s["psnr"] == pytest.approx(sum(r["psnr"] for r in rows) / len(rows))
        assert s["silhouette_iou"] == pytest.approx(sum(r["silhouette_iou"] for r in rows) / len(rows))
    unavailable = metrics["lpips_note"].startswith("LPIPS unavailable")
    assert (metrics["heldout"]["lpips"] is None) == unavailable
    assert metrics["fit_seconds"] == fitted.fit_seconds
    assert metrics["protocol"]["window_half_width"] == fitted.window == 6
    assert metrics["temporal"]["pairs"] == 1 and metrics["temporal"]["flicker"] > 0
    cloth = metrics["cloth"]
    assert cloth["frames"] == 2 and cloth["gaussians"] == int(fitted.avatar.cloth.sum()) > 0
    assert 0 < cloth["chamfer_cm"] < 50
    assert 0 <= cloth["inside_body"] <= 1 and 0 <= cloth["inside_gt_body"] <= 1
    assert "heldout_fitted_poses" not in metrics and metrics["notes"] == []
    table = summary_table(metrics)
    assert "held-out frames" in table and f"{metrics['heldout']['psnr']:.2f}" in table
    assert f"{metrics['heldout']['silhouette_iou']:.4f}" in table


def test_heldout_metric_is_the_shared_forward_pass_on_white(fitted, tiny_subject, tmp_path):
    """Frame 8's PSNR by hand: window [2, 8, 9] at α = 6/7, rendered on white, both composited with the GT mask."""
    metrics = evaluate(fitted.avatar, fitted.body, heldout_only(tiny_subject, [8]), tmp_path, window=6, **QUIET)
    pose, transl = evaluation_poses(tiny_subject, fitted.body)
    window = [2, 8, 9]
    assert window_position(window, 8) == pytest.approx(6 / 7)
    with torch.no_grad():
        frame = drive_frame(fitted.avatar, fitted.body, pose[window], pose[8:9], transl[8:9], 6 / 7)
        views = tiny_subject.frames
        out = render(frame.gaussians, views.viewmats[8:9].float(), views.Ks[8:9].float(), 48, 48, torch.ones(3))
    mask = views.masks[8:9]
    gt = on_background(views.images[8:9].float() / 255, mask)
    pred = on_background(out.rgb, mask).clamp(0, 1)
    assert metrics["heldout"]["psnr"] == pytest.approx(float(psnr(pred, gt)), abs=1e-4)
    assert metrics["heldout"]["psnr_masked"] == pytest.approx(float(psnr(pred, gt, mask)), abs=1e-4)
    # The silhouette is the render's own, before the compositing that the PSNR sees.
    assert metrics["heldout"]["silhouette_iou"] == pytest.approx(float(silhouette_iou(out.alpha, mask)), abs=1e-6)


def test_training_corrections_apply_to_training_frames_only(fitted, tiny_subject):
    corrections = copy.deepcopy(fitted.corrections)
    with torch.no_grad():
        corrections.translations.fill_(0.05)
    stored_pose, stored_transl = evaluation_poses(tiny_subject, fitted.body)
    pose, transl = evaluation_poses(tiny_subject, fitted.body, corrections=corrections)
    train, test = tiny_subject.splits["train"], tiny_subject.splits["test"]
    torch.testing.assert_close(transl[train], stored_transl[train] + 0.05)
    assert torch.equal(transl[test], stored_transl[test]) and torch.equal(pose[test], stored_pose[test])
    with pytest.raises(ValueError, match="one row per frame"):
        evaluation_poses(tiny_subject, fitted.body, corrections=PoseCorrections(pose[:3], transl[:3]))


def test_pose_smoothing_low_passes_the_stored_poses_of_every_frame(fitted, tiny_subject, tmp_path):
    from monocloth_warp.body.motion import smooth_poses

    stored_pose, stored_transl = evaluation_poses(tiny_subject, fitted.body)
    pose, transl = evaluation_poses(tiny_subject, fitted.body, smoothing=0.1)  # σ = 1 frame at 10 fps
    want_pose, want_transl = smooth_poses(stored_pose.double(), stored_transl.double(), 0.1 * tiny_subject.fps)
    torch.testing.assert_close(pose, want_pose.float())
    torch.testing.assert_close(transl, want_transl.float())
    assert not torch.allclose(transl, stored_transl)  # the tiny subject turns and sways: a real change
    # the learned corrections still replace the training frames; the held-out ones keep the low-pass
    corrected, _ = evaluation_poses(tiny_subject, fitted.body, corrections=fitted.corrections, smoothing=0.1)
    test = tiny_subject.splits["test"]
    assert torch.equal(corrected[test], pose[test])
    subject = heldout_only(tiny_subject, [8, 9])
    metrics = evaluate(fitted.avatar, fitted.body, subject, tmp_path, EvalConfig(pose_smoothing=0.1), **QUIET)
    assert metrics["protocol"]["pose_smoothing_seconds"] == 0.1
    with pytest.raises(ValueError, match="pose_smoothing"):
        EvalConfig(pose_smoothing=-0.1)


def test_a_scrambled_avatar_scores_lower(fitted, tiny_subject, tmp_path):
    subject = heldout_only(tiny_subject, [8, 9])
    good = evaluate(fitted.avatar, fitted.body, subject, tmp_path / "good", **QUIET)
    scrambled = copy.deepcopy(fitted.avatar)
    with torch.no_grad():
        order = torch.randperm(scrambled.num_gaussians, generator=torch.Generator().manual_seed(0))
        scrambled.color.copy_(scrambled.color[order])
    bad = evaluate(scrambled, fitted.body, subject, tmp_path / "bad", **QUIET)
    assert bad["heldout"]["psnr"] < good["heldout"]["psnr"] - 2
    assert bad["heldout"]["ssim"] < good["heldout"]["ssim"]


def test_pose_fitting_recovers_perturbed_test_poses(fitted, tiny_subject, tmp_path):
    """The stored pose of held-out frame 9 is turned by 0.25 rad and shifted by 4 cm; fitting it brings
    the PSNR back to (about) that of the true pose, with the avatar untouched."""
    clean = heldout_only(tiny_subject, [9])
    pose, transl = clean.poses["pose"].clone(), clean.poses["transl"].clone()
    pose[9, 0] = roma.rotvec_to_rotmat(torch.tensor([0.0, 0.25, 0.0])).to(pose) @ pose[9, 0]
    transl[9, 0] += 0.04
    noisy = dataclasses.replace(clean, poses={"pose": pose, "transl": transl})
    before = {k: v.clone() for k, v in fitted.avatar.state_dict().items()}
    flags = [p.requires_grad for p in fitted.avatar.parameters()]
    config = EvalConfig(fit_test_poses=True, pose_fit=PoseFitConfig(steps=8, rotation_lr=3e-2, translation_lr=1e-2))
    true_pose = evaluate(fitted.avatar, fitted.body, clean, tmp_path / "clean", **QUIET)["heldout"]["psnr"]
    metrics = evaluate(fitted.avatar, fitted.body, noisy, tmp_path / "noisy", config, **QUIET)
    stored, refit = metrics["heldout"]["psnr"], metrics["heldout_fitted_poses"]["psnr"]
    assert stored < true_pose - 2, "the perturbation must cost"
    assert refit > stored + 2 and refit > true_pose - 1
    assert metrics["pose_fit"]["loss_last"] < metrics["pose_fit"]["loss_first"]
    assert metrics["pose_fit"]["frames"] == 1 and metrics["pose_fit"]["steps"] == 8
    assert metrics["novel_view_fitted_poses"]["views"] == 0 and metrics["novel_view_fitted_poses"]["psnr"] is None
    assert math.isfinite(metrics["cloth_fitted_poses"]["chamfer_cm"])
    for k, v in fitted.avatar.state_dict().items():
        assert torch.equal(v, before[k]), f"{k} changed"
    assert [p.requires_grad for p in fitted.avatar.parameters()] == flags
    assert "held-out, fitted poses" in summary_table(metrics)


def test_every_device_gives_the_same_metrics(fitted, tiny_subject, device, tmp_path):
    """The whole protocol (renders, cloth metrics, a short pose fit) on ``device``, against the CPU's numbers."""
    if device.type == "cpu":
        pytest.skip("the CPU is the reference; every other test runs there")
    subject = dataclasses.replace(heldout_only(tiny_subject, [8, 9]), novel_views=tiny_subject.novel_views)
    config = EvalConfig(fit_test_poses=True, pose_fit=PoseFitConfig(steps=2))
    metrics = evaluate(copy.deepcopy(fitted.avatar).to(device), fitted.body, subject, tmp_path / "dev", config, **QUIET)
    reference = evaluate(fitted.avatar, fitted.body, subject, tmp_path / "cpu", config, **QUIET)
    assert metrics["device"] == str(device) and metrics["heldout_fitted_poses"]["frames"] == 2
    for section in ("heldout", "novel_view", "heldout_fitted_poses"):
        assert metrics[section]["psnr"] == pytest.approx(reference[section]["psnr"], abs=0.05), section
    for key in ("chamfer_cm", "inside_body", "inside_gt_body"):
        assert metrics["cloth"][key] == pytest.approx(reference["cloth"][key], abs=0.01), key


def test_lpips_from_given_weight_files(fitted, tiny_subject, tmp_path):
    """Weight files in the two published layouts (values made up here: this checks the plumbing, not LPIPS)."""
    torch.manual_seed(0)
    network = LPIPS()
    for lin in network.lins:
        torch.nn.init.uniform_(lin.weight)  # LPIPS's calibration weights are non-negative
    backbone, linear = tmp_path / "alexnet.pth", tmp_path / "alex.pth"
    torch.save(network.net.state_dict(), backbone)
    torch.save({f"lin{k.replace('.', '.model.1.', 1)}": v for k, v in network.lins.state_dict().items()}, linear)
    config = EvalConfig(lpips_backbone=str(backbone), lpips_linear=str(linear))
    metrics = evaluate(
        fitted.avatar, fitted.body, heldout_only(tiny_subject, [8, 9]), tmp_path / "out", config, **QUIET
    )
    assert metrics["lpips_note"] == "LPIPS v0.1 (AlexNet)"
    assert metrics["heldout"]["lpips"] > 0 and all(r["lpips"] is not None for r in metrics["heldout"]["per_frame"])


def test_nothing_held_out_gives_nulls_and_notes(fitted, tiny_subject, tmp_path):
    config = EvalConfig(fit_test_poses=True)
    metrics = evaluate(fitted.avatar, fitted.body, heldout_only(tiny_subject, []), tmp_path, config, **QUIET)
    assert metrics["heldout"]["frames"] == 0 and metrics["heldout"]["psnr"] is None
    assert metrics["novel_view"]["views"] == 0 and metrics["temporal"]["flicker"] is None
    assert metrics["cloth"]["chamfer_cm"] is None and "heldout_fitted_poses" not in metrics
    assert any("no held-out" in note for note in metrics["notes"])
    assert json.loads((tmp_path / "metrics.json").read_text())["heldout"]["lpips"] is None
    assert "—" in summary_table(metrics)


def test_bad_arguments(fitted, tiny_subject, tmp_path):
    with pytest.raises(ValueError, match="window: expected"):
        evaluate(fitted.avatar, fitted.body, tiny_subject, tmp_path, window=-1, **QUIET)
    with pytest.raises(ValueError, match="window_seconds"):
        EvalConfig(window_seconds=-0.1)
    with pytest.raises(ValueError, match="fit_l1"):
        EvalConfig(fit_l1=-1.0)

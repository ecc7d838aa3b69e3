"""``examples/ablation.py``: runs each variant once, tabulates, resumes by reading finished runs."""

from __future__ import annotations

import json

import pytest

TINY = ["--", "--set", "optim.steps=4", "--set", "optim.decomposition_steps=2", "--set", "optim.checkpoint_every=2"]


def test_ablation_runs_tabulates_and_reuses(ablation, tiny_subject, tmp_path, capsys):
    out = tmp_path / "abl"
    args = [str(tiny_subject.root), "--preset", "fast", "--out", str(out), "-q", "--variants", "full", "no_closim"]
    assert ablation.main([*args, *TINY]) == 0
    for name, flag in (("full", False), ("no_closim", True)):
        config = json.loads((out / name / "config.json").read_text())
        assert config["ablation"]["no_closim"] is flag and config["optim"]["steps"] == 4
    result = json.loads((out / "ablation.json").read_text())
    assert list(result["rows"]) == ["full", "no_closim"]
    full = json.loads((out / "full" / "metrics.json").read_text())
    assert result["rows"]["full"]["heldout.psnr"] == full["heldout"]["psnr"]
    assert result["extra_options"] == TINY[1:]
    assert result["settings"]["full/seed0"] == {
        "steps": 4, "decomposition at": 2, "downscale": 1, "template": "base", "device": "cpu"
    }  # fmt: skip
    md = (out / "ablation.md").read_text()
    rows = [line for line in md.splitlines() if line.startswith("| ")]
    assert rows[0].startswith("| Method | PSNR ↑ | SSIM ↑ | LPIPS ↓")
    assert rows[1].startswith("| Ours (full) |") and rows[2].startswith("| w/o Δ* (LBS only) |")
    assert "**" in md  # the best of each column is marked
    assert "(steps 4, decomposition at 2, downscale 1, template base, device cpu; seed 0)" in md
    # A second call reads the finished runs instead of fitting again.
    stamp = (out / "full" / "metrics.json").stat().st_mtime_ns
    capsys.readouterr()
    assert ablation.main([*args, *TINY]) == 0
    assert (out / "full" / "metrics.json").stat().st_mtime_ns == stamp
    assert "monocloth fit" not in capsys.readouterr().err


def test_ablation_reuses_a_full_run_and_reports_user_errors(ablation, tiny_subject, tmp_path, capsys):
    assert ablation.main(["--out", str(tmp_path / "none"), "--table-only"]) == 2
    assert "no finished run to tabulate" in capsys.readouterr().err
    missing = tmp_path / "unfinished"
    missing.mkdir()
    assert ablation.main(["--out", str(tmp_path / "x"), "--variants", "full", "--full-from", str(missing)]) == 2
    assert "no metrics.json there" in capsys.readouterr().err


def test_ablation_seeds_are_averaged(ablation, tiny_subject, tmp_path):
    out = tmp_path / "seeds"
    args = [str(tiny_subject.root), "--preset", "fast", "--out", str(out), "-q", "--variants", "full"]
    assert ablation.main([*args, "--seeds", "0", "1", *TINY]) == 0
    assert json.loads((out / "full-seed1" / "config.json").read_text())["seed"] == 1
    assert json.loads((out / "full" / "config.json").read_text())["seed"] == 0
    result = json.loads((out / "ablation.json").read_text())
    per_seed = [result["per_seed"]["full"][k]["heldout.psnr"] for k in ("0", "1")]
    assert result["rows"]["full"]["heldout.psnr"] == pytest.approx(sum(per_seed) / 2)
    assert result["heldout_psnr_half_range"]["full"] == pytest.approx(abs(per_seed[0] - per_seed[1]) / 2)
    md = (out / "ablation.md").read_text()
    assert "seeds 0, 1, means" in md and " ± " in md


def test_every_variant_resolves_to_a_valid_config_that_differs_from_full(ablation):
    import argparse

    from monocloth_warp.cli import fit

    def config(name):
        p = argparse.ArgumentParser()
        fit.add_arguments(p)
        return fit.resolve(p.parse_args(["--preset", "default", *ablation.VARIANTS[name][1]]))

    full = config("full")
    changed = {
        "no_closim": lambda c: c.ablation.no_closim,
        "no_temporal": lambda c: c.ablation.no_temporal,
        "no_geometry": lambda c: c.ablation.no_geometry,
        "no_physics": lambda c: c.ablation.no_physics,
        "no_shading": lambda c: c.model.avatar.shading.model == "none",
        "garment": lambda c: c.model.garment.layer == "garment",
        "flow": lambda c: c.loss.flow == 10,
        "densify": lambda c: (
            (c.optim.densify.every, c.optim.densify.stop, c.optim.densify.max_added) == (100, 500, 0.25)
        ),
        "selection": lambda c: c.optim.validation_frames == 6,
        "no_pose_smoothing": lambda c: c.data.pose_smoothing == 0 and full.data.pose_smoothing == "auto",
        "base_template": lambda c: c.model.upsampled is False and full.model.upsampled == "auto",
    }
    assert set(changed) == set(ablation.VARIANTS) - {"full", "prior"}  # prior: a folder, tests/pretrain
    for name, check in changed.items():
        variant = config(name)
        assert check(variant) and not check(full), name

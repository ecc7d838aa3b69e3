"""``examples/benchmarks/bench_quality.py`` end to end on tiny versions of two suite subjects (the painted
``tight`` and the simulated ``noisy-poses``) with the ``fast`` preset: one table, reuse, resume, errors."""

from __future__ import annotations

import json

import pytest

from monocloth_warp.cli import main as monocloth

SMALL = {"width": 32, "height": 32, "frames": 4, "garment_spacing": 0.07, "substeps": 2, "settle_seconds": 0.3}
SMALL |= {"texture_size": 128, "supersample": 1, "novel_views": 1, "test_fraction": 0.5}
TINY = [item for field, value in SMALL.items() for item in ("--subject-set", f"{field}={value}")]
TINY += ["--preset", "fast", "--set", "optim.steps=4", "--set", "optim.decomposition_steps=2"]
TINY += ["--set", "optim.checkpoint_every=2", "--seed", "3", "-q"]


@pytest.fixture(scope="module")
def bench(load_example):
    return load_example("benchmarks/bench_quality.py")


@pytest.mark.slow
def test_suite_table_reuse_and_resume(bench, load_anny, tmp_path, capsys):
    out = tmp_path / "quality"
    args = ["--subjects", "tight,noisy-poses", "--out", str(out), *TINY]
    assert bench.main(args) == 0
    result = json.loads((out / "quality.json").read_text())
    assert list(result["rows"]) == ["tight", "noisy-poses"]
    for name in ("tight", "noisy-poses"):
        metrics = json.loads((out / name / "metrics.json").read_text())
        row = result["rows"][name]
        assert row["heldout.psnr"] == metrics["heldout"]["psnr"] and row["heldout.lpips"] is None
        assert row["novel_view.psnr_masked"] == metrics["novel_view"]["psnr_masked"]
        assert row["cloth.chamfer_cm"] == metrics["cloth"]["chamfer_cm"] is not None
        config = json.loads((out / name / "config.json").read_text())
        assert config["optim"]["steps"] == 4 and config["seed"] == 3 and config["device"] == "cpu"
        assert result["subjects"][name]["settings"]["steps"] == 4
    assert result["subjects"]["tight"]["config"]["garment"] == "tshirt_trousers"
    assert result["subjects"]["noisy-poses"]["config"]["pose_noise"] == 0.04
    assert result["command"].startswith("python examples/benchmarks/bench_quality.py --subjects tight,noisy-poses")
    assert result["machine"]["device"] == "cpu" and result["machine"]["cpu_count"] >= 1 and result["date"]
    assert result["git_commit"] is None or len(result["git_commit"].split("+")[0]) == 40
    md = (out / "quality.md").read_text()
    header = (
        "| subject | held-out PSNR | on the person | SSIM | LPIPS | silhouette IoU | novel-view PSNR "
        "| novel, on the person |"
    )
    assert header in md and result["command"] in md
    lines = [line for line in md.splitlines() if line.startswith("| tight |") or line.startswith("| noisy-poses |")]
    assert len(lines) == 2 and all(" — |" in line for line in lines)  # LPIPS: no local weights
    # Again: the finished subjects are read, not fitted.
    stamp = (out / "tight" / "metrics.json").stat().st_mtime_ns
    capsys.readouterr()
    assert bench.main(args) == 0
    assert "monocloth fit" not in capsys.readouterr().err
    assert (out / "tight" / "metrics.json").stat().st_mtime_ns == stamp
    # An interrupted fit (checkpoints, no evaluation) is refused without --resume and continued with it.
    (out / "noisy-poses" / "metrics.json").unlink()
    assert bench.main(args) == 2
    assert "continue it with --resume" in capsys.readouterr().err
    assert bench.main([*args, "--resume"]) == 0
    assert "--resume" in capsys.readouterr().err
    assert (out / "noisy-poses" / "metrics.json").exists()


def test_user_errors_and_listing(bench, tmp_path, capsys):
    assert bench.main(["--subjects", "dancer", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "unknown name 'dancer'; expected one of default, tight, skirt, noisy-poses" in err and err.count("\n") == 1
    assert bench.main(["--subject-set", "colour=red", "--out", str(tmp_path)]) == 2
    assert "--subject-set" in capsys.readouterr().err
    assert bench.main(["--out", str(tmp_path / "none"), "--table-only"]) == 2
    assert "no fitted subject to tabulate" in capsys.readouterr().err
    assert monocloth(["bench"]) == 0
    listed = {line.split()[0] for line in capsys.readouterr().out.splitlines()}
    assert "quality" in listed

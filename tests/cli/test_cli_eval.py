"""``monocloth eval``: help, a run on the tiny subject, and user errors (exit status 2, one line)."""

from __future__ import annotations

import json

import pytest
import torch
from test_cli import monocloth

from monocloth_warp.cli import main
from monocloth_warp.training.config import preset
from monocloth_warp.training.trainer import Trainer


@pytest.fixture(scope="module")
def avatar_file(tiny_subject, anny_star, tmp_path_factory):
    """An avatar file as a fit writes it (colours from the images, a cloth set), with a log beside it;
    its subject info records the fit's window (3 frames) and that CloSim was off."""
    run = tmp_path_factory.mktemp("run")
    trainer = Trainer(preset("fast"), tiny_subject, anny_star, {}, run, log=lambda _line: None)
    trainer.initialise_colours()
    trainer.decompose()
    trainer.save_avatar(run / "avatar.pt")
    data = torch.load(run / "avatar.pt", weights_only=False)
    # as a no-CloSim fit with a 0.1 s window and its stored poses low-passed by σ = 0.05 s writes it
    data.update(window_seconds=0.1, closim=False, pose_smoothing=0.05)
    torch.save(data, run / "avatar.pt")
    rows = [{"step": s, "total": 1.0 / s, "l1": 0.5 / s, "psnr": 20.0 + s, "seconds": 0.5 * s} for s in (1, 2, 3)]
    (run / "log.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    return run / "avatar.pt"


def test_help():
    out = monocloth("eval", "--help")
    assert out.returncode == 0
    for option in ("--subject", "--out", "--fit-test-poses", "--device", "--lpips-backbone", "--lpips-linear"):
        assert option in out.stdout


def test_run_writes_metrics_and_prints_a_table(avatar_file, tiny_subject, tmp_path, capsys):
    out = tmp_path / "eval"
    assert main(["eval", str(avatar_file), "--subject", str(tiny_subject.root), "--out", str(out), "-q"]) == 0
    printed = capsys.readouterr()
    lines = printed.out.strip().splitlines()
    assert lines[-1] == str(out / "metrics.json") and printed.err == ""
    assert any(line.startswith("held-out frames") for line in lines)
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["heldout"]["frames"] == 2 and metrics["novel_view"]["views"] == 8
    assert metrics["heldout"]["psnr"] > 10
    assert metrics["protocol"]["window_half_width"] == 3 and metrics["protocol"]["closim"] is False
    assert metrics["protocol"]["pose_smoothing_seconds"] == 0.05, "the held-out poses read as the fit read them"
    assert metrics["fit_seconds"] == 1.5, "read from the log.jsonl beside the avatar"
    assert (out / "curves.png").is_file() and (out / "comparison.png").is_file()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["missing.pt"], "missing.pt: no such avatar file"),
        (["{avatar}", "--device", "tpu"], "--device: expected cpu, cuda or cuda:INDEX"),
        (["{avatar}", "--window-seconds", "-1"], "--window-seconds: expected"),
        (["{avatar}", "--pose-fit-steps", "0"], "steps: expected at least 1"),
        (["{avatar}", "--log", "missing.jsonl"], "--log: no such file"),
    ],
)
def test_user_errors_exit_2_with_one_line(args, message, avatar_file, tiny_subject, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    args = [a.replace("{avatar}", str(avatar_file)) for a in args]
    assert main(["eval", *args, "--subject", str(tiny_subject.root), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("monocloth eval: error: ") and message in err


def test_a_subject_that_is_not_one(avatar_file, tmp_path, capsys):
    assert main(["eval", str(avatar_file), "--subject", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no known layout" in err

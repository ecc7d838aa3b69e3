"""``monocloth fit`` / ``examples/fit_subject.py``: options, a tiny run, resume, user errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from monocloth_warp.cli import main
from monocloth_warp.errors import UserError
from monocloth_warp.training.config import from_json
from monocloth_warp.training.run import body_for_subject

ROOT = Path(__file__).resolve().parents[2]


def test_fit_command_runs_and_resumes(tiny_subject, tmp_path, capsys):
    out = tmp_path / "run"
    args = [
        "fit",
        str(tiny_subject.root),
        "--preset",
        "fast",
        "--out",
        str(out),
        "-q",
        "--set",
        "optim.steps=6",
        "--set",
        "optim.decomposition_steps=3",
        "--set",
        "optim.checkpoint_every=3",
    ]
    assert main(args) == 0
    assert capsys.readouterr().out.strip() == str(out / "avatar.pt")
    config = from_json((out / "config.json").read_text())
    assert config.optim.steps == 6 and config.model.upsampled is False
    run = json.loads((out / "run.json").read_text())
    assert run["subject"] == str(Path(tiny_subject.root).resolve()) and "warp" in run
    # Resume to more steps is a new configuration: refused; the same config resumes (and is done).
    assert main([*args[:-2], "--set", "optim.checkpoint_every=3", "--resume"]) == 0
    assert main([*args, "--set", "optim.steps=9", "--resume"]) == 2
    assert "another configuration" in capsys.readouterr().err


def _contents(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_a_refused_run_changes_nothing_in_the_run_folder(tiny_subject, tmp_path, capsys, monkeypatch):
    out = tmp_path / "run"
    base = ["fit", str(tiny_subject.root), "--preset", "fast", "--out", str(out), "-q", "--no-eval"]
    base += ["--set", "optim.steps=4", "--set", "optim.decomposition_steps=2", "--set", "optim.checkpoint_every=2"]
    assert main(base) == 0
    before = _contents(out)
    assert "config.json" in before and "run.json" in before and "checkpoints/step_0000004.pt" in before
    other = tmp_path / "other"
    other.mkdir()
    for item in Path(tiny_subject.root).iterdir():  # the same subject in another folder
        (other / item.name).symlink_to(item)
    for args, message in (
        ([*base, "--set", "optim.steps=9", "--resume"], "another configuration"),  # another config
        (base, "holds the checkpoints of an earlier run"),  # again without --resume
        ([*base, "--set", "optim.steps=9"], "holds the checkpoints of an earlier run"),
        ([*base[:1], str(other), *base[2:]], "holds the checkpoints of an earlier run"),  # another subject
    ):
        assert main(args) == 2
        assert message in capsys.readouterr().err
        assert _contents(out) == before, f"refused {args[-2:]} changed the run folder"
    # a fresh run refused after its folder was made (here: its body model) leaves no folder behind
    import monocloth_warp.training.run as run

    def refuse(subject):
        raise UserError("no body for this subject")

    monkeypatch.setattr(run, "body_for_subject", refuse)
    fresh = tmp_path / "fresh"
    assert main([*base[:5], str(fresh), *base[6:]]) == 2
    assert "no body for this subject" in capsys.readouterr().err
    assert not fresh.exists()
    # and one into an existing folder keeps the folder and what was in it
    kept = tmp_path / "kept"
    kept.mkdir()
    (kept / "notes.txt").write_text("mine")
    assert main([*base[:5], str(kept), *base[6:]]) == 2
    assert _contents(kept) == {"notes.txt": b"mine"}


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--set", "optim.steps=0"], "optim.steps: expected an integer ≥ 1, got 0"),
        (["--set", "optim.nope=1"], "override 'optim.nope': no field 'nope'"),
        (["--set", "data.background=green"], "data.background: expected white, black or random"),
        (["--set", "steps"], "--set: expected FIELD=VALUE"),
        (["--resume"], "--resume: give the run directory"),
    ],
)
def test_fit_command_user_errors(extra, message, tiny_subject, capsys):
    assert main(["fit", str(tiny_subject.root), *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err


def test_fit_command_too_many_validation_frames(tiny_subject, tmp_path, capsys):
    args = ["fit", str(tiny_subject.root), "--preset", "fast", "--out", str(tmp_path), "-q"]
    assert main([*args, "--set", "optim.validation_frames=4"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "optim.validation_frames: expected at most 3 for a subject with 8 training" in err[0], err


def test_fit_command_missing_subject(tmp_path, capsys):
    assert main(["fit", str(tmp_path / "nowhere"), "--preset", "fast", "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert err == f"monocloth fit: error: {tmp_path / 'nowhere'}: no such subject folder\n"
    assert not (tmp_path / "r").exists()


def test_fit_subject_example_help():
    out = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "fit_subject.py"), "--help"],
        capture_output=True,
        text=True,
        check=True,
    )
    assert "--preset" in out.stdout and "--resume" in out.stdout


def test_body_for_subject_uses_the_phenotype(tiny_subject, monkeypatch):
    import dataclasses

    from monocloth_warp.data.subject import Body

    shaped = dataclasses.replace(tiny_subject, body=Body("anny", {"phenotype": torch.tensor([0.1] * 6)}))
    calls = {}

    def fake_load(name, **options):
        calls.update(name=name, **options)
        return "body"

    monkeypatch.setattr("monocloth_warp.body.load_body_model", fake_load)
    body, options = body_for_subject(shaped)
    assert body == "body" and calls["name"] == "anny" and options["phenotype"]["height"] == pytest.approx(0.1)
    with pytest.raises(UserError, match="unknown body model 'mano'; expected 'anny', 'smpl' or 'smplx'"):
        body_for_subject(dataclasses.replace(tiny_subject, body=Body("mano", {})))
    with pytest.raises(UserError, match="phenotype has 2 values"):
        body_for_subject(dataclasses.replace(tiny_subject, body=Body("anny", {"phenotype": torch.ones(2)})))
    # SMPL-X (and SMPL) betas are baked into the template like the phenotype (tests/training/test_smpl_subjects.py).
    body_for_subject(dataclasses.replace(tiny_subject, body=Body("smplx", {"betas": torch.ones(10)})))
    assert calls["name"] == "smplx" and calls["betas"] == [1.0] * 10


def test_fit_command_tensorboard(tiny_subject, tmp_path):
    out = tmp_path / "tb"
    args = ["fit", str(tiny_subject.root), "--preset", "fast", "--out", str(out), "-q", "--no-eval", "--tensorboard"]
    assert main([*args, "--set", "optim.steps=2", "--set", "optim.decomposition_steps=1"]) == 0
    assert any(p.name.startswith("events.out.tfevents") for p in (out / "tensorboard").iterdir())


def test_kill_9_at_random_moments_then_resume_gives_the_uninterrupted_metrics(tiny_subject, tmp_path):
    """``kill -9`` of a fit (checkpoints at every step, so kills land in checkpoint writes too, and in the
    evaluation at the end), then ``--resume`` until it finishes: the same metrics as a fit never stopped."""
    import random
    import signal
    import time

    def command(out):
        return [sys.executable, "-m", "monocloth_warp.cli", "fit", str(tiny_subject.root), "--preset", "fast",
                "--out", str(out), "-q", "--set", "optim.steps=6", "--set", "optim.decomposition_steps=3",
                "--set", "optim.checkpoint_every=1"]  # fmt: skip

    start = time.perf_counter()
    subprocess.run(command(tmp_path / "whole"), check=True, capture_output=True)
    total = time.perf_counter() - start
    want = json.loads((tmp_path / "whole" / "metrics.json").read_text())
    rng = random.Random(0)
    for attempt in range(3):
        out = tmp_path / f"killed{attempt}"
        process = subprocess.Popen(command(out), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(rng.uniform(0.4, 0.95) * total)  # past the imports: into the steps, writes or evaluation
        process.send_signal(signal.SIGKILL)
        process.wait()
        resume = command(out) + (["--resume"] if (out / "checkpoints").is_dir() else [])
        done = subprocess.run(resume, capture_output=True, text=True)
        assert done.returncode == 0, done.stderr
        got = json.loads((out / "metrics.json").read_text())
        for part in ("heldout", "novel_view", "temporal", "cloth"):
            assert got[part] == want[part], (attempt, part)
        leftovers = [p.name for p in out.rglob("*") if ".tmp" in p.name]
        assert leftovers == [], leftovers

"""A catalogue of user errors across the subcommands: each ends with status 2 and one line on stderr that
names the culprit, before anything is computed or written (no run folder, no output file)."""

from __future__ import annotations

import json

import pytest
import torch

from monocloth_warp.cli import main

NO_CUDA = not torch.cuda.is_available()
DEVICE = "device: expected cpu, cuda or cuda:INDEX"

# (arguments, what the one line must say); {tmp} is the test's folder, {out} a path that must stay absent.
CASES = [
    (["fit", "--format", "nope"], "data.format: expected auto or one of monocloth, neuman"),
    (["fit", "--device", "foo"], f"{DEVICE}, got 'foo'"),
    (["fit", "--device", "mps"], f"{DEVICE}, got 'mps'"),
    (["fit", "--device", "cudax"], f"{DEVICE}, got 'cudax'"),
    (["fit", "--set", "device=cuda:x"], f"{DEVICE}, got 'cuda:x'"),
    (["fit", "--set", "seed=abc"], "override seed='abc': expected an integer"),
    (["fit", "--set", "optim.steps=1.5"], "override optim.steps=1.5: expected an integer"),
    (["fit", "--set", "loss=3"], "override loss=3: loss is a section (LossConfig), not a value; set one of its fields"),
    (["fit", "--set", "optim=x"], "optim is a section (OptimConfig)"),
    (["fit", "--set", "optim.lr_scale=3"], "override optim.lr_scale=3: expected a mapping"),
    (["fit", "--set", 'optim.lr_scale={{"clsim": 2}}'], "optim.lr_scale: unknown groups ['clsim']; expected some of"),
    (["fit", "--set", "loss.l1=abc"], "override loss.l1='abc': expected a number"),
    (["fit", "--set", "model.upsampled=3"], "override model.upsampled=3: expected true or false"),
    (
        ["fit", "--set", "model.avatar.triplane_resolution=-1"],
        "model.avatar.triplane_resolution: expected an integer ≥ 1",
    ),
    (["fit", "--set", "model.avatar.init_opacity=1.5"], "model.avatar.init_opacity: expected a number in (0, 1)"),
    (["fit", "--set", "model.avatar.scale_factor=0"], "model.avatar.scale_factor: expected a number > 0"),
    (["fit", "--set", "data.pose_smoothing=-1"], "data.pose_smoothing: expected a number ≥ 0"),
    (["fit", "--set", "data.downscale=0"], "data.downscale"),
    (["fit", "--set", "nope.x=1"], "override 'nope.x': no field 'nope'"),
    (["fit", "--set", "loss.nope=1"], "override 'loss.nope': no field 'nope'"),
    (["fit", "--set", "loss.l1"], "--set: expected FIELD=VALUE, got 'loss.l1'"),
    (["fit", "--config", "{tmp}/missing.json"], "--config: no such file"),
    (["fit", "--config", "{tmp}/bad_seed.json"], "config.seed: expected an integer, got 'x'"),
    (["fit", "--config", "{tmp}/bad_section.json"], "config.loss: expected a section"),
    (["fit", "--config", "{tmp}/unknown.json"], "config: unknown fields ['bogus']"),
    (["fit", "--config", "{tmp}/not_json.json"], "--config {tmp}/not_json.json:"),
    (["fit", "--threads", "0"], "--threads: expected a positive number of threads, got 0"),
    (["fit", "--resume"], "--resume: give the run directory to continue with --out"),
    (["pretrain", "{tmp}", "--device", "foo"], f"{DEVICE}, got 'foo'"),
    (["pretrain", "{tmp}", "--set", "seed=abc"], "override seed='abc': expected an integer"),
    (["synth", "--device", "cudax"], f"--{DEVICE}, got 'cudax'"),
    (["synth", "--device", "foo"], f"--{DEVICE}, got 'foo'"),
    (["synth-corpus", "--count", "1", "--device", "foo"], f"--{DEVICE}, got 'foo'"),
    (["eval", "{tmp}/a.pt", "--subject", "{tmp}", "--device", "foo"], f"--{DEVICE}, got 'foo'"),
    (["animate", "{tmp}/a.pt", "--motion", "walk", "--device", "foo"], f"--{DEVICE}, got 'foo'"),
    (["render", "{tmp}/a.pt", "--device", "foo"], f"--{DEVICE}, got 'foo'"),
    (["export", "{tmp}/a.pt", "--device", "foo"], f"--{DEVICE}, got 'foo'"),
    (
        ["transfer", "--cloth-from", "{tmp}/a.pt", "--body-from", "{tmp}/a.pt", "--device", "foo"],
        f"--{DEVICE}, got 'foo'",
    ),
]
if NO_CUDA:  # on a machine with CUDA these are valid devices
    for command in (["fit"], ["synth"], ["eval", "{tmp}/a.pt", "--subject", "{tmp}"], ["export", "{tmp}/a.pt"]):
        CASES.append(([*command, "--device", "cuda"], "--device cuda: "))
        CASES.append(([*command, "--device", "cuda:1"], "--device cuda:1: "))


@pytest.fixture
def files(tmp_path):
    (tmp_path / "bad_seed.json").write_text(json.dumps({"seed": "x"}))
    (tmp_path / "bad_section.json").write_text(json.dumps({"loss": 3}))
    (tmp_path / "unknown.json").write_text(json.dumps({"bogus": 1}))
    (tmp_path / "not_json.json").write_text("{nope")
    (tmp_path / "a.pt").write_bytes(b"")  # never read: the device is checked first
    return tmp_path


@pytest.mark.parametrize(("args", "message"), CASES, ids=[" ".join(a) for a, _ in CASES])
def test_user_error_is_one_line_and_writes_nothing(args, message, files, capsys):
    out = files / "out"
    args = [a.format(tmp=files) for a in args]
    if args[0] in ("fit", "pretrain", "synth", "synth-corpus", "eval", "animate", "render", "export", "transfer"):
        if "--resume" not in args or args[0] != "fit":
            args += ["--out", str(out / {"transfer": "c.pt", "animate": "run.mp4"}.get(args[0], "run"))]
    if args[0] == "fit":
        args += ["--no-eval"]
    before = sorted(p.name for p in files.iterdir())
    assert main([*args, "-q"] if args[0] not in ("transfer",) else args) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    line = err.strip()
    assert line.startswith(f"monocloth {args[0]}: error: "), line
    assert message.format(tmp=files) in line, line
    assert sorted(p.name for p in files.iterdir()) == before, "a refused command wrote into the folder"
    assert not out.exists()


# Outputs that cannot be written, refused before any work (a file in the way; a folder that refuses writes).
OUTPUTS = [
    ["fit", "--no-eval"],
    ["synth"],
    ["synth-corpus", "--count", "1"],
    ["pretrain", "{tmp}"],
    ["prepare", "{tmp}/clip.mp4"],
    ["export", "{tmp}/a.pt"],
    ["render", "{tmp}/a.pt"],
]


@pytest.mark.parametrize("args", OUTPUTS, ids=[a[0] for a in OUTPUTS])
def test_an_output_that_cannot_be_written_is_refused_first(args, files, capsys, monkeypatch):
    args = [a.format(tmp=files) for a in args]
    (files / "clip.mp4").write_bytes(b"")
    blocked = files / "a.pt" / "run"  # a.pt is a file
    assert main([*args, "--out", str(blocked), "-q"]) == 2
    line = capsys.readouterr().err.strip()
    assert line.endswith(f"--out {blocked}: {files / 'a.pt'} is a file, not a folder"), line
    import monocloth_warp.cli._command as command

    read_only = files / "ro"
    read_only.mkdir()
    monkeypatch.setattr(command.os, "access", lambda path, mode: str(path) != str(read_only))
    assert main([*args, "--out", str(read_only / "run"), "-q"]) == 2
    line = capsys.readouterr().err.strip()
    assert line.endswith(f"--out {read_only / 'run'}: cannot write in {read_only} (read-only or not yours)"), line
    assert sorted(p.name for p in read_only.iterdir()) == []


def test_messages_that_name_what_is_wrong(files, capsys):
    cases = [
        (["export", str(files), "--out", str(files / "x")], f"{files}: a folder, not an avatar file"),
        (
            ["export", str(files / "a.pt"), "--out", str(files / "x")],
            f"{files / 'a.pt'}: an empty file, not an avatar file",
        ),
        (["fit", str(files / "nowhere"), "--out", str(files / "x")], f"{files / 'nowhere'}: no such subject folder"),
        (["eval", str(files / "b.pt"), "--subject", str(files / "nowhere")], "no such avatar file"),
    ]
    for args, message in cases:
        assert main([*args, "-q"]) == 2
        line = capsys.readouterr().err.strip()
        assert message in line, line
    assert not (files / "x").exists()


def test_synth_into_a_foreign_folder_names_the_option(files, capsys):
    (files / "taken").mkdir()
    (files / "taken" / "mine.txt").write_text("keep")
    assert main(["synth", "--out", str(files / "taken"), "--frames", "4", "--size", "32", "-q"]) == 2
    line = capsys.readouterr().err.strip()
    assert "pass --overwrite to replace it" in line and "overwrite=True" not in line, line
    assert (files / "taken" / "mine.txt").read_text() == "keep"


def test_a_disk_without_room_is_refused_before_the_fit(files, capsys, monkeypatch):
    import shutil
    from collections import namedtuple

    usage = namedtuple("usage", "total used free")
    monkeypatch.setattr(shutil, "disk_usage", lambda path: usage(2**30, 2**30 - 50 * 2**20, 50 * 2**20))
    assert main(["fit", "--no-eval", "--out", str(files / "run"), "-q"]) == 2
    line = capsys.readouterr().err.strip()
    assert line == f"monocloth fit: error: --out {files / 'run'}: 50 MB free on that disk; this needs about 300 MB"
    assert not (files / "run").exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["fit", "--threads", "x"], "monocloth fit: error: argument --threads: invalid int value: 'x'"),
        (["fit", "--preset", "huge"], "monocloth fit: error: argument --preset: invalid choice: 'huge'"),
        (["export", "a.pt", "--every", "x", "--out", "o"], "monocloth export: error: argument --every: invalid int"),
        (["animate", "a.pt"], "monocloth animate: error: the following arguments are required: --motion, --out"),
        (["nope"], "monocloth: error: argument <command>: invalid choice: 'nope'"),
        (["fit", "--bogus"], "monocloth: error: unrecognized arguments: --bogus"),
    ],
)
def test_a_bad_option_is_one_line_too(args, message, capsys):
    with pytest.raises(SystemExit) as info:
        main(args)
    err = capsys.readouterr().err
    assert info.value.code == 2 and err.count("\n") == 1 and err.startswith(message), err
    assert "--help)" in err


@pytest.mark.parametrize("value", ["abc", "0", "-2"])
def test_a_bad_thread_count_in_the_environment_is_a_user_error(value, files, capsys, monkeypatch):
    """``$MONOCLOTH_CPU_THREADS`` (Warp's CPU passes) is read as ``--threads`` is: one line naming it."""
    monkeypatch.setenv("MONOCLOTH_CPU_THREADS", value)
    out = files / "out"
    assert main(["fit", "--no-eval", "-q", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert (
        f"monocloth fit: error: $MONOCLOTH_CPU_THREADS: expected a positive number of threads for Warp's CPU "
        f"passes, got {value!r}" in err
    ), err
    assert not out.exists()

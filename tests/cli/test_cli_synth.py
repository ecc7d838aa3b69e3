"""``monocloth synth``: help, a tiny run, its options, and user errors (exit status 2, one line)."""

from __future__ import annotations

import json

import pytest
from test_cli import monocloth

from monocloth_warp.cli import main, synth
from monocloth_warp.data import load_subject
from monocloth_warp.synth.choreography import motion_names
from monocloth_warp.synth.default_subject import CAMERAS, GARMENT_LABELS, SUBJECT_PRESETS
from monocloth_warp.synth.dressing import FABRICS
from monocloth_warp.synth.textures import SKIN_TONES

TINY = ["--size", "48", "--frames", "6", "--spacing", "0.07", "--substeps", "2", "--texture-size", "128"]
TINY += ["--supersample", "1", "--shadows", "0", "--novel-views", "2"]


def test_help():
    out = monocloth("synth", "--help")
    assert out.returncode == 0
    for option in ("--out", "--size", "--frames", "--garment", "--motion", "--camera", "--pose-noise", "--config",
                   "--preset", "tight", "noisy-poses"):  # fmt: skip
        assert option in out.stdout


def test_help_lists_every_choice_the_library_accepts():
    """The CLI spells the choices out (to keep --help free of torch); they must match the library."""
    assert set(synth.MOTIONS) == set(motion_names())
    assert set(synth.CAMERAS) == set(CAMERAS)
    assert set(synth.GARMENTS) == set(GARMENT_LABELS)
    assert set(synth.FABRICS) == set(FABRICS)
    assert set(synth.SKIN_TONES) == set(SKIN_TONES)
    assert synth.PRESETS == tuple(SUBJECT_PRESETS)


def test_tiny_run_writes_a_subject_and_prints_its_path(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("MONOCLOTH_CACHE_DIR", str(tmp_path / "cache"))
    out = tmp_path / "subject"
    sheet = tmp_path / "sheet.png"
    options = [*TINY, "--out", str(out), "--pose-noise", "0.02", "--camera", "orbit"]
    assert main(["synth", *options, "--contact-sheet", str(sheet)]) == 0
    printed = capsys.readouterr()
    assert printed.out.strip() == str(out)
    assert "cloth:" in printed.err and "render:" in printed.err
    subject = load_subject(out)
    assert len(subject) == 6 and subject.frames.width == 48
    config = subject.metadata["default_subject"]["config"]
    assert config["pose_noise"] == 0.02 and config["camera"] == "orbit"
    assert sheet.stat().st_size > 0
    # Run again: the folder already holds this configuration's subject.
    assert main(["synth", *options, "-q"]) == 0
    again = capsys.readouterr()
    assert again.out.strip() == str(out) and again.err == ""
    # Another configuration into the same folder needs --overwrite.
    assert main(["synth", *TINY, "--out", str(out), "-q"]) == 2
    assert "overwrite" in capsys.readouterr().err


def test_show_config_merges_file_and_options(tmp_path, capsys):
    path = tmp_path / "config.json"
    path.write_text(json.dumps({"width": 200, "frames": 30, "phenotype": {"height": 0.3}}))
    assert main(["synth", "--config", str(path), "--frames", "20", "--phenotype", "gender=0.9", "--show-config"]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["width"] == 200 and shown["frames"] == 20
    assert shown["phenotype"]["gender"] == 0.9 and shown["phenotype"]["height"] == 0.3


def test_preset_with_file_and_options_over_it(tmp_path, capsys):
    """--preset starts from a suite subject; --config fields and then options override its fields."""
    assert main(["synth", "--preset", "tight", "--show-config"]) == 0
    tight = json.loads(capsys.readouterr().out)
    assert tight["garment"] == "tshirt_trousers" and tight["shadow_samples"] == 0 and tight["ambient"] == 0.5
    path = tmp_path / "config.json"
    path.write_text(json.dumps({"fabric": "checks", "frames": 40}))
    options = ["--preset", "skirt", "--config", str(path), "--frames", "30", "--camera", "static"]
    assert main(["synth", *options, "--phenotype", "height=0.6", "--show-config"]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["garment"] == "skirt" and shown["motion"] == "turn_and_swing"  # the preset's
    assert shown["fabric"] == "checks" and shown["frames"] == 30 and shown["camera"] == "static"
    assert shown["phenotype"]["gender"] == 0.9 and shown["phenotype"]["height"] == 0.6


def test_tiny_tight_preset_run(load_anny, tmp_path, capsys):
    """The painted clothes through the command line: shirt and trousers labels, their meshes."""
    out = tmp_path / "tight"
    assert main(["synth", "--preset", "tight", *TINY, "--out", str(out), "-q"]) == 0
    assert capsys.readouterr().out.strip() == str(out)
    subject = load_subject(out)
    assert subject.metadata["garment"]["name"] == "tshirt_trousers"
    assert {2, 3} <= set(subject.frames.labels.unique().tolist())
    assert {m.label for m in subject.meshes.values()} == {"body", "upper_garment", "lower_garment"}


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--preset", "dancer"], "--preset: unknown name 'dancer'; expected one of default, tight, skirt, noisy-poses"),
        (["--preset", "tight", "--ambient", "-1"], "--ambient: expected an intensity"),
        (["--size", "5"], "--width: expected an image width"),
        (["--garment", "cape"], "--garment: expected one of"),
        (["--pose-noise", "-1"], "--pose-noise: expected"),
        (["--phenotype", "gender"], "--phenotype: expected NAME=VALUE"),
        (["--phenotype", "gender=3"], "gender = 3.0 is outside [0, 1]"),
        (["--config", "does-not-exist.json"], "--config: no such file"),
        (["--overwrite"], "--overwrite: only applies with --out"),
    ],
)
def test_user_errors(capsys, args, message):
    assert main(["synth", *args]) == 2
    err = capsys.readouterr().err
    assert err.startswith("monocloth synth: error: ") and message in err
    assert err.count("\n") == 1 and "Traceback" not in err


def test_user_error_from_the_shell(tmp_path):
    """The real process: exit status 2, one line on stderr, nothing on stdout, no traceback."""
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    out = monocloth("synth", "--config", str(bad))
    assert out.returncode == 2 and out.stdout == ""
    lines = out.stderr.strip().splitlines()
    assert lines[-1].startswith("monocloth synth: error: --config") and "not a readable JSON file" in lines[-1]
    assert "Traceback" not in out.stderr

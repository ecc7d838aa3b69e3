"""``monocloth view``: user errors are one line (status 2) before a server starts; without the
viewer extra it names the install command."""

from __future__ import annotations

import sys

import pytest

from monocloth_warp.cli import main


def error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


def test_without_the_extra_it_says_how_to_install_it(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "viser", None)  # import viser then raises ImportError
    assert main(["view", str(tmp_path / "a.pt")]) == 2
    line = error_line(capsys)
    assert line.startswith("monocloth view: error: the viewer needs viser") and "pip install -e '.[viewer]'" in line


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["{tmp}/missing.pt"], "{tmp}/missing.pt: no such avatar file or subject folder"),
        (["{tmp}/text.pt"], "not an avatar file"),
        (["{tmp}/monocloth.pt"], "not a monocloth avatar file"),
        (["{tmp}", "--motion", "walk"], "a subject folder; --subject and --motion apply to an avatar file"),
        (["{tmp}/text.pt", "--subject", "{tmp}/nope"], "--subject {tmp}/nope: no such subject folder"),
        (["{tmp}/text.pt", "--port", "70000"], "--port: expected 0 … 65535, got 70000"),
        (["{tmp}/text.pt", "--max-frames", "0"], "--max-frames: expected at least 1, got 0"),
        (["{tmp}/text.pt", "--device", "foo"], "--device: expected cpu, cuda or cuda:INDEX, got 'foo'"),
    ],
)
def test_user_errors_are_one_line(argv, message, tmp_path, capsys):
    pytest.importorskip("viser", reason="the viewer extra (viser) is not installed")
    import torch

    (tmp_path / "text.pt").write_text("not a checkpoint")
    torch.save({"format": "something else"}, tmp_path / "monocloth.pt")
    args = [a.format(tmp=tmp_path) for a in argv]
    assert main(["view", *args]) == 2
    line = error_line(capsys)
    assert line.startswith("monocloth view: error: ") and message.format(tmp=tmp_path) in line, line


def test_a_bad_motion_is_refused_before_serving(tiny_avatar_path, capsys):
    pytest.importorskip("viser", reason="the viewer extra (viser) is not installed")
    assert main(["view", str(tiny_avatar_path), "--motion", "moonwalk", "--port", "0", "-q"]) == 2
    assert "motion: expected a .npz file or a built-in motion" in error_line(capsys)


def test_help_names_the_command():
    with pytest.raises(SystemExit) as exit_:
        main(["view", "--help"])
    assert exit_.value.code == 0

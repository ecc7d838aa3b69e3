"""The ``monocloth`` command line: discovery, the console script, help, and how errors are reported."""

from __future__ import annotations

import argparse
import errno
import importlib.metadata
import os
import subprocess
import sys

import pytest

from monocloth_warp.cli import Command, main
from monocloth_warp.cli._command import build_parser, commands, one_line
from monocloth_warp.errors import UserError


def monocloth(*args: str, **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "monocloth_warp.cli", *args], capture_output=True, text=True, timeout=600, **kwargs
    )


def test_console_script_is_declared():
    scripts = {e.name: e.value for e in importlib.metadata.entry_points(group="console_scripts")}
    assert scripts.get("monocloth") == "monocloth_warp.cli:main"


def test_every_subcommand_module_is_found_in_order():
    found = commands()
    assert [c.name for c in found][:1] == ["synth"]
    assert all(isinstance(c, Command) for c in found)
    assert [c.order for c in found] == sorted(c.order for c in found)


def test_top_level_help_lists_the_subcommands():
    out = monocloth("--help")
    assert out.returncode == 0
    assert "synth" in out.stdout and "generate a synthetic subject" in out.stdout


def test_help_does_not_import_torch():
    """`monocloth --help` must stay instant: subcommand modules import the library inside run()."""
    probe = "import sys; from monocloth_warp.cli._command import build_parser, commands; build_parser(commands()); "
    probe += "print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_no_subcommand_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as err:
        main([])
    assert err.value.code == 2
    assert "monocloth" in capsys.readouterr().err


def _register(monkeypatch, run):
    def add_arguments(p: argparse.ArgumentParser) -> None:
        p.add_argument("--x")

    command = Command("probe", "a test command", add_arguments, run)
    monkeypatch.setattr("monocloth_warp.cli._command.commands", lambda: [command])


@pytest.mark.parametrize(
    "error",
    [
        UserError("--x: expected a number, got 'a'"),
        FileNotFoundError(2, "No such file or directory", "missing.json"),
        FileExistsError("out: already exists"),
    ],
)
def test_user_errors_exit_2_with_one_line(monkeypatch, capsys, error):
    def run(args):
        raise error

    _register(monkeypatch, run)
    assert main(["probe"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("monocloth probe: error: ")
    assert "Traceback" not in err


def test_bugs_are_one_line_with_the_traceback_on_request(monkeypatch, capsys):
    def run(args):
        raise RuntimeError("a bug\nin two lines")

    _register(monkeypatch, run)
    assert main(["probe"]) == 1
    err = capsys.readouterr().err
    assert err == (
        "monocloth probe: internal error: RuntimeError: a bug; in two lines "
        "(rerun with monocloth --debug to see where; please report it)\n"
    )
    with pytest.raises(RuntimeError, match="a bug"):
        main(["--debug", "probe"])
    monkeypatch.setenv("MONOCLOTH_TRACEBACK", "1")
    with pytest.raises(RuntimeError, match="a bug"):
        main(["probe"])


def test_tracebacks_on_request(monkeypatch):
    def run(args):
        raise UserError("bad")

    _register(monkeypatch, run)
    with pytest.raises(UserError):
        main(["--debug", "probe"])
    monkeypatch.setenv("MONOCLOTH_TRACEBACK", "1")
    with pytest.raises(UserError):
        main(["probe"])


def test_one_line_joins_multi_line_messages():
    assert one_line(UserError("subject: 2 problem(s):\n  - a.png [mask]: missing\n  - b.png [image]: bad")) == (
        "subject: 2 problem(s):; a.png [mask]: missing; b.png [image]: bad"
    )
    assert one_line(FileNotFoundError(2, "No such file or directory", "x.json")) == "No such file or directory: x.json"


def test_each_subcommand_has_help():
    parser = build_parser(commands())
    for command in commands():
        with pytest.raises(SystemExit) as err:
            parser.parse_args([command.name, "--help"])
        assert err.value.code == 0


@pytest.mark.parametrize(
    ("code", "says"),
    [(errno.ENOSPC, "the disk is full"), (errno.EROFS, "the output is on a read-only file system")],
)
def test_a_full_or_read_only_disk_is_the_users_one_line(code, says, monkeypatch, capsys):
    def run(args):
        raise OSError(code, os.strerror(code), "runs/x/log.jsonl")

    _register(monkeypatch, run)
    assert main(["probe"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"monocloth probe: error: {says} (runs/x/log.jsonl): ")

"""The machinery behind ``monocloth``: subcommand discovery, the shared options, error reporting."""

from __future__ import annotations

import argparse
import contextlib
import errno
import importlib
import os
import pkgutil
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass

from monocloth_warp import __version__
from monocloth_warp.errors import UserError

# Exceptions that mean the user's input is at fault (reported in one line, exit status 2).
USER_ERRORS = (UserError, FileNotFoundError, FileExistsError, NotADirectoryError, IsADirectoryError, PermissionError)
USER_ERROR_STATUS = 2
INTERNAL_ERROR_STATUS = 1
# OS errors that say the output's file system cannot take the write (the user's to fix, not a bug).
_DISK_ERRORS = {
    errno.ENOSPC: "the disk is full",
    errno.EDQUOT: "the disk quota is exceeded",
    errno.EROFS: "the output is on a read-only file system",
}


@dataclass(frozen=True)
class Command:
    """One subcommand: its name, a one-line help, how it adds its options and what it runs.

    ``run(args)`` returns the exit status; ``description`` is the subcommand's ``--help`` text
    (usually the module docstring); ``order`` places it in ``monocloth --help``.
    """

    name: str
    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]
    description: str | None = None
    order: int = 100


def commands() -> list[Command]:
    """Every subcommand module's ``COMMAND``, in help order."""
    from monocloth_warp import cli

    found = []
    for info in pkgutil.iter_modules(cli.__path__):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"{cli.__name__}.{info.name}")
        command = getattr(module, "COMMAND", None)
        if not isinstance(command, Command):
            raise TypeError(f"{module.__name__}: a subcommand module must define COMMAND = Command(...)")
        found.append(command)
    return sorted(found, key=lambda c: (c.order, c.name))


@contextlib.contextmanager
def user_input() -> Iterator[None]:
    """Treat a ``ValueError`` raised inside (validating the user's options) as a :class:`UserError`."""
    try:
        yield
    except UserError:
        raise
    except ValueError as err:
        raise UserError(str(err)) from err


def checked_device(name: str, option: str = "--device"):
    """The ``torch.device`` that ``name`` (``cpu``, ``cuda`` or ``cuda:INDEX``) names, once it is known
    to exist here; a :class:`UserError` naming ``option`` otherwise (checked before any work starts)."""
    import torch

    from monocloth_warp.training.config import DEVICE_NAME

    text = str(name).strip()
    if not DEVICE_NAME.fullmatch(text):
        raise UserError(f"{option}: expected cpu, cuda or cuda:INDEX, got {name!r}")
    device = torch.device(text)
    if device.type == "cuda":
        if not torch.cuda.is_available():
            why = "this torch build has no CUDA" if torch.version.cuda is None else "torch sees no CUDA device here"
            raise UserError(f"{option} {text}: {why} (torch {torch.__version__}); use --device cpu")
        count = torch.cuda.device_count()
        if device.index is not None and device.index >= count:
            raise UserError(f"{option} {text}: this machine has {count} CUDA device(s), cuda:0 … cuda:{count - 1}")
    return device


def set_threads(threads: int | None) -> None:
    """``--threads``: N torch threads and N for the Warp CPU passes split over threads
    (``kernels.bridge.set_cpu_threads``); None: one torch thread, the Warp passes at their default
    (``kernels.bridge.cpu_threads``: ``$MONOCLOTH_CPU_THREADS``, else up to 2 cores)."""
    if threads is not None and threads < 1:
        raise UserError(f"--threads: expected a positive number of threads, got {threads}")
    import torch

    from monocloth_warp.kernels.bridge import CPU_THREADS_ENV, env_cpu_threads, set_cpu_threads

    if threads is None:
        try:
            env_cpu_threads()
        except ValueError:
            env = os.environ[CPU_THREADS_ENV].strip()
            raise UserError(
                f"${CPU_THREADS_ENV}: expected a positive number of threads for Warp's CPU passes, got {env!r}"
            ) from None

    torch.set_num_threads(threads or 1)
    if threads is not None:
        set_cpu_threads(threads)


def writable_output(path, option: str = "--out", *, room_mb: float = 0.0) -> None:
    """Refuse, before any work, an output ``path`` whose nearest existing folder cannot be written
    (a read-only file system, another user's folder), that is a file where a folder is meant, or whose
    disk has less than ``room_mb`` megabytes free (what the command will write, roughly)."""
    import shutil
    from pathlib import Path

    if path is None:
        return
    path = Path(path)
    ancestor = path if path.exists() else next((p for p in path.parents if p.exists()), Path("."))
    if ancestor.is_file() and ancestor != path:
        raise UserError(f"{option} {path}: {ancestor} is a file, not a folder")
    folder = ancestor if ancestor.is_dir() else ancestor.parent
    if not os.access(folder, os.W_OK | os.X_OK):
        raise UserError(f"{option} {path}: cannot write in {folder} (read-only or not yours)")
    free = shutil.disk_usage(folder).free / 2**20
    if free < room_mb:
        raise UserError(f"{option} {path}: {free:.0f} MB free on that disk; this needs about {room_mb:.0f} MB")


def one_line(err: BaseException) -> str:
    """The error's message on one line (multi-line messages joined with '; ')."""
    if isinstance(err, OSError) and err.filename is not None and err.strerror:
        text = f"{err.strerror}: {err.filename}"
    else:
        text = str(err) or type(err).__name__
    lines = (line.strip() for line in text.splitlines())
    return "; ".join(line.removeprefix("- ") for line in lines if line)


class _Parser(argparse.ArgumentParser):
    """argparse's parser, but a bad option is one line (``PROG: error: …``, status 2) like every other
    user error, pointing at ``--help`` instead of printing the usage."""

    def error(self, message: str):
        self.exit(USER_ERROR_STATUS, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser(found: list[Command]) -> argparse.ArgumentParser:
    parser = _Parser(
        prog="monocloth",
        description="Animatable, cloth-decoupled Gaussian avatars from one monocular video.",
        epilog="Run 'monocloth <command> --help' for a command's options.",
    )
    parser.add_argument("--version", action="version", version=f"monocloth {__version__}")
    parser.add_argument(
        "--debug",
        action="store_true",
        help="show the traceback of any error (also MONOCLOTH_TRACEBACK=1)",
    )
    sub = parser.add_subparsers(dest="command", metavar="<command>", required=True, parser_class=_Parser)
    for command in found:
        p = sub.add_parser(
            command.name,
            help=command.help,
            description=command.description or command.help,
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        command.add_arguments(p)
        p.set_defaults(_command=command)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``monocloth`` console script; returns the exit status."""
    args = build_parser(commands()).parse_args(argv)
    command: Command = args._command
    debug = args.debug or bool(os.environ.get("MONOCLOTH_TRACEBACK"))
    try:
        return int(command.run(args) or 0)
    except USER_ERRORS as err:
        if debug:
            raise
        print(f"monocloth {command.name}: error: {one_line(err)}", file=sys.stderr)
        return USER_ERROR_STATUS
    except KeyboardInterrupt:
        print(f"monocloth {command.name}: interrupted", file=sys.stderr)
        return 130
    except Exception as err:  # a bug, or an input nothing checks yet: one line, the traceback on request
        if debug:
            raise
        if isinstance(err, OSError) and err.errno in _DISK_ERRORS:  # the machine's state, not a bug
            where = f" ({err.filename})" if err.filename else ""
            print(f"monocloth {command.name}: error: {_DISK_ERRORS[err.errno]}{where}: {err.strerror}", file=sys.stderr)
            return USER_ERROR_STATUS
        print(
            f"monocloth {command.name}: internal error: {type(err).__name__}: {one_line(err)} "
            "(rerun with monocloth --debug to see where; please report it)",
            file=sys.stderr,
        )
        return INTERNAL_ERROR_STATUS


def quiet_warp() -> None:
    """Keep Warp's start-up and module-load messages out of the output (warnings still show)."""
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING


def log_to_stderr(quiet: bool) -> Callable[[str], None]:
    """A progress logger for library calls: lines on stderr, or nothing when ``quiet``."""
    if quiet:
        return lambda _line: None
    return lambda line: print(line, file=sys.stderr, flush=True)

"""Checkpoints that a fit resumes from: model, optimiser, schedule and every RNG state, written atomically."""

from __future__ import annotations

import errno
import json
import os
import random
import re
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from monocloth_warp.data.files import TEMPORARY_NAME, atomic_output, atomic_write_bytes
from monocloth_warp.errors import UserError

_NAME = re.compile(r"step_(\d+)\.pt")
# The temporary names that save_atomic and write_json_atomic used before they wrote through atomic_output.
_OLD_TEMPORARY = re.compile(r"\..+\.tmp\d+")
_DISK_FULL = (errno.ENOSPC, errno.EDQUOT)


def rng_state(generator: torch.Generator) -> dict[str, Any]:
    return {
        "torch": torch.get_rng_state(),
        # numpy's legacy global generator, which third-party code draws from.
        "numpy": np.random.get_state(),  # noqa: NPY002
        "python": random.getstate(),
        "sampler": generator.get_state(),
    }


def set_rng_state(state: dict[str, Any], generator: torch.Generator) -> None:
    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])  # noqa: NPY002
    random.setstate(state["python"])
    generator.set_state(state["sampler"])


def save_atomic(obj: Any, path: Path) -> None:
    """``torch.save`` to a temporary file beside ``path``, synced, then renamed: a crash never leaves half a
    file, and a failed write (a full disk, say) leaves no temporary file and re-raises.

    torch writes through a Python file so that a full disk arrives as ``OSError(ENOSPC)``: its own file
    writer reports one as a ``RuntimeError`` ("unexpected pos ...") that does not say why.
    """
    with atomic_output(path) as tmp, tmp.open("wb") as f:
        try:
            torch.save(obj, f)
        except RuntimeError as err:
            # When a write into ``f`` fails, torch still finishes the archive on the way out and masks the
            # OSError with its own RuntimeError: raise the OSError, which says why.
            cause = err.__context__
            while cause is not None and not isinstance(cause, OSError):
                cause = cause.__context__
            if cause is None:
                raise
            raise cause from None
        f.flush()
        os.fsync(f.fileno())  # on disk before the rename, and so before save_checkpoint drops an older one


def write_json_atomic(path: Path, data: Any) -> None:
    """Write ``data`` as indented JSON through a temporary file and a rename."""
    atomic_write_bytes(path, json.dumps(data, indent=2, sort_keys=True).encode())


def save_checkpoint(directory: Path, step: int, state: dict[str, Any], keep: int = 2) -> Path:
    """Write ``step_XXXXXXX.pt``, then keep only the ``keep`` newest checkpoints: the older ones go only
    once the new one is in place. A full disk is a :class:`UserError` and leaves the older ones as they were."""
    path = directory / f"step_{step:07d}.pt"
    try:
        save_atomic({"step": step, **state}, path)
    except OSError as err:
        if err.errno not in _DISK_FULL:
            raise
        found = list_checkpoints(directory)
        newest = f"the newest checkpoint there is {found[-1].name}" if found else "there is no checkpoint yet"
        raise UserError(
            f"{directory}: the disk is full (writing {path.name}: {err.strerror}); free space there and "
            f"continue with --resume ({newest})"
        ) from err
    for old in list_checkpoints(directory)[:-keep]:
        old.unlink(missing_ok=True)
    return path


def list_checkpoints(directory: Path) -> list[Path]:
    if not directory.is_dir():
        return []
    found = [p for p in directory.iterdir() if _NAME.fullmatch(p.name)]
    return sorted(found, key=lambda p: int(_NAME.fullmatch(p.name).group(1)))


def latest_checkpoint(directory: Path) -> Path | None:
    found = list_checkpoints(directory)
    return found[-1] if found else None


def refuse_earlier_run(run_dir: Path) -> None:
    """A :class:`UserError` when ``run_dir/checkpoints`` holds checkpoints (a fit started without
    ``--resume`` must not overwrite an earlier run)."""
    if latest_checkpoint(Path(run_dir) / "checkpoints") is not None:
        raise UserError(
            f"{run_dir}: holds the checkpoints of an earlier run; continue it with --resume "
            "or give another run directory (--out)"
        )


def load_checkpoint(path: Path) -> dict[str, Any]:
    """The state in checkpoint ``path``; a ``ValueError`` naming the file and why it does not load."""
    try:
        state = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as err:  # a truncated or foreign file: say which and why
        raise ValueError(f"{path}: {_unreadable(path, err)}") from None
    if not isinstance(state, dict) or "step" not in state:
        raise ValueError(f"{path}: not a checkpoint (it holds no step)")
    return state


def _unreadable(path: Path, err: Exception) -> str:
    size = path.stat().st_size
    if size == 0:
        return "empty (0 bytes)"
    with path.open("rb") as f:
        zipped = f.read(4) == b"PK\x03\x04"
    if zipped and not zipfile.is_zipfile(path):  # torch writes a zip archive; its directory comes last
        return f"truncated ({size} bytes, the end of the archive is missing)"
    text = "; ".join(line.strip() for line in str(err).splitlines() if line.strip())
    return f"not a readable checkpoint ({text or type(err).__name__})"


def load_latest(directory: Path, log: Callable[[str], None]) -> tuple[Path, dict[str, Any]] | None:
    """The newest checkpoint in ``directory`` that loads and its state, or None when there is none; each
    newer one that does not load is skipped with a line to ``log``. A :class:`UserError` when none loads."""
    found = list_checkpoints(directory)
    skipped = []
    for path in reversed(found):
        try:
            return path, load_checkpoint(path)
        except ValueError as err:
            log(f"resume: skipped {err}")
            skipped.append(str(err).removeprefix(f"{directory}{os.sep}"))
    if found:
        raise UserError(
            f"{directory}: no checkpoint there loads ({'; '.join(skipped)}); start again in another run "
            "directory, or remove them"
        )
    return None


def remove_temporaries(folder: Path, log: Callable[[str], None]) -> None:
    """Remove the temporary files that a kill during an atomic write left in ``folder``, each with a line."""
    if not folder.is_dir():
        return
    for path in sorted(folder.iterdir()):
        if (TEMPORARY_NAME.fullmatch(path.name) or _OLD_TEMPORARY.fullmatch(path.name)) and path.is_file():
            path.unlink(missing_ok=True)
            log(f"removed {path}: a temporary file left by an interrupted write")

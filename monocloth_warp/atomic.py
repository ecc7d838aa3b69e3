"""Atomic file writes, for every layer of the package: each goes to a temporary file in the destination
folder and is moved into place with ``os.replace``, so a reader never sees a half-written file and a
failed write leaves the old file (or none) and no temporary behind."""

from __future__ import annotations

import contextlib
import io
import json
import os
import re
import secrets
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import cv2
import numpy as np

# The names of atomic_output's temporary files (a kill while writing leaves one behind).
TEMPORARY_NAME = re.compile(r"\..+\.[0-9a-f]{12}\.tmp(\.[^.]*)?")


@contextlib.contextmanager
def atomic_output(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path`` to write to; on success it is moved onto ``path``.

    The temporary name keeps ``path``'s suffix, so tools that pick a format from the extension (ffmpeg,
    trimesh) see the right one. If the body raises, the temporary file is removed and ``path`` is untouched.
    The file gets the permissions of any new file (0666 less the umask), not mkstemp's private 0600.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.parent / f".{path.stem}.{secrets.token_hex(6)}.tmp{path.suffix}"
    os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))  # exclusive: never another's file
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder and ``os.replace``."""
    with atomic_output(path) as tmp:
        tmp.write_bytes(data)


def write_json(path: str | Path, obj: Any) -> None:
    """Write ``obj`` as indented JSON."""
    atomic_write_bytes(path, (json.dumps(obj, indent=1, sort_keys=False) + "\n").encode())


def write_npz(path: str | Path, arrays: Mapping[str, np.ndarray], *, compress: bool = False) -> None:
    """Write ``arrays`` as an ``.npz`` (``np.savez_compressed`` with ``compress``)."""
    buffer = io.BytesIO()
    (np.savez_compressed if compress else np.savez)(buffer, **arrays)
    atomic_write_bytes(path, buffer.getvalue())


def write_png(path: str | Path, image: np.ndarray, compression: int = 1) -> None:
    """Write an 8- or 16-bit PNG: ``image`` is [H, W] grey or [H, W, 3] RGB (not BGR), uint8 or uint16."""
    image = np.asarray(image)
    if image.dtype not in (np.uint8, np.uint16):
        raise TypeError(f"write_png({path}): expected uint8 or uint16, got {image.dtype}")
    if image.ndim == 3:
        if image.shape[2] != 3:
            raise ValueError(f"write_png({path}): expected [H, W] or [H, W, 3], got {list(image.shape)}")
        image = image[:, :, ::-1]
    elif image.ndim != 2:
        raise ValueError(f"write_png({path}): expected [H, W] or [H, W, 3], got {list(image.shape)}")
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(image), [cv2.IMWRITE_PNG_COMPRESSION, compression])
    if not ok:
        raise OSError(f"write_png({path}): OpenCV could not encode the image")
    atomic_write_bytes(path, buf.tobytes())


__all__ = ["TEMPORARY_NAME", "atomic_output", "atomic_write_bytes", "write_json", "write_npz", "write_png"]

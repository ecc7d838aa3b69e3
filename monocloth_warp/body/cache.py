"""The project's own compact cache of body-model data (NumPy ``.npz`` files, written atomically).

Location: ``$MONOCLOTH_CACHE_DIR`` if set, else ``~/.cache/monocloth_warp``; body models live in
its ``body/`` folder. Each entry is keyed by a hash of everything it depends on (model, package
version, model file, options and this module's format version), so a change to any of them
builds a new entry instead of reading a stale one. Entries are derived data: delete the folder at
any time.
"""

from __future__ import annotations

import hashlib
import json
import os
import warnings
import zipfile
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np

from monocloth_warp.atomic import write_npz

# Bump when the content or layout of an entry changes.
FORMAT_VERSION = 1
_META_KEY = "__meta__"


def cache_root() -> Path:
    """``$MONOCLOTH_CACHE_DIR`` or ``~/.cache/monocloth_warp``."""
    env = os.environ.get("MONOCLOTH_CACHE_DIR")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "monocloth_warp"


def cache_key(**parts: object) -> str:
    """A 20-hex-digit hash of the JSON of ``parts`` (sorted keys) and :data:`FORMAT_VERSION`."""
    text = json.dumps({"format": FORMAT_VERSION, **parts}, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:20]


def _narrow(a: np.ndarray) -> np.ndarray:
    if a.dtype == np.int64 and a.size and np.iinfo(np.int32).min <= a.min() and a.max() <= np.iinfo(np.int32).max:
        return a.astype(np.int32)
    return a


def save(path: Path, arrays: Mapping[str, np.ndarray], meta: Mapping, *, compress: bool = True) -> None:
    """Write a cache entry: ``arrays`` and JSON ``meta``, atomically.

    Integer arrays are stored as int32 when they fit; :func:`load` gives them back as int64.
    ``compress`` zips the file: worth it for mesh indices (about fourfold smaller), not for large
    float arrays (a tenth smaller, at ~70 ms per MB).
    """
    stored = {k: _narrow(np.asarray(v)) for k, v in arrays.items()}
    write_npz(path, {**stored, _META_KEY: np.array(json.dumps(meta))}, compress=compress)


def load(path: Path) -> tuple[dict[str, np.ndarray], dict]:
    """Read an entry written by :func:`save`: ``(arrays, meta)``."""
    with np.load(path, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files if k != _META_KEY}
        arrays = {k: a.astype(np.int64) if a.dtype == np.int32 else a for k, a in arrays.items()}
        meta = json.loads(str(data[_META_KEY]))
    return arrays, meta


def cached(
    path: Path, build: Callable[[], tuple[dict[str, np.ndarray], dict]], *, compress: bool = True
) -> tuple[dict[str, np.ndarray], dict]:
    """Load ``path`` if it is a readable entry, else ``build()`` it and save it there (see :func:`save`).

    An unreadable entry (truncated by a full disk, written by another version) is rebuilt with a
    warning rather than trusted.
    """
    if path.exists():
        try:
            return load(path)
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as err:
            warnings.warn(f"body-model cache entry {path} is unreadable ({err}); rebuilding it", stacklevel=2)
    arrays, meta = build()
    save(path, arrays, meta, compress=compress)
    return arrays, meta

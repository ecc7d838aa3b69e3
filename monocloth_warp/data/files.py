"""File I/O shared by every subject reader and writer: atomic writes, validated image reads, encodings.

Encodings used by the monocloth subject format (documented in ``docs/subject_format.md``):

* normals: unit vectors in the camera frame (OpenCV: x right, y down, z forward) stored in a 16-bit
  RGB PNG as ``round((n + 1) / 2 · 65535)``; the code (0, 0, 0) means "no normal" (background),
  which no unit vector encodes to.
* depth: camera-space z in metres stored in a 16-bit grey PNG as ``round(z / scale)``; 0 means
  "no depth" (background).

Every write goes through :mod:`monocloth_warp.atomic` (a temporary file in the destination folder
moved into place with ``os.replace``), so a reader never sees a half-written file.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from monocloth_warp.atomic import (  # noqa: F401 (the subject readers and writers import them from here)
    TEMPORARY_NAME,
    atomic_output,
    atomic_write_bytes,
    write_json,
    write_npz,
    write_png,
)

from .errors import Problems

_U16 = 65535


def read_image(
    path: Path,
    problems: Problems,
    field: str,
    *,
    channels: int,
    dtype: type | tuple[type, ...] = np.uint8,
    size: tuple[int, int] | None = None,
    drop_alpha: bool = False,
) -> np.ndarray | None:
    """Decode an image file and check it; on any problem record it and return ``None``.

    Returns [H, W] for ``channels == 1`` and [H, W, 3] RGB for ``channels == 3``. ``dtype`` is the
    sample type (or a tuple of accepted ones), ``size`` the expected (width, height).
    ``drop_alpha`` accepts RGBA and discards the alpha channel.
    """
    if not path.is_file():
        problems.add(path, field, "file is missing")
        return None
    data = np.fromfile(path, dtype=np.uint8)
    image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if image is None:
        problems.add(path, field, "not a readable image (corrupt, truncated or of an unknown type)")
        return None
    accepted = dtype if isinstance(dtype, tuple) else (dtype,)
    if image.dtype not in accepted:
        bits = " or ".join(f"{np.dtype(d).itemsize * 8}-bit" for d in accepted)
        problems.add(path, field, f"expected {bits} samples, got {image.dtype}")
        return None
    got = 1 if image.ndim == 2 else image.shape[2]
    if got == 4 and drop_alpha and channels == 3:
        image, got = image[:, :, :3], 3
    if got != channels:
        problems.add(path, field, f"expected {channels} channel(s), got {got}")
        return None
    if size is not None and (image.shape[1], image.shape[0]) != tuple(size):
        problems.add(path, field, f"expected {size[0]}×{size[1]} (width×height), got {image.shape[1]}×{image.shape[0]}")
        return None
    if channels == 3:
        image = np.ascontiguousarray(image[:, :, ::-1])
    return image


def read_npy(
    path: Path, problems: Problems, field: str, *, shape: tuple[int | None, ...] | None = None
) -> np.ndarray | None:
    """Load a numeric ``.npy`` array, check its shape (``None`` entries match any size) and finiteness."""
    if not path.is_file():
        problems.add(path, field, "file is missing")
        return None
    try:
        array = np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as exc:
        problems.add(path, field, f"not a readable .npy array ({exc})")
        return None
    if not np.issubdtype(array.dtype, np.number) and array.dtype != np.bool_:
        problems.add(path, field, f"expected a numeric array, got dtype {array.dtype}")
        return None
    if shape is not None and (
        array.ndim != len(shape) or any(s is not None and s != g for s, g in zip(shape, array.shape, strict=False))
    ):
        want = "[" + ", ".join("*" if s is None else str(s) for s in shape) + "]"
        problems.add(path, field, f"expected shape {want}, got {list(array.shape)}")
        return None
    if np.issubdtype(array.dtype, np.floating) and not np.isfinite(array).all():
        problems.add(path, field, f"{int((~np.isfinite(array)).sum())} NaN or infinite values")
        return None
    return array


def encode_normals(normals: np.ndarray) -> np.ndarray:
    """[H, W, 3] float unit normals (zero vector = none) → [H, W, 3] uint16 codes (0 = none)."""
    normals = np.asarray(normals, dtype=np.float64)
    valid = np.abs(normals).sum(-1) > 0
    code = np.rint((np.clip(normals, -1.0, 1.0) + 1.0) * (0.5 * _U16)).astype(np.uint16)
    code[~valid] = 0
    return code


def decode_normals(code: np.ndarray, with_error: bool = False):
    """[H, W, 3] uint16 codes → [H, W, 3] float32 unit normals, zero where the code is (0, 0, 0).

    With ``with_error``, also returns the largest deviation of a coded vector's length from 1
    (0 for a true normal map, up to rounding).
    """
    normals = code.astype(np.float32) * np.float32(2.0 / _U16) - np.float32(1.0)
    valid = code.any(-1)
    length = np.sqrt(np.einsum("hwc,hwc->hw", normals, normals))
    normals *= np.where(valid, 1.0 / np.maximum(length, 1e-12), 0.0).astype(np.float32)[..., None]
    if not with_error:
        return normals
    error = float(np.abs(length[valid] - 1.0).max()) if valid.any() else 0.0
    return normals, error


def depth_scale_for(max_depth: float) -> float:
    """The finest of 0.1, 0.2, 0.5, 1, 2, 5 … mm per unit that stores ``max_depth`` metres in 16 bits."""
    step = 1e-4
    while True:
        for mult in (1.0, 2.0, 5.0):
            if max_depth <= step * mult * _U16:
                return step * mult
        step *= 10.0


def encode_depth(depth: np.ndarray, scale: float) -> np.ndarray:
    """[H, W] float metres (0 = none) → uint16 units of ``scale`` metres; raises when out of range."""
    depth = np.asarray(depth, dtype=np.float64)
    code = np.rint(depth / scale)
    if code.size and (code.max() > _U16 or code.min() < 0):
        raise ValueError(
            f"depth in [{depth.min():.4g}, {depth.max():.4g}] m does not fit 16 bits at {scale} m per unit"
        )
    return code.astype(np.uint16)


def decode_depth(code: np.ndarray, scale: float) -> np.ndarray:
    return (code.astype(np.float64) * scale).astype(np.float32)


def read_mask(
    path: Path, problems: Problems, field: str, *, size: tuple[int, int] | None = None, invert: bool = False
) -> np.ndarray | None:
    """A person mask from an image (grey or colour, 8/16-bit; the first channel counts) or a ``.npy``.

    Values at or above half the range are the person (``invert`` flips this for datasets that store
    the background as white, e.g. NeuMan). Returns [H, W] bool, or ``None`` after recording a problem.
    """
    if path.suffix == ".npy":
        raw = read_npy(path, problems, field)
        if raw is None:
            return None
        if raw.ndim == 3 and raw.shape[2] in (1, 3, 4):
            raw = raw[:, :, 0]
        if raw.ndim != 2:
            problems.add(path, field, f"expected a [H, W] mask, got shape {list(raw.shape)}")
            return None
        top = 255.0 if raw.dtype == np.uint8 and raw.max() > 1 else 1.0
        mask = raw.astype(np.float32) >= 0.5 * top
    else:
        if not path.is_file():
            problems.add(path, field, "file is missing")
            return None
        data = np.fromfile(path, dtype=np.uint8)
        raw = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
        if raw is None:
            problems.add(path, field, "not a readable image (corrupt, truncated or of an unknown type)")
            return None
        if raw.ndim == 3:
            raw = raw[:, :, 0]
        top = 65535 if raw.dtype == np.uint16 else 255
        mask = raw >= (top + 1) // 2
    if size is not None and (mask.shape[1], mask.shape[0]) != tuple(size):
        problems.add(path, field, f"expected {size[0]}×{size[1]} (width×height), got {mask.shape[1]}×{mask.shape[0]}")
        return None
    return ~mask if invert else mask


def find_file(folder: Path, stem: str, extensions: tuple[str, ...]) -> Path | None:
    """The first ``folder/stem.ext`` that exists, trying ``extensions`` in order."""
    for ext in extensions:
        path = folder / f"{stem}{ext}"
        if path.is_file():
            return path
    return None

"""Checks shared by every subject reader: cameras, poses, label values, splits.

Each check adds what is wrong to a :class:`~monocloth_warp.data.errors.Problems` collector and
returns whether the data passed, so a reader can look at everything before it raises.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from .errors import Problems

_ROT_TOL = 1e-4


def check_cameras(Ks: np.ndarray, viewmats: np.ndarray, n: int, problems: Problems, file: Path | str) -> bool:
    """``Ks`` [n, 3, 3] pinhole intrinsics and ``viewmats`` [n, 4, 4] rigid world→camera transforms."""
    ok = True
    if Ks.shape != (n, 3, 3):
        problems.add(file, "K", f"expected shape [{n}, 3, 3] (one per frame), got {list(Ks.shape)}")
        ok = False
    if viewmats.shape != (n, 4, 4):
        problems.add(file, "viewmats", f"expected shape [{n}, 4, 4] (one per frame), got {list(viewmats.shape)}")
        ok = False
    if not ok:
        return False
    for name, a in (("K", Ks), ("viewmats", viewmats)):
        bad = ~np.isfinite(a).all(axis=(1, 2))
        if bad.any():
            problems.add(file, name, f"NaN or infinite values in frame(s) {np.flatnonzero(bad)[:10].tolist()}")
            ok = False
    if not ok:
        return False
    form = (
        (Ks[:, 0, 0] > 0)
        & (Ks[:, 1, 1] > 0)
        & (Ks[:, 1, 0] == 0)
        & (Ks[:, 2, 0] == 0)
        & (Ks[:, 2, 1] == 0)
        & (Ks[:, 2, 2] == 1)
    )
    if not form.all():
        problems.add(
            file,
            "K",
            f"entries {np.flatnonzero(~form)[:10].tolist()} are not pinhole intrinsics "
            "[[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0",
        )
        ok = False
    rot = viewmats[:, :3, :3]
    ortho = np.abs(np.einsum("nji,njk->nik", rot, rot) - np.eye(3)).max(axis=(1, 2)) < _ROT_TOL
    proper = np.linalg.det(rot) > 0
    bottom = np.all(viewmats[:, 3] == np.array([0.0, 0.0, 0.0, 1.0]), axis=1)
    rigid = ortho & proper & bottom
    if not rigid.all():
        problems.add(
            file,
            "viewmats",
            f"entries {np.flatnonzero(~rigid)[:10].tolist()} are not rigid transforms "
            "(rotation with det +1, bottom row [0, 0, 0, 1])",
        )
        ok = False
    return ok


def check_poses(
    poses: Mapping[str, np.ndarray],
    n: int,
    problems: Problems,
    file: Path | str,
    shapes: Mapping[str, Sequence[int]] | None = None,
) -> bool:
    """Every pose array is float, finite and [n, ...]; with ``shapes``, exactly the declared keys and shapes."""
    ok = True
    if shapes is not None:
        for key in shapes:
            if key not in poses:
                problems.add(file, key, "declared in subject.json but missing from the file")
                ok = False
        for key in poses:
            if key not in shapes:
                problems.add(file, key, f"not declared in subject.json (declared: {sorted(shapes)})")
                ok = False
    for key, value in poses.items():
        want = [n, *shapes[key]] if shapes is not None and key in shapes else None
        if not np.issubdtype(value.dtype, np.floating):
            problems.add(file, key, f"expected floating-point values, got {value.dtype}")
            ok = False
            continue
        if want is not None and list(value.shape) != want:
            problems.add(file, key, f"expected shape {want}, got {list(value.shape)}")
            ok = False
            continue
        if value.ndim == 0 or value.shape[0] != n:
            problems.add(file, key, f"expected one entry per frame ({n}), got shape {list(value.shape)}")
            ok = False
            continue
        finite = np.isfinite(value.reshape(n, -1)).all(axis=1)
        if not finite.all():
            problems.add(file, key, f"NaN or infinite values in frames {np.flatnonzero(~finite)[:10].tolist()}")
            ok = False
    return ok


def check_labels(labels: np.ndarray, allowed: np.ndarray, problems: Problems, file: Path | str, field: str) -> bool:
    """Every value of a label image is one of ``allowed`` (a bool table of 256 entries)."""
    present = np.flatnonzero(np.bincount(labels.reshape(-1), minlength=256))
    unknown = [int(v) for v in present if not allowed[v]]
    if unknown:
        problems.add(file, field, f"unknown labels {unknown} (allowed: {np.flatnonzero(allowed).tolist()})")
        return False
    return True


def split_indices(
    splits: Mapping[str, Sequence[str]], names: Sequence[str], problems: Problems, file: Path | str
) -> dict[str, np.ndarray]:
    """Frame names per split → int64 indices; unknown names and train/test overlap are problems."""
    position = {name: i for i, name in enumerate(names)}
    out: dict[str, np.ndarray] = {}
    for split, members in splits.items():
        unknown = [m for m in members if m not in position]
        if unknown:
            problems.add(file, f"splits.{split}", f"unknown frames {unknown[:10]}")
        out[split] = np.array([position[m] for m in members if m in position], dtype=np.int64)
    if "train" in out and "test" in out:
        both = sorted(set(out["train"].tolist()) & set(out["test"].tolist()))
        if both:
            problems.add(file, "splits", f"frames {[names[i] for i in both[:10]]} are in both train and test")
    return out

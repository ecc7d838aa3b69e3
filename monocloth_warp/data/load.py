"""One entry point for every subject format: :func:`load_subject`."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from .errors import Problems
from .frames import read_frames
from .monocloth_reader import read_monocloth
from .neuman import read_neuman
from .peoplesnapshot import read_peoplesnapshot
from .priors import Priors
from .resize import downscale_subject
from .subject import Subject
from .xhumans import read_xhumans

FORMATS = ("monocloth", "neuman", "peoplesnapshot", "xhumans", "frames")


def detect_format(path: str | Path) -> str:
    """The format of a subject folder, from the files that identify each layout."""
    root = Path(path)
    if (root / "subject.json").is_file():
        return "monocloth"
    if (root / "sparse" / "images.txt").is_file() and (root / "segmentations").is_dir():
        return "neuman"
    if (root / "render" / "cameras.npz").is_file() and (root / "render" / "image").is_dir():
        return "xhumans"
    if (root / "cameras.npz").is_file() and (root / "poses.npz").is_file() and (root / "masks").is_dir():
        return "peoplesnapshot"
    if (root / "images").is_dir():
        return "frames"
    problems = Problems(root)
    problems.add(root, "format", "no known layout: expected subject.json (monocloth), sparse/ + segmentations/ "
                 "(NeuMan), render/cameras.npz (X-Humans), cameras.npz + poses.npz + masks/ (PeopleSnapshot) "
                 "or images/ (a folder of frames)")  # fmt: skip
    problems.raise_if_any()
    raise AssertionError("unreachable")


def load_subject(
    path: str | Path, format: str = "auto", *, priors: Priors | None = None, downscale: float = 1, **options: Any
) -> Subject:
    """Load and validate a subject from disk into one in-memory :class:`Subject`.

    Args:
        path: the subject folder (for X-Humans, one take: ``<subject>/{train,test}/TakeN``).
        format: ``"auto"`` (detect from the layout), ``"monocloth"``, ``"neuman"``,
            ``"peoplesnapshot"``, ``"xhumans"`` or ``"frames"``.
        priors: where to read external depth/normal/parsing priors (not for ``"monocloth"``, whose
            subjects carry their own); by default the ``priors/`` folders under ``path``.
        downscale: shrink every view by this factor after loading (e.g. 2 for full-HD datasets);
            intrinsics are scaled to match (see ``resize``).
        options: format options — ``fps`` for all but monocloth; ``fov_deg`` for ``"frames"``;
            ``splits`` (name → frame indices) for ``"peoplesnapshot"``.

    Raises:
        SubjectError: listing every problem found (file, field, what was expected); nothing is
            returned partially loaded.
        ValueError: for an unknown format or option.
    """
    root = Path(path)
    if format == "auto":
        format = detect_format(root)
    if format not in FORMATS:
        raise ValueError(f"format: expected 'auto' or one of {FORMATS}, got {format!r}")
    if not root.is_dir():
        problems = Problems(root)
        problems.add(root, "", "not a folder")
        problems.raise_if_any()
    allowed = {
        "monocloth": set(),
        "neuman": {"fps"},
        "peoplesnapshot": {"fps", "splits"},
        "xhumans": {"fps"},
        "frames": {"fps", "fov_deg"},
    }[format]
    unknown = set(options) - allowed
    if unknown:
        raise ValueError(
            f"load_subject: options {sorted(unknown)} do not apply to {format!r} (it takes {sorted(allowed)})"
        )
    if format == "monocloth":
        if priors is not None:
            raise ValueError("priors: monocloth subjects carry their own channels; priors apply to the other formats")
        subject = read_monocloth(root)
    else:
        reader = {
            "neuman": read_neuman,
            "peoplesnapshot": read_peoplesnapshot,
            "xhumans": read_xhumans,
            "frames": read_frames,
        }
        subject = reader[format](root, priors=priors, **options)
    return subject if downscale == 1 else downscale_subject(subject, downscale)

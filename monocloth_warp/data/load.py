"""One entry point for every subject format: :func:`load_subject`."""

from __future__ import annotations

import re
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from monocloth_warp.errors import UserError

from .errors import Problems
from .frames import IMAGE_EXTENSIONS, read_frames
from .monocloth_reader import read_monocloth
from .neuman import read_neuman
from .peoplesnapshot import read_peoplesnapshot
from .peoplesnapshot_original import is_release
from .priors import Priors
from .resize import downscale_subject
from .subject import Subject
from .xhumans import read_xhumans

FORMATS = ("monocloth", "neuman", "peoplesnapshot", "xhumans", "frames")
CAMERA_OPTIONS = ("fov_deg", "focal_px")  # for a folder of frames without cameras.npz


def _npz_keys(path: Path) -> set[str]:
    try:
        with np.load(path, allow_pickle=False) as data:
            return set(data.files)
    except (ValueError, OSError, EOFError, zipfile.BadZipFile):
        return set()  # unreadable: the reader reports it


def _naming(root: Path) -> str | None:
    """``"peoplesnapshot"`` for InstantAvatar's file names (images/image_0000.png, masks/mask_0000.npy),
    ``"frames"`` when every image has a mask of the same stem, else None."""
    images = sorted(p for p in (root / "images").glob("*") if p.suffix.lower() in IMAGE_EXTENSIONS)
    masks = sorted((root / "masks").glob("*"))
    if not images:
        return None
    if (
        masks
        and all(re.fullmatch(r"image_\d+\.png", p.name) for p in images)
        and all(re.fullmatch(r"mask_\d+\.(npy|png)", p.name) for p in masks)
    ):
        return "peoplesnapshot"
    stems = {p.stem for p in masks if p.suffix in (".png", ".npy")}
    return "frames" if all(p.stem in stems for p in images) else None


def _frames_or_instantavatar(root: Path) -> str:
    """A folder of frames or PeopleSnapshot in InstantAvatar's layout, told apart by what cameras.npz holds
    (intrinsic/extrinsic/height/width or K/viewmats) and by the file names: either may decide alone, the
    names break a tie of cameras.npz holding both, and the two must not disagree."""
    cam = root / "cameras.npz"
    by_names = _naming(root)
    if not cam.is_file():
        return by_names or "frames"
    keys = _npz_keys(cam)
    by_cameras = {"peoplesnapshot"} if {"intrinsic", "extrinsic"} <= keys else set()
    by_cameras |= {"frames"} if "K" in keys else set()
    if by_names in by_cameras or (not by_cameras and by_names is not None):
        return by_names
    if len(by_cameras) == 1 and by_names is None:
        return by_cameras.pop()
    problems = Problems(root)
    names = {"peoplesnapshot": "InstantAvatar's (image_0000.png, mask_0000.npy)", "frames": "a frames folder's "
             "(masks/<stem> for images/<stem>)", None: "neither layout's"}[by_names]  # fmt: skip
    problems.add(cam, "format", f"ambiguous layout: cameras.npz holds {sorted(keys)} (PeopleSnapshot's "
                 "InstantAvatar layout has intrinsic, extrinsic, height, width; a folder of frames K, viewmats) and "
                 f"the file names are {names}: pass format='peoplesnapshot' or 'frames' (--format)")  # fmt: skip
    problems.raise_if_any()
    raise AssertionError("unreachable")


def detect_format(path: str | Path) -> str:
    """The format of a subject folder, from the files that identify each layout.

    A folder with any of PeopleSnapshot's release files (camera.pkl, masks.hdf5,
    reconstructed_poses.hdf5) is ``"peoplesnapshot"``; a folder with ``images/`` is ``"frames"`` or
    ``"peoplesnapshot"`` (InstantAvatar's layout) by what its cameras.npz holds and by its file names,
    and an error when those leave it ambiguous.
    """
    root = Path(path)
    if (root / "subject.json").is_file():
        return "monocloth"
    if (root / "sparse" / "images.txt").is_file() and (root / "segmentations").is_dir():
        return "neuman"
    if (root / "render" / "cameras.npz").is_file() and (root / "render" / "image").is_dir():
        return "xhumans"
    if is_release(root):
        return "peoplesnapshot"
    if (root / "images").is_dir() or (root / "cameras.npz").is_file():
        return _frames_or_instantavatar(root)
    problems = Problems(root)
    problems.add(root, "format", "no known layout: expected subject.json (monocloth), sparse/ + segmentations/ "
                 "(NeuMan), render/cameras.npz (X-Humans), camera.pkl + masks.hdf5 + reconstructed_poses.hdf5 + "
                 "<name>.mp4 (PeopleSnapshot) or images/ (InstantAvatar's PeopleSnapshot, a folder of "
                 "frames)")  # fmt: skip
    problems.raise_if_any()
    raise AssertionError("unreachable")


def own_cameras(root: str | Path, format: str) -> str | None:
    """The file a subject of ``format`` at ``root`` takes its cameras from, or None for a folder of frames
    without cameras.npz (the one layout that needs ``fov_deg`` or ``focal_px``)."""
    root = Path(root)
    if format == "frames":
        return "cameras.npz" if (root / "cameras.npz").is_file() else None
    if format == "peoplesnapshot":
        return "camera.pkl" if is_release(root) else "cameras.npz"
    return {"monocloth": "cameras.npz", "neuman": "sparse/cameras.txt", "xhumans": "render/cameras.npz"}[format]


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
        options: format options — ``fps`` for all but monocloth; ``fov_deg`` (vertical field of
            view, degrees) or ``focal_px`` (focal length, pixels) for ``"frames"`` without cameras.npz
            (None counts as not given); ``splits`` (name → video frame numbers), ``stride`` and
            ``max_frames`` for ``"peoplesnapshot"``.

    Raises:
        SubjectError: listing every problem found (file, field, what was expected); nothing is
            returned partially loaded.
        UserError: ``fov_deg`` and ``focal_px`` together, or either for a layout with its own cameras.
        ValueError: for an unknown format or option.
    """
    root = Path(path)
    if not root.exists():
        raise FileNotFoundError(f"{root}: no such subject folder")
    if format == "auto":
        format = detect_format(root)
    if format not in FORMATS:
        raise ValueError(f"format: expected 'auto' or one of {FORMATS}, got {format!r}")
    if not root.is_dir():
        problems = Problems(root)
        problems.add(root, "", "not a folder")
        problems.raise_if_any()
    camera = [k for k in CAMERA_OPTIONS if options.get(k) is not None]
    options = {k: v for k, v in options.items() if k not in CAMERA_OPTIONS or v is not None}
    if len(camera) > 1:
        raise UserError("fov_deg, focal_px: give one of them (a field of view or a focal length), not both")
    where = own_cameras(root, format) if camera else None
    if where is not None:
        raise UserError(f"{camera[0]}: {root} is a {format} subject with its own cameras ({where}); a field of "
                        "view or focal length applies only to a folder of frames without cameras.npz")  # fmt: skip
    allowed = {
        "monocloth": set(),
        "neuman": {"fps"},
        "peoplesnapshot": {"fps", "splits", "stride", "max_frames"},
        "xhumans": {"fps"},
        "frames": {"fps", *CAMERA_OPTIONS},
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

"""``--fov`` / ``--focal``: the camera of a folder of frames that has no cameras.npz, for every subcommand
that loads a subject (fit, eval; a later ``prepare``)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from monocloth_warp.errors import UserError


def add_camera_arguments(p: argparse.ArgumentParser) -> None:
    """``--fov DEG`` and ``--focal PX``, mutually exclusive (argparse refuses both in one line)."""
    group = p.add_mutually_exclusive_group()
    group.add_argument(
        "--fov",
        type=float,
        metavar="DEG",
        help="vertical field of view of a folder of frames without cameras.npz (a centred camera at the origin)",
    )
    group.add_argument(
        "--focal",
        type=float,
        metavar="PX",
        help="focal length in pixels (of the full-size images) of a folder of frames without cameras.npz",
    )


def camera_options(args: argparse.Namespace) -> dict[str, float]:
    """The ``load_subject`` options the flags give: ``{"fov_deg": …}``, ``{"focal_px": …}`` or ``{}``."""
    if args.fov is not None:
        return {"fov_deg": args.fov}
    if args.focal is not None:
        return {"focal_px": args.focal}
    return {}


def check_camera_options(options: dict[str, float | None], subject: Path | None, format: str = "auto") -> None:
    """Refuse a camera option (``fov_deg``/``focal_px``, from ``--fov``/``--focal``) for a subject that has
    its own cameras, naming the file they come from.

    ``subject`` None is the default (synthetic) subject. Detection errors are left to the loader.
    """
    given = [k for k in ("fov_deg", "focal_px") if options.get(k) is not None]
    if not given:
        return
    flag = {"fov_deg": "--fov", "focal_px": "--focal"}[given[0]]
    if subject is None:
        raise UserError(f"{flag}: the default subject has its own cameras; {flag} applies to a folder of frames")
    from monocloth_warp.data import SubjectError, detect_format
    from monocloth_warp.data.load import own_cameras

    try:
        fmt = detect_format(subject) if format == "auto" else format
        where = own_cameras(subject, fmt)
    except (SubjectError, KeyError):
        return  # not a subject the loader knows: it says so itself
    if where is not None:
        raise UserError(f"{flag}: {subject} is a {fmt} subject with its own cameras ({where}); --fov and --focal "
                        "apply only to a folder of frames without cameras.npz")  # fmt: skip


def recorded_camera(run_dir: Path, subject: Path) -> dict[str, float]:
    """The camera option a fit in ``run_dir`` used, when it was fitted to ``subject`` (its run.json says so)."""
    try:
        run = json.loads((run_dir / "run.json").read_text())
        data = json.loads((run_dir / "config.json").read_text())["data"]
    except (OSError, ValueError, KeyError, TypeError):
        return {}
    if not isinstance(run.get("subject"), str) or Path(run["subject"]).resolve() != subject.resolve():
        return {}
    return {k: data[k] for k in ("fov_deg", "focal_px") if data.get(k) is not None}

"""The avatar file: one versioned ``.pt`` holding everything needed to animate a fitted avatar.

Layout (``format = "monocloth-avatar"``, ``version = 3``; the full description, with what each
version changed, is ``docs/avatar_format.md``)::

    config          AvatarConfig as a dict (``closim`` and ``shading`` nested as dicts)
    template        AvatarTemplate tensors (the canonical mesh, skinning, parts, graph, feature influence)
    state           GaussianAvatar.state_dict() (Gaussians, triplane, classifier, CloSim, body MLP,
                    the feature override of a transferred garment, the light with a shading model)
    cloth           [N] bool cloth set
    body            {"model": "anny" | "smplx", "options": load_body_model keyword arguments}
    subject         {"name", "fps", ...} of the video it was fitted to (informational)
    window_seconds  CloSim's window half-width Δt in seconds (0: single-frame windows), or None
                    when the writer did not say (readers then use :data:`DEFAULT_WINDOW_SECONDS`)
    closim          whether the fit trained CloSim (False: fitted without it, the cloth follows
                    skinning only); absent or None reads as True
    pose_smoothing  σ in seconds of the temporal low-pass the fit applied to the subject's stored
                    poses (``data.pose_smoothing``), so that evaluation reads them the same way;
                    absent reads as 0 (the poses as stored)

The file holds tensors and plain Python values only (no pickled objects), so it is read with
``torch.load(weights_only=True)``: opening an avatar file never runs code from it. The body model is
stored by reference (its name and the options to load it with), never its assets,
so an avatar made from user SMPL-X files needs those files again to be animated. Older versions are
upgraded on load (:func:`_upgrade`); files of a newer version than this code reads are refused with a
message saying which versions it supports.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import torch

from monocloth_warp.avatar.closim import CloSimConfig
from monocloth_warp.data.files import atomic_output
from monocloth_warp.errors import UserError

from .model import AvatarConfig, GaussianAvatar
from .shading import ShadingConfig
from .template import AvatarTemplate

FORMAT = "monocloth-avatar"
VERSION = 3
SUPPORTED = (1, 2, 3)
# The paper's Δt = 0.2 s, for files that do not store the window they were fitted with.
DEFAULT_WINDOW_SECONDS = 0.2


def avatar_file(
    avatar: GaussianAvatar,
    body_model: str,
    body_options: dict[str, Any],
    subject: dict[str, Any],
    window_seconds: float | None = None,
    closim: bool = True,
    pose_smoothing: float = 0.0,
):
    """The dictionary written to an avatar file (save it with :func:`save_avatar` or ``torch.save``).

    Args:
        avatar: the avatar (any device; tensors are stored on the CPU).
        body_model, body_options: the body model by reference (``load_body_model(body_model, **body_options)``).
        subject: informational ``{"name", "fps", ...}`` of the video it was fitted to.
        window_seconds: the half-width Δt of CloSim's pose window during the fit, in seconds (0 when
            it was fitted on single frames), so that animation queries CloSim as it was trained.
        closim: whether the fit trained CloSim (False for the "w/o Δ*" ablation: users of the file
            then pose the cloth by skinning only).
        pose_smoothing: σ in seconds of the low-pass the fit applied to the subject's stored poses.
    """
    if window_seconds is not None and not window_seconds >= 0:
        raise ValueError(f"window_seconds: expected seconds >= 0 or None, got {window_seconds}")
    if not 0 <= pose_smoothing < float("inf"):
        raise ValueError(f"pose_smoothing: expected seconds >= 0, got {pose_smoothing}")
    return {
        "format": FORMAT,
        "version": VERSION,
        "config": dataclasses.asdict(avatar.config),
        "template": avatar.template.state(),
        "state": {k: v.cpu() for k, v in avatar.state_dict().items()},
        "cloth": avatar.cloth.cpu(),
        "body": {"model": body_model, "options": dict(body_options)},
        "subject": dict(subject),
        "window_seconds": None if window_seconds is None else float(window_seconds),
        "closim": bool(closim),
        "pose_smoothing": float(pose_smoothing),
    }


def save_avatar(path: str | Path, data: dict[str, Any]) -> None:
    """Write an :func:`avatar_file` dictionary to ``path`` atomically (a crash never leaves half a file)."""
    with atomic_output(path) as tmp:
        torch.save(data, tmp)


def _config(values: dict[str, Any]) -> AvatarConfig:
    values = dict(values)
    values["closim"] = CloSimConfig(**values["closim"])
    values["shading"] = ShadingConfig(**values["shading"])
    return AvatarConfig(**values)


def _upgrade(data: dict[str, Any]) -> dict[str, Any]:
    """An older file's dictionary in the current layout. Version 1 → 2: no window or CloSim flag was
    recorded (and its state has no feature override, which :class:`GaussianAvatar` loads as none).
    Version 2 → 3: no shading model (one colour per Gaussian, ``shading.model = "none"``)."""
    if data["version"] == 1:
        data = {**data, "window_seconds": None, "closim": None, "version": 2}
    if data["version"] == 2:
        config = {**data["config"], "shading": {"model": "none"}}
        data = {**data, "config": config, "version": 3}
    return data


def load_avatar(path: str | Path, device: torch.device | str = "cpu") -> tuple[GaussianAvatar, dict[str, Any]]:
    """Read an avatar file (any supported version).

    Returns:
        The avatar (on ``device``) and the file's information: ``body`` (``{"model", "options"}``),
        ``subject``, ``window_seconds`` (resolved: :data:`DEFAULT_WINDOW_SECONDS` when the file has
        none), ``closim`` (resolved: True when the file has none), ``pose_smoothing`` (0 when the file
        has none) and ``version`` (the version the file was written in).

    Raises:
        FileNotFoundError: no such file. ValueError: not an avatar file, a version this code does
        not read, or a malformed file (the message names the file and what is wrong).
    """
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(f"{path}: a folder, not an avatar file (expected the .pt that monocloth fit writes)")
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such avatar file")
    if path.stat().st_size == 0:
        raise ValueError(f"{path}: an empty file, not an avatar file")
    try:
        # Tensors and plain containers only: loading an avatar file never runs code from it.
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:
        raise ValueError(f"{path}: not an avatar file ({err})") from None
    return avatar_from_data(data, device, source=str(path))


def avatar_from_data(
    data: dict[str, Any], device: torch.device | str = "cpu", *, source: str = "avatar"
) -> tuple[GaussianAvatar, dict[str, Any]]:
    """The avatar and information of an :func:`avatar_file` dictionary (read from a file, or a live
    fit's snapshot), as :func:`load_avatar` returns them; ``source`` names it in errors (a ``ValueError``)."""
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise ValueError(f"{source}: not a monocloth avatar file (no format '{FORMAT}')")
    version = data.get("version")
    if version not in SUPPORTED:
        raise ValueError(f"{source}: avatar file version {version}; this monocloth_warp reads versions {SUPPORTED}")
    try:
        data = _upgrade(data)
        avatar = GaussianAvatar(AvatarTemplate.from_state(data["template"]), _config(data["config"]))
        avatar.set_cloth(data["cloth"])
        avatar.load_state_dict(data["state"])
        window, closim = data["window_seconds"], data["closim"]
        smoothing = float(data.get("pose_smoothing", 0.0))
        info = {"body": data["body"], "subject": data["subject"], "version": version, "pose_smoothing": smoothing}
    except (KeyError, TypeError, RuntimeError, ValueError) as err:
        raise ValueError(f"{source}: malformed avatar file ({err})") from None
    info["window_seconds"] = DEFAULT_WINDOW_SECONDS if window is None else float(window)
    info["closim"] = True if closim is None else bool(closim)
    return avatar.to(device), info


def load_body_of(info: dict[str, Any], device: torch.device | str = "cpu"):
    """The body model an avatar file refers to (``info`` from :func:`load_avatar`), on ``device``.

    Raises :class:`~monocloth_warp.errors.UserError` when the stored reference cannot be loaded
    (an unknown model, options this version does not take, SMPL-X files that are not there).
    """
    from monocloth_warp.body import load_body_model

    body = info["body"]
    try:
        return load_body_model(body["model"], device=device, **body["options"])
    except (TypeError, ValueError, FileNotFoundError) as err:
        raise UserError(
            f"the avatar's body model {body['model']!r} with options {body['options']} cannot be loaded: {err}"
        ) from None

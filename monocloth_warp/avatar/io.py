"""The avatar file: one versioned ``.pt`` holding everything needed to animate a fitted avatar.

Layout (``format = "monocloth-avatar"``, ``version = 1``)::

    config        AvatarConfig as a dict
    template      AvatarTemplate tensors (the canonical mesh, skinning, parts, graph, feature influence)
    state         GaussianAvatar.state_dict() (Gaussians, triplane, classifier, CloSim, body MLP)
    cloth         [N] bool cloth set
    body          {"model": "anny" | "smplx", "options": load_body_model keyword arguments}
    subject       {"name", "fps"} of the video it was fitted to (informational)

The body model is stored by reference (its name and the options to load it with), never its assets,
so an avatar made from user SMPL-X files needs those files again to be animated. Files of a newer
version than this code reads are refused with a message saying which versions it supports.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import torch

from monocloth_warp.cloth.closim import CloSimConfig

from .model import AvatarConfig, GaussianAvatar
from .template import AvatarTemplate

FORMAT = "monocloth-avatar"
VERSION = 1
SUPPORTED = (1,)


def avatar_file(avatar: GaussianAvatar, body_model: str, body_options: dict[str, Any], subject: dict[str, Any]):
    """The dictionary written to an avatar file (save it with ``torch.save``, atomically)."""
    return {
        "format": FORMAT,
        "version": VERSION,
        "config": dataclasses.asdict(avatar.config),
        "template": avatar.template.state(),
        "state": {k: v.cpu() for k, v in avatar.state_dict().items()},
        "cloth": avatar.cloth.cpu(),
        "body": {"model": body_model, "options": dict(body_options)},
        "subject": dict(subject),
    }


def _config(values: dict[str, Any]) -> AvatarConfig:
    values = dict(values)
    values["closim"] = CloSimConfig(**values["closim"])
    return AvatarConfig(**values)


def load_avatar(path: str | Path, device: torch.device | str = "cpu") -> tuple[GaussianAvatar, dict[str, Any]]:
    """Read an avatar file; returns the avatar (on ``device``) and the file's ``body``/``subject`` info."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such avatar file")
    try:
        data = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as err:
        raise ValueError(f"{path}: not an avatar file ({err})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise ValueError(f"{path}: not a monocloth avatar file (no format '{FORMAT}')")
    version = data.get("version")
    if version not in SUPPORTED:
        raise ValueError(f"{path}: avatar file version {version}; this monocloth_warp reads versions {SUPPORTED}")
    try:
        avatar = GaussianAvatar(AvatarTemplate.from_state(data["template"]), _config(data["config"]))
        avatar.set_cloth(data["cloth"])
        avatar.load_state_dict(data["state"])
    except (KeyError, TypeError, RuntimeError) as err:
        raise ValueError(f"{path}: malformed avatar file ({err})") from None
    return avatar.to(device), {"body": data["body"], "subject": data["subject"]}

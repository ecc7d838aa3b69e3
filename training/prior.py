"""Stage 2's start: a fit initialised from a pretrained prior (``monocloth fit SUBJECT --prior DIR``).

A prior (:data:`~.pretrain.PRIOR_FILE`, written by :class:`~.pretrain.Pretrainer`) holds the shared
networks (:data:`~.pretrain.SHARED`), every corpus subject's latent code and the avatar
configuration they were trained with. The fit takes the prior's latent size, starts the shared
networks from it and its latent code at the mean of the corpus' codes, and learns that code, the
subject's Gaussians and its own triplane (a residual over the decoded code's, from zero); with
``freeze`` the shared networks stay as pretrained (``optim.frozen``), otherwise they are fine-tuned.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import torch

from monocloth_warp.errors import UserError

from .config import FitConfig, with_overrides
from .pretrain import PRIOR_FILE, PRIOR_FORMAT, PRIOR_VERSION, SHARED

# The avatar fields that decide the shared networks' shapes: the fit must have the prior's.
NETWORK_FIELDS = ("triplane_channels", "latent_dim", "latent_resolution", "closim", "body_offsets")


@dataclass(frozen=True)
class Prior:
    """A loaded prior: ``networks`` (state dicts by :data:`~.pretrain.SHARED` name), ``latents [S, L]``."""

    path: Path
    avatar_config: dict
    pose_width: int
    networks: dict
    latents: torch.Tensor
    subjects: list


def load_prior(location: str | Path) -> Prior:
    """The prior in folder ``location`` (or the file itself); one-line errors for a missing or foreign file."""
    location = Path(location)
    path = location / PRIOR_FILE if location.is_dir() else location
    if not location.exists():
        raise FileNotFoundError(f"--prior: no such folder: {location}")
    if not path.is_file():
        raise FileNotFoundError(f"--prior {location}: holds no {PRIOR_FILE} (write one with monocloth pretrain)")
    try:
        doc = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # a truncated or foreign file: say which and why
        raise UserError(f"--prior {path}: not a readable prior ({str(err).splitlines()[0]})") from None
    if not isinstance(doc, dict) or doc.get("format") != PRIOR_FORMAT or doc.get("version") != PRIOR_VERSION:
        got = doc.get("format") if isinstance(doc, dict) else type(doc).__name__
        raise UserError(
            f"--prior {path}: not a prior of version {PRIOR_VERSION} (format {got!r}, expected {PRIOR_FORMAT!r})"
        )
    missing = sorted({"avatar_config", "pose_width", "networks", "latents", "subjects"} - set(doc))
    if missing or sorted(doc["networks"]) != sorted(SHARED):
        raise UserError(
            f"--prior {path}: incomplete prior (missing {missing or sorted(set(SHARED) - set(doc['networks']))})"
        )
    return Prior(path, doc["avatar_config"], int(doc["pose_width"]), doc["networks"], doc["latents"], doc["subjects"])


def prior_config(config: FitConfig, prior: Prior, freeze: bool = False) -> FitConfig:
    """``config`` for a fit from ``prior``: the prior's latent size (when ``config`` has none), the
    shared networks in ``optim.frozen`` with ``freeze``; an error naming the first network field whose
    value differs from the prior's."""
    ours = dataclasses.asdict(config.model.avatar)
    overrides: dict = {}
    if ours["latent_dim"] == 0:
        overrides["model.avatar.latent_dim"] = ours["latent_dim"] = prior.avatar_config["latent_dim"]
    for name in NETWORK_FIELDS:
        if ours[name] != prior.avatar_config.get(name):
            raise UserError(
                f"--prior {prior.path}: model.avatar.{name} is {prior.avatar_config.get(name)!r} in the prior and "
                f"{ours[name]!r} in this fit's configuration; fit with the prior's (--set) or pretrain with this one"
            )
    if freeze:
        overrides["optim.frozen"] = tuple(sorted({*config.optim.frozen, *SHARED}))
    return with_overrides(config, overrides)


def apply_prior(avatar, prior: Prior, body_name: str = "the body model") -> None:
    """Start ``avatar``'s shared networks from ``prior`` and its latent code at the corpus' mean code;
    an error when the avatar's template gives pose features of another width (another body model)."""
    width = int(avatar.t_feature_influence.shape[1])
    if width != prior.pose_width:
        raise UserError(
            f"--prior {prior.path}: made for pose features of {prior.pose_width} joints; this subject's "
            f"template ({body_name}) has {width}"
        )
    for name in SHARED:
        module = getattr(avatar, name)
        try:
            module.load_state_dict(prior.networks[name])
        except RuntimeError as err:
            first = str(err).splitlines()[1].strip() if "\n" in str(err) else str(err)
            raise UserError(f"--prior {prior.path}: its {name} network does not fit this avatar ({first})") from None
    with torch.no_grad():
        avatar.latent.copy_(prior.latents.mean(0).to(avatar.latent))

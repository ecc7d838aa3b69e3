"""LPIPS (v0.1, AlexNet) from locally available weights only — never downloaded, never random.

LPIPS needs two sets of weights that no wheel here ships together: the AlexNet backbone
(torchvision's ImageNet ``alexnet-owt-7be5be79.pth``) and LPIPS's linear calibration layers
(``weights/v0.1/alex.pth``, shipped inside the ``lpips`` package). :func:`find_lpips_weights` looks
for them where those projects keep them — torch hub's checkpoint folder
(``$TORCH_HOME/hub/checkpoints``, default ``~/.cache/torch/hub/checkpoints``) and the installed
``lpips`` package, located with :func:`importlib.util.find_spec` without importing it — or takes the
paths the caller gives. :func:`load_lpips` returns ``(None, reason)`` when either file is missing.

The network is written here because the ``lpips`` package imports torchvision, which does not
install beside this project's CPU torch. It matches ``lpips.LPIPS(net="alex", version="0.1")`` called
with ``normalize=True``: inputs in [0, 1] are mapped to [-1, 1], shifted and scaled per channel, the
five ReLU outputs of AlexNet's ``features`` are unit-normalised along channels, their squared
differences weighted by the 1×1 linear layers, averaged over space and summed over layers.
"""

from __future__ import annotations

import importlib.util
import pickle
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn

from .image import _pair

ALEXNET_FILE = "alexnet-owt-7be5be79.pth"
LINEAR_FILE = Path("weights") / "v0.1" / "alex.pth"
MIN_SIZE = 31  # smallest image side AlexNet's two stride-2 pools and stride-4 stem accept


class _AlexFeatures(nn.Module):
    """torchvision's AlexNet ``features`` (same layer indices, so its state dict loads as is)."""

    taps = (1, 4, 7, 9, 11)  # relu1 … relu5

    def __init__(self) -> None:
        super().__init__()
        self.features = nn.Sequential(
            nn.Conv2d(3, 64, 11, 4, 2), nn.ReLU(inplace=True), nn.MaxPool2d(3, 2),
            nn.Conv2d(64, 192, 5, padding=2), nn.ReLU(inplace=True), nn.MaxPool2d(3, 2),
            nn.Conv2d(192, 384, 3, padding=1), nn.ReLU(inplace=True),
            nn.Conv2d(384, 256, 3, padding=1), nn.ReLU(inplace=True),
            nn.Conv2d(256, 256, 3, padding=1), nn.ReLU(inplace=True),
        )  # fmt: skip

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        out = []
        for i, layer in enumerate(self.features):
            x = layer(x)
            if i in self.taps:
                out.append(x)
        return out


class LPIPS(nn.Module):
    """LPIPS distance (v0.1, AlexNet); lower is more similar, 0 for identical images.

    Build it with :func:`load_lpips`. Call ``lpips(pred, target)`` with images in [0, 1]
    (``[B, 3, H, W]`` or ``[B, H, W, 3]``, at least 31×31) to get ``[B]`` distances in the images'
    dtype. The weights are frozen; gradients flow to the inputs, so it serves as a loss too.
    """

    channels = (64, 192, 384, 256, 256)

    def __init__(self) -> None:
        super().__init__()
        self.net = _AlexFeatures()
        self.lins = nn.ModuleList(nn.Conv2d(c, 1, 1, bias=False) for c in self.channels)
        self.register_buffer("shift", torch.tensor([-0.030, -0.088, -0.188])[None, :, None, None])
        self.register_buffer("scale", torch.tensor([0.458, 0.448, 0.450])[None, :, None, None])
        self.requires_grad_(False).eval()

    def forward(self, pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        pred, target = _pair(pred, target)
        if min(pred.shape[-2:]) < MIN_SIZE:
            raise ValueError(
                f"pred: LPIPS needs images of at least {MIN_SIZE}×{MIN_SIZE} pixels, got {list(pred.shape[-2:])}"
            )
        if pred.device != self.shift.device:
            raise ValueError(f"pred: expected images on {self.shift.device} like the LPIPS network, got {pred.device}")
        dtype = self.shift.dtype
        a = (2 * pred.to(dtype) - 1 - self.shift) / self.scale
        b = (2 * target.to(dtype) - 1 - self.shift) / self.scale
        total = torch.zeros(pred.shape[0], device=pred.device, dtype=dtype)
        for fa, fb, lin in zip(self.net(a), self.net(b), self.lins, strict=True):
            na = fa / (fa.square().sum(1, keepdim=True).sqrt() + 1e-10)
            nb = fb / (fb.square().sum(1, keepdim=True).sqrt() + 1e-10)
            total = total + lin((na - nb).square()).mean(dim=(1, 2, 3))
        return total.to(pred.dtype)


@dataclass(frozen=True)
class LPIPSWeights:
    """Where the two LPIPS weight files are, ``None`` for one that was not found."""

    backbone: Path | None
    linear: Path | None

    @property
    def missing(self) -> str | None:
        """Why LPIPS cannot be built (one line), or ``None`` when both files were found."""
        if self.backbone is None:
            where = Path(torch.hub.get_dir()) / "checkpoints"
            return f"LPIPS unavailable: AlexNet backbone weights {ALEXNET_FILE} not found in {where}"
        if self.linear is None:
            return "LPIPS unavailable: linear weights (alex.pth v0.1) not found; pip install lpips or pass their path"
        return None


def find_lpips_weights(backbone: str | Path | None = None, linear: str | Path | None = None) -> LPIPSWeights:
    """Locate the two weight files without importing anything that could download them.

    A path given explicitly must exist (``FileNotFoundError`` otherwise); one left ``None`` is looked
    up in torch hub's checkpoint folder (backbone) or the installed ``lpips`` package (linear layers).
    """
    for name, path in (("backbone", backbone), ("linear", linear)):
        if path is not None and not Path(path).is_file():
            raise FileNotFoundError(f"LPIPS {name} weights: {path} does not exist")
    if backbone is None:
        candidate = Path(torch.hub.get_dir()) / "checkpoints" / ALEXNET_FILE
        backbone = candidate if candidate.is_file() else None
    if linear is None:
        spec = importlib.util.find_spec("lpips")  # finds the package without running its __init__
        for root in (spec.submodule_search_locations or []) if spec is not None else []:
            if (Path(root) / LINEAR_FILE).is_file():
                linear = Path(root) / LINEAR_FILE
                break
    return LPIPSWeights(None if backbone is None else Path(backbone), None if linear is None else Path(linear))


def _load_state(path: Path, what: str) -> dict[str, torch.Tensor]:
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, OSError) as err:
        raise ValueError(f"{path}: not a readable torch state dict of {what} ({err})") from None
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise ValueError(f"{path}: expected a state dict (name → tensor) of {what}, got {type(state).__name__}")
    return state


def _load_into(module: nn.Module, state: dict[str, torch.Tensor], path: Path, what: str) -> None:
    try:
        module.load_state_dict(state)
    except RuntimeError as err:
        detail = " ".join(str(err).split())  # torch's message spans lines and tabs
        raise ValueError(f"{path}: not {what} ({detail})") from None


def load_lpips(
    backbone: str | Path | None = None, linear: str | Path | None = None, device: torch.device | str = "cpu"
) -> tuple[LPIPS | None, str | None]:
    """An LPIPS network with real weights on ``device``, or ``(None, reason)`` when they are not found.

    Args:
        backbone: torchvision AlexNet state dict (``features.*`` keys are used, the classifier is
            ignored); default: ``$TORCH_HOME/hub/checkpoints/alexnet-owt-7be5be79.pth``.
        linear: LPIPS v0.1 AlexNet linear layers (``lin0.model.1.weight`` … ``lin4``); default: the
            installed ``lpips`` package's ``weights/v0.1/alex.pth``.

    Raises:
        FileNotFoundError: a path given explicitly does not exist.
        ValueError: a file is not a state dict of the expected network (names and shapes).
    """
    weights = find_lpips_weights(backbone, linear)
    if weights.missing:
        return None, weights.missing
    model = LPIPS()
    features = {k: v for k, v in _load_state(weights.backbone, "AlexNet").items() if k.startswith("features.")}
    _load_into(model.net, features, weights.backbone, "torchvision AlexNet weights")
    lin_state = _load_state(weights.linear, "LPIPS linear layers")
    # lpips names them lin{i}.model.1.weight (a Dropout precedes each 1×1 conv); ours are lins.{i}.weight.
    renamed = {k.removeprefix("lin").replace(".model.1.", "."): v for k, v in lin_state.items()}
    _load_into(model.lins, renamed, weights.linear, "LPIPS v0.1 AlexNet linear weights")
    return model.to(device), None

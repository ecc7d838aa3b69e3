"""Argument validation with messages that name the argument, what it is and what was expected.

Public: the toolkit's ops validate with it, and so do the rest of the project's public functions
(body models, metrics, export), so that every error reads the same way.

Shape checks are free. Value checks read the data back and so synchronise with the device: index
ranges are checked once per index tensor (memoized in ``_index_plans``), because a bad index would read
outside an array inside a kernel; float checks (finite weights) run unless the public op is called
with ``check_values=False``, which hot loops use once their inputs have been validated.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

FLOATS = (torch.float32, torch.float64)
INTS = (torch.int32, torch.int64)

Dim = int | str | None


def _fmt_shape(shape: Sequence[int]) -> str:
    return "[" + ", ".join(str(int(s)) for s in shape) + "]"


def _pattern(spec: Sequence[Dim]) -> str:
    return "[" + ", ".join("*" if s is None else str(s) for s in spec) + "]"


def _fmt_dtypes(dtypes: Sequence[torch.dtype]) -> str:
    return " or ".join(str(d).replace("torch.", "") for d in dtypes)


class Shapes:
    """Binds symbolic dimensions ("N", "J", …) across the arguments of one call.

    ``check(name, t, ("B", "N", 3))`` requires ``t`` to be 3-D with a last dimension of 3 and binds
    (or checks against earlier bindings) ``B`` and ``N``. ``None`` accepts any size.
    """

    def __init__(self, **bound: int) -> None:
        self.dims: dict[str, int] = dict(bound)
        self._origin: dict[str, str] = dict.fromkeys(bound, "the call")

    def check(self, name: str, t: torch.Tensor, spec: Sequence[Dim]) -> None:
        shape = t.shape
        if len(shape) != len(spec):
            raise ValueError(
                f"{name}: expected a {len(spec)}-D tensor of shape {_pattern(spec)}, got shape {_fmt_shape(shape)}"
            )
        dims = self.dims
        for axis, want in enumerate(spec):
            if want is None:
                continue
            got = shape[axis]
            if isinstance(want, int):
                if got != want:
                    raise ValueError(
                        f"{name}: expected shape {_pattern(spec)}, got {_fmt_shape(shape)} "
                        f"(dimension {axis} must be {want})"
                    )
            elif want in dims:
                if got != dims[want]:
                    raise ValueError(
                        f"{name}: expected shape {_pattern(spec)} with {want}={dims[want]} "
                        f"(from {self._origin[want]}), got {_fmt_shape(shape)}"
                    )
            else:
                dims[want] = int(got)
                self._origin[want] = name

    def __getitem__(self, dim: str) -> int:
        return self.dims[dim]


def tensor(name: str, t: object, dtypes: Sequence[torch.dtype]) -> torch.Tensor:
    """Require ``t`` to be a torch tensor of one of ``dtypes``."""
    if not isinstance(t, torch.Tensor):
        raise TypeError(f"{name}: expected a torch.Tensor, got {type(t).__name__}")
    if t.dtype not in dtypes:
        raise TypeError(f"{name}: expected dtype {_fmt_dtypes(dtypes)}, got {str(t.dtype).replace('torch.', '')}")
    return t


def same_dtype(reference: str, ref: torch.Tensor, **others: torch.Tensor | None) -> None:
    """Require every tensor of ``others`` (None skipped) to have the dtype of ``ref``, named ``reference``."""
    for name, t in others.items():
        if t is not None and t.dtype != ref.dtype:
            raise TypeError(
                f"{name}: expected dtype {str(ref.dtype).replace('torch.', '')} like {reference}, "
                f"got {str(t.dtype).replace('torch.', '')}"
            )


def same_device(reference: str, ref: torch.Tensor, **others: torch.Tensor | None) -> None:
    """Require every tensor of ``others`` (None skipped) to be on the device of ``ref``, named ``reference``."""
    for name, t in others.items():
        if t is not None and t.device != ref.device:
            raise ValueError(f"{name}: expected a tensor on {ref.device} like {reference}, got one on {t.device}")


def finite(name: str, t: torch.Tensor) -> None:
    """Require ``t`` to hold no NaN or infinite value (reads it back: a device sync)."""
    t = t.detach()
    if t.numel() and not bool(torch.isfinite(t).all()):
        bad = int((~torch.isfinite(t)).sum())
        raise ValueError(f"{name}: expected finite values, found {bad} NaN or infinite entries")


def index_range(name: str, t: torch.Tensor, upper: int, what: str) -> None:
    """Require ``0 <= t < upper``; ``what`` says what the index counts (e.g. "bones in bone_transforms")."""
    if t.numel() == 0:
        return
    lo, hi = int(t.min()), int(t.max())
    if lo < 0 or hi >= upper:
        raise ValueError(f"{name}: expected indices in [0, {upper}) ({upper} {what}), got values in [{lo}, {hi}]")


__all__ = ["FLOATS", "INTS", "Dim", "Shapes", "finite", "index_range", "same_device", "same_dtype", "tensor"]

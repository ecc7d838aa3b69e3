"""Plumbing of a Warp ↔ torch bridge: devices, streams, array aliasing, launches, kernel caches.

Public: every op in ``monocloth_warp.kernels`` is built on it, and so is the project's own Warp
code outside the toolkit (ray casting, UV baking, geometry metrics, the XPBD solver).

Conventions (every op in ``monocloth_warp.kernels`` follows them):

* The device comes from the input tensors; nothing is hard-coded to ``cuda``.
* On CUDA, kernels are launched on torch's *current* stream, so Warp work is ordered with the
  surrounding torch work without any host synchronisation.
* Tensors are wrapped, never copied, except that non-contiguous inputs are made contiguous first.
* Kernels are generated per scalar type (float32, float64) from one Python definition.
"""

from __future__ import annotations

import contextlib
import functools
import threading
from collections.abc import Callable, Iterator, Sequence
from typing import Any

import torch
import warp as wp

_WARP_SCALAR = {torch.float32: wp.float32, torch.float64: wp.float64}


# Held by every op around its Warp work (see warp_scope).
WARP_LOCK = threading.RLock()


@functools.cache
def _init_warp() -> None:
    wp.init()


def warp_device(device: torch.device) -> wp.context.Device:
    """The Warp device that aliases a torch device (``cpu`` or ``cuda:i``)."""
    _init_warp()
    if device.type == "cuda" and device.index is None:  # "cuda": torch's current CUDA device
        device = torch.device("cuda", torch.cuda.current_device())
    return wp.device_from_torch(device)


def warp_scalar(dtype: torch.dtype) -> type:
    """The Warp scalar type of a floating torch dtype (float32 or float64)."""
    return _WARP_SCALAR[dtype]


#: Warp wrappers of torch CUDA streams, by (device ordinal, stream handle). Wrapping registers the
#: handle with Warp's runtime and the wrapper unregisters it when it dies, so one wrapper per launch
#: would add two runtime calls to every op; each wrapper keeps its torch stream alive.
_STREAMS: dict[tuple[int, int], wp.Stream] = {}


def _warp_stream(device: torch.device) -> wp.Stream:
    stream = torch.cuda.current_stream(device)
    key = (stream.device.index, stream.cuda_stream)
    cached = _STREAMS.get(key)
    if cached is None:
        if len(_STREAMS) >= 64:  # streams the user made and dropped: forget the oldest wrapper
            _STREAMS.pop(next(iter(_STREAMS)))
        cached = _STREAMS[key] = wp.stream_from_torch(stream)
    return cached


@contextlib.contextmanager
def warp_scope(device: torch.device) -> Iterator[wp.context.Device]:
    """Make ``device`` Warp's current device and, on CUDA, torch's current stream its stream.

    One thread at a time: Warp's current device and stream are process-wide, and its CPU launches
    (module loading included) are not safe from several threads at once, so every op's Warp work
    holds one process-wide lock (reentrant: ops nest). A program that calls the kernels from
    several threads (the viewer's workers beside a fit) is then serialised here, not crashed."""
    wp_device = warp_device(device)
    with WARP_LOCK:
        if wp_device.is_cuda:
            with wp.ScopedDevice(wp_device), wp.ScopedStream(_warp_stream(device), sync_enter=False):
                yield wp_device
        else:
            with wp.ScopedDevice(wp_device):
                yield wp_device


def to_warp(t: torch.Tensor, dtype: type | None = None) -> Any:
    """A Warp array descriptor that aliases ``t`` (made contiguous first when it is not)."""
    if t.numel() == 0:
        # torch calls any empty tensor contiguous, whatever its strides; Warp checks them.
        t = torch.empty(t.shape, dtype=t.dtype, device=t.device)
    elif not t.is_contiguous():
        t = t.contiguous()
    return wp.from_torch(t, dtype=dtype, requires_grad=False, return_ctype=True)


def fresh_empty(like: torch.Tensor) -> torch.Tensor:
    """An uninitialised *contiguous* tensor of ``like``'s shape, dtype and device.

    Kernel outputs must be allocated with this (or :func:`fresh_zeros`), never ``torch.empty_like``:
    ``empty_like`` keeps a dense but permuted input's strides, and :func:`to_warp` would then hand the
    kernel a contiguous copy to write into, leaving the returned tensor unwritten.
    """
    return torch.empty(like.shape, dtype=like.dtype, device=like.device)


def fresh_zeros(like: torch.Tensor) -> torch.Tensor:
    """A zero-filled contiguous tensor of ``like``'s shape, dtype and device (see :func:`fresh_empty`)."""
    return torch.zeros(like.shape, dtype=like.dtype, device=like.device)


def launch(kernel: wp.Kernel, dim: int | Sequence[int], inputs: list, device: wp.context.Device) -> None:
    """Launch ``kernel`` unless the launch grid is empty (Warp rejects zero-sized grids on some paths)."""
    dims = (dim,) if isinstance(dim, int) else tuple(dim)
    if any(d == 0 for d in dims):
        return
    with WARP_LOCK:
        wp.launch(kernel, dim=dims, inputs=inputs, device=device, record_tape=False)


def per_scalar(factory: Callable[[type], Any]) -> Callable[[torch.dtype], Any]:
    """Turn ``factory(wp_scalar) -> kernels`` into a cached ``get(torch_dtype) -> kernels``.

    Each scalar type compiles its own Warp module once per process.
    """
    cached = functools.cache(factory)

    def get(dtype: torch.dtype) -> Any:
        return cached(warp_scalar(dtype))

    return get


class IndexPlanCache:
    """Memo of structures derived from integer index tensors (sort orders, CSR offsets).

    Index tensors such as skinning indices or mesh edges are fixed over a training run, while the
    ops that read them run every step. The cache keys on the tensor object and its version counter
    and holds a strong reference to it, so a key can never be recycled by another tensor, and an
    in-place change to the indices invalidates the entry.
    """

    def __init__(self, capacity: int = 128) -> None:
        self._capacity = capacity
        self._entries: dict[tuple, tuple[torch.Tensor, Any]] = {}

    def get(self, tag: str, index: torch.Tensor, extra: tuple, build: Callable[[], Any]) -> Any:
        key = (tag, id(index), index._version, extra)
        entry = self._entries.get(key)
        if entry is not None and entry[0] is index:
            self._entries[key] = self._entries.pop(key)  # most recently used last
            return entry[1]
        value = build()
        self._entries[key] = (index, value)
        while len(self._entries) > self._capacity:
            self._entries.pop(next(iter(self._entries)))
        return value


__all__ = [
    "WARP_LOCK",
    "IndexPlanCache",
    "fresh_empty",
    "fresh_zeros",
    "launch",
    "per_scalar",
    "to_warp",
    "warp_device",
    "warp_scalar",
    "warp_scope",
]

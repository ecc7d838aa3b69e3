"""Plumbing of a Warp ↔ torch bridge: devices, streams, array aliasing, launches, kernel caches.

Public: every op in ``monocloth_warp.kernels`` is built on it, and so is the project's own Warp
code outside the toolkit (ray casting, UV baking, geometry metrics, the XPBD solver).

Conventions (every op in ``monocloth_warp.kernels`` follows them):

* The device comes from the input tensors; nothing is hard-coded to ``cuda``.
* On CUDA, kernels are launched on torch's *current* stream, so Warp work is ordered with the
  surrounding torch work without any host synchronisation.
* Tensors are wrapped, never copied, except that non-contiguous inputs are made contiguous first
  (by :func:`to_warp`; :func:`launch_tensors` wraps any strides Warp can index).
* Kernels are generated per scalar type (float32, float64) from one Python definition.

:func:`launch_tensors` replays a launch Warp recorded once per kernel and device: a few µs of host
time a call instead of the tens that ``wp.launch`` of :func:`to_warp` arguments costs (both check
and convert every argument on every call). Every op launches through it: skinning, splatting,
spherical harmonics, the graph ops, the cloth energies and collision query, ray casting and visibility.

On the CPU, where Warp runs a launch on the calling thread, :func:`launch_split` runs the parts of one
pass at once from a small pool of :func:`cpu_threads` threads (:func:`launch_over_rows` for kernels
over independent points); the splatting passes, the collision query and the visibility rays use it.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import itertools
import os
import threading
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import torch
import warp as wp

_WARP_SCALAR = {torch.float32: wp.float32, torch.float64: wp.float64}


# Held by every op around its Warp work (see warp_scope).
WARP_LOCK = threading.RLock()


@functools.cache
def _init_warp() -> None:
    wp.init()


#: Warp devices by torch device, for devices that name one device (a tensor's device always does).
_DEVICES: dict[torch.device, wp.context.Device] = {}


def warp_device(device: torch.device) -> wp.context.Device:
    """The Warp device that aliases a torch device (``cpu`` or ``cuda:i``)."""
    cached = _DEVICES.get(device)
    if cached is not None:
        return cached
    _init_warp()
    if device.type == "cuda" and device.index is None:  # "cuda": torch's current CUDA device
        return wp.device_from_torch(torch.device("cuda", torch.cuda.current_device()))
    cached = _DEVICES[device] = wp.device_from_torch(device)
    return cached


def warp_scalar(dtype: torch.dtype) -> type:
    """The Warp scalar type of a floating torch dtype (float32 or float64)."""
    return _WARP_SCALAR[dtype]


#: Warp wrappers of torch CUDA streams, by (device ordinal, stream handle). Wrapping registers the
#: handle with Warp's runtime and the wrapper unregisters it when it dies, so one wrapper per launch
#: would add two runtime calls to every op; each wrapper keeps its torch stream alive.
_STREAMS: dict[tuple[int, int], wp.Stream] = {}


#: torch's current-stream handle of a device index, without building a torch Stream object (that
#: costs several µs a launch); torch.cuda.current_stream where this build has no such call.
_raw_stream = getattr(torch._C, "_cuda_getCurrentRawStream", None)


def _warp_stream(device: torch.device) -> wp.Stream:
    index = device.index if device.index is not None else torch.cuda.current_device()
    if _raw_stream is not None:
        key = (index, _raw_stream(index))
        cached = _STREAMS.get(key)
        if cached is not None:
            return cached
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


class _Replay:
    """One kernel's launch on one device, recorded by Warp once and replayed with new arguments.

    ``wp.launch`` converts and checks every argument on every call, and ``wp.from_torch`` builds a
    descriptor per array: together tens of µs for a kernel with a dozen arrays, more than the kernel
    itself takes at training sizes on a GPU. A recorded launch (``wp.launch(..., record_cmd=True)``)
    keeps the packed parameters, so a replay writes each tensor's data pointer (and each scalar's
    value) into them in place. A slot whose tensor differs in shape, dtype or (for a strided tensor)
    strides from the last call's is rebuilt by ``wp.from_torch``, which checks it as every launch
    did before.

    The recorded descriptors keep no reference to the tensors they last pointed at: between calls
    they are stale pointers that nothing launches.
    """

    __slots__ = ("cmd", "dims", "keys", "slots", "tail")

    def __init__(self, cmd: wp.Launch, dims: tuple[int, ...], tail: tuple[int, ...], slots: list) -> None:
        self.cmd = cmd
        self.dims = dims
        self.tail = tail  # the block dimension a tiled launch appends to the grid
        self.slots = slots  # per value: (kind, recorded parameter, Warp element dtype, argument index, adjoint)
        self.keys: list = [None] * len(slots)  # per value: the layout its descriptor was built for

    def run(self, values: Sequence, dims: tuple[int, ...], stream: wp.Stream | None) -> None:
        hold = self.bind(values, dims)
        self.cmd.launch(stream)
        del hold  # the contiguous copies had to outlive the launch's issue

    def bind(self, values: Sequence, dims: tuple[int, ...]) -> list:
        """Point the recorded parameters at ``values`` and the grid at ``dims``; returns the contiguous
        copies made on the way, which must stay alive until the launch has been issued."""
        keys = self.keys
        hold = []  # contiguous copies, alive until the launch has been issued
        for i, (value, (kind, param, dtype, arg, adjoint)) in enumerate(zip(values, self.slots, strict=True)):
            if kind is _ARRAY:
                if value is None:
                    if keys[i] is not None:
                        _overwrite(param, type(param)())  # a null array
                        keys[i] = None
                    continue
                if value.is_contiguous():
                    key = (value.shape, value.dtype)
                elif _strided_ok(value, dtype):
                    key = (value.shape, value.stride(), value.dtype)
                else:
                    value = value.contiguous()
                    hold.append(value)
                    key = (value.shape, value.dtype)
                if key == keys[i]:
                    param.data = value.data_ptr()
                else:
                    _overwrite(param, _descriptor(value, dtype))
                    keys[i] = key
            elif kind is _SCALAR:
                param.value = value
            else:  # a Warp vector or matrix value: Warp packs it (and replaces the parameter)
                self.cmd.set_param_at_index(arg, value, adjoint=adjoint)
        if dims != self.dims:
            self.cmd.set_dim(dims + self.tail)
            self.dims = dims
        return hold


_ARRAY, _SCALAR, _VALUE = "array", "scalar", "value"

#: Recorded launches by (kernel, Warp device alias, block dim, adjoint); None where Warp records none.
_REPLAYS: dict[tuple, _Replay | None] = {}


def _strided_ok(t: torch.Tensor, dtype: type) -> bool:
    """Whether Warp can index non-contiguous ``t`` as an array of ``dtype`` in place.

    Any strides do for scalars; a vector or matrix element's own entries must be contiguous."""
    inner = getattr(dtype, "_shape_", ())
    if not inner:
        return True
    k = len(inner)
    return (
        t.dim() >= k
        and tuple(t.shape[-k:]) == tuple(inner)
        and t.stride(-1) == 1
        and (k == 1 or t.stride(-2) == inner[-1])
    )


def _descriptor(t: torch.Tensor, dtype: type) -> Any:
    if t.is_contiguous():
        return to_warp(t, dtype)
    return wp.from_torch(t, dtype=dtype, requires_grad=False, return_ctype=True)


def _overwrite(target: ctypes.Structure, source: ctypes.Structure) -> None:
    # in place: a recorded CUDA launch holds the address of each parameter
    ctypes.memmove(ctypes.addressof(target), ctypes.addressof(source), ctypes.sizeof(target))


def _warp_args(kernel: wp.Kernel, values: Sequence, adjoint: bool) -> list:
    types = [a.type for a in kernel.adj.args] * (2 if adjoint else 1)
    return [to_warp(v, t.dtype) if isinstance(v, torch.Tensor) else v for v, t in zip(values, types, strict=True)]


def _launch_now(kernel, dims, args, n_inputs, adjoint, wp_device, block_dim, record):
    options = dict(
        inputs=args[:n_inputs],
        adj_inputs=args[n_inputs:],
        adjoint=adjoint,
        device=wp_device,
        record_tape=False,
        record_cmd=record,
    )
    if block_dim is None:
        return wp.launch(kernel, dim=dims, **options)
    return wp.launch_tiled(kernel, dim=dims, block_dim=block_dim, **options)


def _record(kernel, dims, values, n_inputs, adjoint, wp_device, block_dim) -> _Replay | None:
    cmd = _launch_now(kernel, dims, _warp_args(kernel, values, adjoint), n_inputs, adjoint, wp_device, block_dim, True)
    if not isinstance(cmd, wp.Launch):  # e.g. Warp's deterministic mode on CUDA
        return None
    num_args = len(kernel.adj.args)
    slots = []
    for i in range(len(values)):
        arg, adjoint_arg = i % num_args, i >= num_args
        t = kernel.adj.args[arg].type
        param = cmd.params[1 + i]
        if wp.types.is_array(t):
            # from_torch's descriptors keep their tensors alive; the recorded ones must not
            for attr in ("_ref", "_gradref"):
                if hasattr(param, attr):
                    setattr(param, attr, None)
            slots.append((_ARRAY, param, t.dtype, arg, adjoint_arg))
        elif isinstance(param, ctypes._SimpleCData):
            slots.append((_SCALAR, param, None, arg, adjoint_arg))
        else:
            slots.append((_VALUE, None, None, arg, adjoint_arg))
    return _Replay(cmd, dims, (cmd.block_dim,) if block_dim is not None else (), slots)


def launch_tensors(
    kernel: wp.Kernel,
    dim: int | Sequence[int],
    inputs: Sequence,
    device: torch.device,
    *,
    block_dim: int | None = None,
    adj_inputs: Sequence | None = None,
) -> None:
    """Launch ``kernel`` on torch tensors: ``wp.launch`` of :func:`to_warp` arguments, at a fraction of the cost.

    Args:
        kernel: a Warp kernel.
        dim: the launch grid; nothing runs when it is empty.
        inputs: one value per kernel parameter: a torch tensor for an array (aliased, whatever its
            strides, unless a vector or matrix element's own entries are not contiguous: then a
            contiguous copy; the element type comes from the kernel's signature; an int64 tensor
            for a uint64 array, such as ``wp.Mesh`` ids), None for a null array, an int or float for
            a scalar (a ``wp.Mesh`` id included), a Warp value for a vector or matrix.
        device: the tensors' torch device; on CUDA the kernel runs on torch's current stream.
        block_dim: launch as ``wp.launch_tiled`` with this block dimension (None: ``wp.launch``).
        adj_inputs: launch the kernel's adjoint, with these (same kinds as ``inputs``) as the adjoints.

    Each (kernel, device, block dim, adjoint) is recorded once and replayed (see :class:`_Replay`);
    it needs no :func:`warp_scope` around it. Holds :data:`WARP_LOCK` while it writes and launches.
    """
    dims = (dim,) if isinstance(dim, int) else tuple(dim)
    if 0 in dims:
        return
    wp_device = warp_device(device)
    adjoint = adj_inputs is not None
    values = [*inputs, *adj_inputs] if adjoint else inputs
    key = (kernel, wp_device.alias, block_dim, adjoint)
    with WARP_LOCK:
        replay = _REPLAYS.get(key, False)
        if replay is False:
            replay = _REPLAYS[key] = _record(kernel, dims, values, len(inputs), adjoint, wp_device, block_dim)
        if replay is not None:
            replay.run(values, dims, _warp_stream(device) if wp_device.is_cuda else None)
            return
        with warp_scope(device):
            args = _warp_args(kernel, values, adjoint)
            _launch_now(kernel, dims, args, len(inputs), adjoint, wp_device, block_dim, False)


#: Environment variable that sets :func:`cpu_threads`' starting value (a positive integer).
CPU_THREADS_ENV = "MONOCLOTH_CPU_THREADS"

_cpu_threads: int | None = None  # None: not chosen yet (the environment or the machine decides)
_pool: tuple[int, int, ThreadPoolExecutor] | None = None  # (pid, workers, pool)
_POOL_LOCK = threading.Lock()


def _usable_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def env_cpu_threads() -> int | None:
    """``$MONOCLOTH_CPU_THREADS`` as a count (None when unset or blank); ValueError when it is not a
    positive integer."""
    env = os.environ.get(CPU_THREADS_ENV, "").strip()
    if not env:
        return None
    if not env.isdigit() or int(env) < 1:
        raise ValueError(f"${CPU_THREADS_ENV}: expected a positive integer, got {env!r}")
    return int(env)


def cpu_threads() -> int:
    """How many threads the CPU ops may split one pass over (see :func:`launch_split`).

    Warp runs a CPU launch on the calling thread, and releases the GIL while it runs; the ops whose
    launches dominate a CPU training step (the splatting rasteriser's forward and backward, the body
    collision's closest-face query, shadow ray casting) cut them into this many parts, launched at once
    from a small pool of threads. The starting value is
    ``$MONOCLOTH_CPU_THREADS`` when set, else the cores this process may use, at most 2. Independent
    of torch's thread count (``torch.set_num_threads``): the pool's threads sleep between launches,
    they do not spin-wait as OpenMP's do.
    """
    global _cpu_threads
    if _cpu_threads is None:
        env = env_cpu_threads()
        _cpu_threads = min(_usable_cores(), 2) if env is None else env
    return _cpu_threads


def set_cpu_threads(n: int) -> None:
    """Set :func:`cpu_threads` for this process (1: every CPU launch on the calling thread).

    Process-wide, like ``torch.set_num_threads``: the threads are the machine's, not a model's."""
    global _cpu_threads
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"n: expected a positive int, got {n!r}")
    _cpu_threads = n


def _worker_pool(workers: int) -> ThreadPoolExecutor:
    """The process's pool of at least ``workers`` threads, made on first use (again after a fork)."""
    global _pool
    with _POOL_LOCK:
        pid = os.getpid()
        if _pool is None or _pool[0] != pid or _pool[1] < workers:
            if _pool is not None and _pool[0] == pid:
                _pool[2].shutdown(wait=False)
            # a forked child inherits the parent's pool object but none of its threads: make its own
            _pool = (pid, workers, ThreadPoolExecutor(max_workers=workers, thread_name_prefix="warp-cpu"))
        return _pool[2]


def launch_split(
    parts: Sequence[tuple[wp.Kernel, int | Sequence[int], Sequence]],
    device: torch.device,
    *,
    block_dim: int | None = None,
) -> None:
    """Launch the parts of one CPU pass at once, each ``(kernel, dim, inputs)`` from its own thread.

    As :func:`launch_tensors` (same ``dim`` and ``inputs``), for a pass cut into parts that write
    disjoint memory, or each into its own buffers: the calling thread runs the first part while the
    pool of :func:`cpu_threads` − 1 threads runs the others (Warp releases the GIL in a CPU launch),
    and the call returns when all are done. Parts with an empty grid are skipped.

    Each part needs a kernel of its own **Warp module** (the kernel made once per part, under a name of
    its own): on the CPU a module's tile storage is reached through one static pointer of the module,
    which every launch of any of its kernels sets on entry and restores on exit, so two launches of one
    module at once would share one tiled kernel's scratch, and may write through a pointer the other
    thread left behind even without tiles. Holds :data:`WARP_LOCK` for the whole call (the workers
    launch on its behalf).
    """
    if device.type != "cpu":
        raise ValueError(f"device: launch_split runs CPU launches, got {device}")
    if len({id(kernel) for kernel, _, _ in parts}) != len(parts):
        raise ValueError("parts: expected a kernel of its own for each part (its recorded launch is the part's)")
    wp_device = warp_device(device)
    with WARP_LOCK:
        ready = []
        for kernel, dim, inputs in parts:
            dims = (dim,) if isinstance(dim, int) else tuple(dim)
            if 0 in dims:
                continue
            key = (kernel, wp_device.alias, block_dim, False)
            replay = _REPLAYS.get(key, False)
            if replay is False:
                replay = _REPLAYS[key] = _record(kernel, dims, inputs, len(inputs), False, wp_device, block_dim)
            if replay is None:  # Warp records no CPU launch this way: one after the other instead
                launch_tensors(kernel, dims, inputs, device, block_dim=block_dim)
                continue
            ready.append((replay, replay.bind(inputs, dims)))
        if not ready:
            return
        pool = _worker_pool(len(parts) - 1) if len(ready) > 1 else None
        futures = [pool.submit(replay.cmd.launch, None) for replay, _ in ready[1:]] if pool else []
        try:
            ready[0][0].cmd.launch(None)
        finally:
            for f in futures:  # every part is done before the buffers may be reused, even after an error
                f.exception()
        for f in futures:
            f.result()


def cpu_parts(device: torch.device, work: int, min_work: int) -> int:
    """Into how many parts to cut a pass of ``work`` units that may be split at least ``min_work`` a part.

    1 on CUDA (one launch covers the device) and for small passes, where handing a part to another
    thread would cost a sizeable share of what it saves; else up to :func:`cpu_threads`."""
    if device.type != "cpu":
        return 1
    return max(1, min(cpu_threads(), work // max(min_work, 1)))


def launch_over_rows(
    kernel_of: Callable[[int], wp.Kernel],
    dim: int | Sequence[int],
    inputs_of: Callable[[int, int], Sequence],
    device: torch.device,
    *,
    min_rows: int,
) -> None:
    """:func:`launch_tensors` of a kernel whose grid's last dimension indexes independent rows (points,
    rays), cut on the CPU into :func:`cpu_parts` ranges of rows launched at once (:func:`launch_split`).

    Args:
        kernel_of: ``kernel_of(part)`` the kernel of a part: part 0 the kernel itself, each other part
            the same kernel made again in a Warp module of its own (see :func:`launch_split`).
        dim: the launch grid; its last entry is the number of rows.
        inputs_of: ``inputs_of(lo, hi)`` the kernel's inputs for rows ``lo`` to ``hi`` − 1: the per-row
            tensors sliced there (views: strided outputs are written in place), the rest as they are.
        device: the tensors' device; on CUDA one launch, ``kernel_of(0)`` with ``inputs_of(0, rows)``.
        min_rows: the fewest rows worth a part of their own.
    """
    dims = (dim,) if isinstance(dim, int) else tuple(dim)
    rows = dims[-1]
    parts = cpu_parts(device, rows, min_rows)
    if parts == 1:
        launch_tensors(kernel_of(0), dims, inputs_of(0, rows), device)
        return
    bounds = [rows * p // parts for p in range(parts + 1)]
    launch_split(
        [
            (kernel_of(p), (*dims[:-1], hi - lo), inputs_of(lo, hi))
            for p, (lo, hi) in enumerate(itertools.pairwise(bounds))
        ],
        device,
    )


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
    "CPU_THREADS_ENV",
    "WARP_LOCK",
    "IndexPlanCache",
    "cpu_parts",
    "cpu_threads",
    "env_cpu_threads",
    "fresh_empty",
    "fresh_zeros",
    "launch_over_rows",
    "launch_split",
    "launch_tensors",
    "per_scalar",
    "set_cpu_threads",
    "to_warp",
    "warp_device",
    "warp_scalar",
    "warp_scope",
]

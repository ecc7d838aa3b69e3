"""One Warp kernel launch as a torch autograd op, differentiated by Warp's automatic adjoint.

No ``wp.Tape`` is involved: the backward launches the kernel's generated adjoint directly
(``wp.launch(..., adjoint=True)``) with the torch cotangents as output adjoints, which keeps it free
of per-call tape bookkeeping. Every backward gets fresh zero gradient buffers, so repeated backward
calls (``retain_graph=True``) are exact and nothing the caller owns is ever zeroed or aliased.

When to use it rather than a hand-written backward (``lbs.py``, ``graph.py``):

* Use it for per-element kernels — one thread per triangle, bending stencil, vertex or vertex-time
  sample — whose forward reads a handful of entries and writes only its own output entry. The
  automatic adjoint turns each read into an atomic add; a vertex is read by about six triangles,
  so the contention is negligible, and the adjoint is exact by construction (it is derived from
  the forward code, branches included).
* Write the backward by hand when the automatic adjoint would be a contended scatter (many threads
  adding into few entries, e.g. bone gradients in LBS), when the forward has a dynamic loop with
  non-linear loop-carried state (Warp's adjoint does not replay such loops), when the op is linear
  and its adjoint is a cheaper gather (the cotangent Laplacian in ``cloth.py``), or when gradients
  must be bitwise reproducible on CUDA, where float atomics add in an unspecified order (the CPU
  backend runs them in order).

Inputs are made contiguous first (Warp arrays alias torch storage), the launch runs on torch's
current CUDA stream through ``warp_scope``, and under ``torch.no_grad`` it is a plain launch.
Gradients flow to every floating tensor input that requires them; integer inputs never get one.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import torch
import warp as wp
from torch.autograd.function import once_differentiable

from .bridge import fresh_zeros, launch_tensors


class Arr(NamedTuple):
    """A tensor kernel argument and the Warp dtype of its elements (None: the tensor's scalar type)."""

    tensor: torch.Tensor
    dtype: Any = None


@dataclass(frozen=True)
class Out:
    """An output array the op allocates: its torch shape and dtype, and the Warp element dtype."""

    shape: tuple[int, ...]
    dtype: torch.dtype
    wp_dtype: Any = None


@dataclass(frozen=True)
class _Plan:
    kernel: wp.Kernel
    dim: tuple[int, ...]
    layout: tuple  # per kernel input: ("t", tensor position, wp dtype) or ("v", value)
    outputs: tuple[Out, ...]


def _values(plan: _Plan, tensors: Sequence[torch.Tensor | None]) -> list:
    """The kernel's input arguments: the tensors (or None) and plain values in the layout's order."""
    return [tensors[entry[1]] if entry[0] == "t" else entry[1] for entry in plan.layout]


class _Launch(torch.autograd.Function):
    @staticmethod
    def forward(ctx, plan: _Plan, *tensors: torch.Tensor):
        tensors = tuple(t.contiguous() for t in tensors)
        device = tensors[0].device
        outs = [torch.empty(o.shape, dtype=o.dtype, device=device) for o in plan.outputs]
        launch_tensors(plan.kernel, plan.dim, _values(plan, tensors) + outs, device)
        ctx.plan = plan
        ctx.save_for_backward(*tensors)
        return tuple(outs)

    @staticmethod
    @once_differentiable
    def backward(ctx, *v_outs: torch.Tensor | None):
        plan: _Plan = ctx.plan
        tensors = ctx.saved_tensors
        device = tensors[0].device
        wants = ctx.needs_input_grad[1:]
        grads = [
            fresh_zeros(t) if want and t.is_floating_point() else None for t, want in zip(tensors, wants, strict=True)
        ]
        if all(g is None for g in grads) or any(d == 0 for d in plan.dim):
            return (None, *grads)
        cotangents = [
            torch.zeros(o.shape, dtype=o.dtype, device=device) if v is None else v
            for v, o in zip(v_outs, plan.outputs, strict=True)
        ]
        scratch = [torch.empty(o.shape, dtype=o.dtype, device=device) for o in plan.outputs]
        launch_tensors(
            plan.kernel,
            plan.dim,
            _values(plan, tensors) + scratch,
            device,
            adj_inputs=_values(plan, grads) + cotangents,
        )
        return (None, *grads)


def launch_autodiff(
    kernel: wp.Kernel,
    dim: int | Sequence[int],
    inputs: Sequence[Arr | Any],
    outputs: Sequence[Out],
) -> tuple[torch.Tensor, ...]:
    """Launch ``kernel`` with ``inputs`` followed by freshly allocated ``outputs``, differentiably.

    Args:
        kernel: a Warp kernel with backward enabled whose parameters are ``inputs`` then ``outputs``,
            in that order, and which writes each output entry from one thread only.
        dim: the launch grid.
        inputs: each an :class:`Arr` (a tensor, all on one device) or a plain value (int, float, Warp
            scalar or vector) passed through unchanged.
        outputs: the arrays to allocate on the inputs' device.

    Returns:
        The outputs, differentiable w.r.t. every floating tensor input.
    """
    dims = (dim,) if isinstance(dim, int) else tuple(dim)
    tensors: list[torch.Tensor] = []
    layout: list[tuple] = []
    for item in inputs:
        if isinstance(item, Arr):
            layout.append(("t", len(tensors), item.dtype))
            tensors.append(item.tensor)
        else:
            layout.append(("v", item))
    if not tensors:
        raise ValueError("launch_autodiff: expected at least one tensor input")
    plan = _Plan(kernel=kernel, dim=dims, layout=tuple(layout), outputs=tuple(outputs))
    return _Launch.apply(plan, *tensors)


__all__ = ["Arr", "Out", "launch_autodiff"]

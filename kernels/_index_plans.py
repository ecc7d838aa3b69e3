"""The toolkit's index plans: range checks and sort orders of index tensors, built once per tensor.

Private to ``monocloth_warp.kernels``: the ops that take index tensors (skinning indices, mesh
faces and edges) check and sort them here, in one :class:`~.bridge.IndexPlanCache`.
"""

from __future__ import annotations

import torch

from . import checks
from .bridge import IndexPlanCache

PLANS = IndexPlanCache()


def checked_index_range(name: str, index: torch.Tensor, upper: int, what: str) -> None:
    """Check ``0 <= index < upper`` once per index tensor (a device sync the first time only).

    Out-of-range indices would read or write outside an array inside a kernel, so index tensors are
    always checked; the memo keeps that off the hot path.
    """
    PLANS.get("range", index, (upper,), lambda: checks.index_range(name, index, upper, what) or True)


def segment_plan(index: torch.Tensor, num_segments: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Group the entries of a 1-D index tensor by value, on the index's device, without host sync.

    Returns ``order [M] int32`` (entries sorted by segment, stable) and ``offsets [S+1] int32`` so that
    the entries of segment ``s`` are ``order[offsets[s]:offsets[s+1]]``. The caller guarantees
    ``0 <= index < num_segments``.
    """

    def build() -> tuple[torch.Tensor, torch.Tensor]:
        flat = index.reshape(-1)
        sorted_values, order = torch.sort(flat, stable=True)
        bounds = torch.arange(num_segments + 1, device=flat.device, dtype=sorted_values.dtype)
        offsets = torch.searchsorted(sorted_values, bounds)
        return order.to(torch.int32), offsets.to(torch.int32)

    return PLANS.get("segment", index, (num_segments,), build)

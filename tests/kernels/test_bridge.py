"""bridge.launch_tensors: replayed launches see each call's tensors, shapes, strides and scalars."""

from __future__ import annotations

import ctypes
import gc
import weakref

import torch
import warp as wp

from monocloth_warp.kernels.bridge import launch_tensors


@wp.kernel(enable_backward=False, module="unique")
def _scaled_rows(
    rows: wp.array[wp.vec3],  # [N]
    weights: wp.array2d[float],  # [N, K]
    offset: wp.array[float],  # [1] or null
    scale: float,
    out: wp.array[wp.vec3],  # [N]
):
    i = wp.tid()
    w = float(0.0)
    for k in range(weights.shape[1]):
        w += weights[i, k]
    if offset:
        w += offset[0]
    out[i] = scale * w * rows[i]


def _expected(rows, weights, offset, scale):
    w = weights.sum(1) + (offset[0] if offset is not None else 0.0)
    return scale * w[:, None] * rows


def test_each_call_sees_its_own_tensors_shapes_strides_and_scalars(device, gen):
    def draw(n, k):
        return (torch.rand((n, 3), generator=gen).to(device), torch.rand((n, k), generator=gen).to(device))

    calls = []
    for n, k in [(5, 2), (5, 2), (9, 4), (5, 2)]:  # repeated and changing shapes
        rows, weights = draw(n, k)
        calls.append((rows, weights, None, 2.0))
    rows, weights = draw(6, 3)
    calls.append((rows, weights.t().contiguous().t(), torch.tensor([0.5], device=device), -1.0))  # strided
    wide = torch.rand((6, 4), generator=gen).to(device)
    calls.append((wide[:, :3], weights, None, 3.0))  # rows whose vectors are contiguous: aliased
    calls.append((rows.t().contiguous().t(), weights, None, 1.5))  # vectors not contiguous: copied
    for rows, weights, offset, scale in calls:
        out = torch.empty_like(rows, memory_format=torch.contiguous_format)
        launch_tensors(_scaled_rows, rows.shape[0], [rows, weights, offset, scale, out], device)
        torch.testing.assert_close(out, _expected(rows, weights, offset, scale))


def test_empty_grids_launch_nothing(device):
    out = torch.full((0, 3), 7.0, device=device)
    launch_tensors(_scaled_rows, 0, [out, torch.empty((0, 2), device=device), None, 1.0, out], device)


def test_the_recorded_launch_keeps_no_tensor_alive(device, gen):
    rows = torch.rand((4, 3), generator=gen).to(device)
    weights = torch.rand((4, 2), generator=gen).to(device)
    out = torch.empty_like(rows)
    refs = [weakref.ref(t) for t in (rows, weights, out)]
    launch_tensors(_scaled_rows, 4, [rows, weights, None, 1.0, out], device)
    del rows, weights, out
    gc.collect()
    assert all(r() is None for r in refs)


@wp.kernel(enable_backward=False, module="unique")
def _offset_ids(
    base: wp.uint64,
    ids: wp.array[wp.uint64],  # [N]
    out: wp.array[wp.uint64],  # [N]
):
    i = wp.tid()
    out[i] = ids[i] + base


def test_uint64_scalars_are_ints_and_uint64_arrays_int64_tensors(device):
    """How ``wp.Mesh`` ids travel (a scalar id, or a tensor of ids): every bit, the top one included."""
    top = 1 << 63
    for base, ids in [(3, [top + 5, 7]), (top + 1, [1, top - 1]), (0, [top + 9])]:
        signed = torch.tensor([ctypes.c_int64(i).value for i in ids], device=device)
        out = torch.empty_like(signed)
        launch_tensors(_offset_ids, signed.shape[0], [base, signed, out], device)
        assert [ctypes.c_uint64(v).value for v in out.tolist()] == [(i + base) % (1 << 64) for i in ids]

"""Gaussian splatting, stage 2: tile intersections, their depth order, and each tile's range.

Every projected Gaussian emits one entry per 16×16 tile its bounding box touches. The entries are
sorted by the 64-bit key ``(camera · tiles + tile) << 32 | float32 bits of depth`` (positive floats
order like their bit patterns) with Warp's radix sort over just the bits in use, so each tile's
Gaussians end up contiguous and front to back. ``tile_offsets[t] : tile_offsets[t + 1]`` is then tile
``t``'s range in the sorted list (``t`` counts over cameras × tiles).

Sizing the intersection buffer needs the total count on the host: this is the one device
synchronisation of a rasterisation call. Memory grows with the number of intersections only.
"""

from dataclasses import dataclass
from typing import NamedTuple

import torch
import warp as wp

from .bridge import launch_tensors, per_scalar, warp_scope
from .splat_project import TILE_SIZE


class _EmitKernels(NamedTuple):
    """The intersection-emitting kernel of one scalar type and the mean's vector type."""

    emit: wp.Kernel
    vec2: type


def _make_kernels(s: type) -> _EmitKernels:
    vec2 = wp.types.vector(2, s)
    size = s(TILE_SIZE)

    @wp.kernel(enable_backward=False, module="unique")
    def emit_intersections(
        means2d: wp.array2d[vec2],  # [C, N] pixel means from the projection
        radii: wp.array2d[wp.vec2i],  # [C, N]
        ends: wp.array2d[wp.int64],  # [C, N] inclusive prefix sum of the tile counts
        depth_bits: wp.array2d[wp.int32],  # [C, N] bit patterns of the float32 depths
        tiles_x: int,
        tiles_y: int,
        keys: wp.array[wp.int64],  # [M] out: (camera · tiles + tile) << 32 | depth bits
        flat_ids: wp.array[wp.int32],  # [M] out: camera · N + Gaussian
    ):
        c, n = wp.tid()
        r = radii[c, n]
        if r[0] == 0 and r[1] == 0:
            return
        m = means2d[c, n]
        rx = s(r[0])
        ry = s(r[1])
        # the projection's tile rule in the projection's precision, so the count matches its slots
        x0 = wp.clamp(int(wp.floor((m[0] - rx) / size)), 0, tiles_x)
        x1 = wp.clamp(int(wp.floor((m[0] + rx) / size)) + 1, 0, tiles_x)
        y0 = wp.clamp(int(wp.floor((m[1] - ry) / size)), 0, tiles_y)
        y1 = wp.clamp(int(wp.floor((m[1] + ry) / size)) + 1, 0, tiles_y)
        out = ends[c, n] - wp.int64((x1 - x0) * (y1 - y0))
        base = c * tiles_x * tiles_y
        flat = wp.int32(c * means2d.shape[1] + n)
        bits = wp.int64(depth_bits[c, n])
        for ty in range(y0, y1):
            for tx in range(x0, x1):
                keys[out] = (wp.int64(base + ty * tiles_x + tx) << wp.int64(32)) | bits
                flat_ids[out] = flat
                out += wp.int64(1)

    return _EmitKernels(emit=emit_intersections, vec2=vec2)


_emit_kernels = per_scalar(_make_kernels)


@wp.kernel(enable_backward=False, module="unique")
def _tile_ranges(
    keys: wp.array[wp.int64],  # [M] sorted
    count: int,
    offsets: wp.array[wp.int32],  # [C·T + 1] out: first entry of each tile, M at the end
):
    t = wp.tid()
    lo = int(0)
    hi = count
    while lo < hi:  # first entry whose tile is t or later
        mid = (lo + hi) // 2
        if int(keys[mid] >> wp.int64(32)) < t:
            lo = mid + 1
        else:
            hi = mid
    offsets[t] = wp.int32(lo)


@dataclass(frozen=True)
class Intersections:
    """Sorted tile intersections of one rasterisation call (all tensors on the inputs' device).

    Attributes:
        flat_ids: ``[M] int32`` camera · N + Gaussian of each intersection, per tile front to back.
        tile_offsets: ``[C·T + 1] int32`` tile ``t``'s entries are ``flat_ids[tile_offsets[t]:tile_offsets[t+1]]``.
        tiles_x, tiles_y: number of tiles across and down one image.
        count: M, the number of intersections.
    """

    flat_ids: torch.Tensor
    tile_offsets: torch.Tensor
    tiles_x: int
    tiles_y: int
    count: int


def _array(t: torch.Tensor, dtype: type, device) -> wp.array:
    # a Warp array aliasing a contiguous 1-D tensor (cheaper than wp.from_torch)
    return wp.array(ptr=t.data_ptr(), dtype=dtype, shape=t.shape, device=device, copy=False)


def tile_grid(width: int, height: int) -> tuple[int, int]:
    """Tiles across and down an image of ``width × height`` pixels."""
    return -(-width // TILE_SIZE), -(-height // TILE_SIZE)


def intersect_tiles(
    means2d: torch.Tensor, radii: torch.Tensor, depths: torch.Tensor, tile_counts: torch.Tensor, width: int, height: int
) -> Intersections:
    """Bin projected Gaussians into tiles and sort each tile's list by depth.

    Args:
        means2d: ``[C, N, 2]`` pixel means from the projection.
        radii: ``[C, N, 2] int32`` box half-widths, 0 for culled Gaussians.
        depths: ``[C, N]`` camera z.
        tile_counts: ``[C, N] int32`` tiles touched by each Gaussian (same rule as here).
        width, height: image size in pixels.
    """
    device = means2d.device
    num_cams, num_gauss = radii.shape[:2]
    tiles_x, tiles_y = tile_grid(width, height)
    num_tiles = num_cams * tiles_x * tiles_y
    ends = torch.cumsum(tile_counts.reshape(-1), 0, dtype=torch.int64)  # cameras one after another
    total = int(ends[-1]) if ends.numel() else 0  # the one host synchronisation
    if total >= 2**31:
        raise ValueError(f"rasterize_gaussians: {total} tile intersections exceed the int32 index range")
    # the radix sort uses the second half of both buffers as scratch
    keys = torch.empty(2 * max(total, 1), dtype=torch.int64, device=device)
    flat_ids = torch.empty(2 * max(total, 1), dtype=torch.int32, device=device)
    # _tile_ranges writes every offset; with no intersection every tile's range is empty
    tile_offsets = (torch.empty if total else torch.zeros)(num_tiles + 1, dtype=torch.int32, device=device)
    if total:
        depth_bits = depths.detach().to(torch.float32).view(torch.int32)
        kern = _emit_kernels(means2d.dtype)
        launch_tensors(
            kern.emit,
            (num_cams, num_gauss),
            [means2d, radii, ends.view(num_cams, num_gauss), depth_bits, tiles_x, tiles_y, keys, flat_ids],
            device,
        )
        end_bit = 32 + max(int(num_tiles - 1).bit_length(), 1)
        with warp_scope(device) as wp_device:
            wp.utils.radix_sort_pairs(
                _array(keys, wp.int64, wp_device), _array(flat_ids, wp.int32, wp_device), total, 0, end_bit
            )
        launch_tensors(_tile_ranges, num_tiles + 1, [keys, total, tile_offsets], device)
    return Intersections(flat_ids[:total], tile_offsets, tiles_x, tiles_y, total)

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

import torch
import warp as wp

from ._bridge import launch, to_warp, warp_scope
from .splat_project import TILE_SIZE


@wp.kernel(enable_backward=False, module="unique")
def _emit_intersections(
    means2d_x: wp.array2d(dtype=float),  # [C, N] float32 copies of the pixel means
    means2d_y: wp.array2d(dtype=float),
    radii: wp.array2d(dtype=wp.vec2i),  # [C, N]
    offsets: wp.array2d(dtype=wp.int32),  # [C, N] exclusive prefix sum of the tile counts
    tiles_x: int,
    tiles_y: int,
    tile_ids: wp.array(dtype=wp.int32),  # [M] out: camera · tiles + tile
    flat_ids: wp.array(dtype=wp.int32),  # [M] out: camera · N + Gaussian
):
    c, n = wp.tid()
    r = radii[c, n]
    if r[0] == 0 and r[1] == 0:
        return
    mx = means2d_x[c, n]
    my = means2d_y[c, n]
    rx = float(r[0])
    ry = float(r[1])
    size = float(TILE_SIZE)
    x0 = wp.clamp(int(wp.floor((mx - rx) / size)), 0, tiles_x)
    x1 = wp.clamp(int(wp.floor((mx + rx) / size)) + 1, 0, tiles_x)
    y0 = wp.clamp(int(wp.floor((my - ry) / size)), 0, tiles_y)
    y1 = wp.clamp(int(wp.floor((my + ry) / size)) + 1, 0, tiles_y)
    out = offsets[c, n]
    base = c * tiles_x * tiles_y
    flat = c * means2d_x.shape[1] + n
    for ty in range(y0, y1):
        for tx in range(x0, x1):
            tile_ids[out] = wp.int32(base + ty * tiles_x + tx)
            flat_ids[out] = wp.int32(flat)
            out += 1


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
    counts = tile_counts.reshape(-1).to(torch.int64)
    ends = torch.cumsum(counts, 0)
    total = int(ends[-1]) if ends.numel() else 0  # the one host synchronisation
    if total >= 2**31:
        raise ValueError(f"rasterize_gaussians: {total} tile intersections exceed the int32 index range")
    tile_ids = torch.empty(total, dtype=torch.int32, device=device)
    flat_ids = torch.empty(2 * max(total, 1), dtype=torch.int32, device=device)
    if total:
        offsets = (ends - counts).to(torch.int32).reshape(num_cams, num_gauss)
        mxy = means2d.detach().to(torch.float32)
        with warp_scope(device) as wp_device:
            launch(
                _emit_intersections,
                (num_cams, num_gauss),
                [
                    to_warp(mxy[..., 0]),
                    to_warp(mxy[..., 1]),
                    to_warp(radii, wp.vec2i),
                    to_warp(offsets),
                    tiles_x,
                    tiles_y,
                    to_warp(tile_ids),
                    to_warp(flat_ids),
                ],
                wp_device,
            )
            depth_bits = depths.detach().to(torch.float32).reshape(-1).view(torch.int32)
            keys = torch.empty(2 * total, dtype=torch.int64, device=device)
            keys[:total] = (tile_ids.to(torch.int64) << 32) | depth_bits[flat_ids[:total].long()].to(torch.int64)
            end_bit = 32 + max(int(num_tiles - 1).bit_length(), 1)
            wp.utils.radix_sort_pairs(wp.from_torch(keys), wp.from_torch(flat_ids), total, begin_bit=0, end_bit=end_bit)
        sorted_tiles = (keys[:total] >> 32).to(torch.int32)
    else:
        sorted_tiles = tile_ids
    bounds = torch.arange(num_tiles + 1, device=device, dtype=torch.int32)
    tile_offsets = torch.searchsorted(sorted_tiles, bounds, out_int32=True)
    return Intersections(flat_ids[:total], tile_offsets, tiles_x, tiles_y, total)

"""Differentiable 3D Gaussian splatting: the public op ``rasterize_gaussians`` and its autograd bridges.

The pipeline, each stage in its own module:

1. ``splat_project`` — EWA projection of every Gaussian into every camera (hand-written backward);
2. ``splat_bin`` — tile intersections sorted by (camera, tile, depth) (not differentiable);
3. ``splat_raster`` — tile-based front-to-back compositing and its hand-written backward.

Two ``torch.autograd.Function`` objects connect them, so the projected means of ``meta["means2d"]``
are a node of the graph (call ``retain_grad()`` on them for densification statistics).
"""

import torch
from torch.autograd.function import once_differentiable

from . import checks
from .bridge import cpu_parts, fresh_empty, launch_split, launch_tensors
from .splat_bin import Intersections, intersect_tiles, tile_grid
from .splat_project import CONIC_A, CONIC_C, DEPTH, MEAN_X, MEAN_Y, OPACITY, RECORD
from .splat_project import kernels as project_kernels
from .splat_raster import GRAD_RECORD, channel_width
from .splat_raster import kernels as raster_kernels


class _Project(torch.autograd.Function):
    @staticmethod
    def forward(ctx, means, quats, scales, opacities, viewmats, ks, width, height, near, far):
        kern = project_kernels(means.dtype)
        num_cams, num_gauss = viewmats.shape[0], means.shape[0]
        tiles_x, tiles_y = tile_grid(width, height)
        opts = dict(dtype=means.dtype, device=means.device)
        means2d = torch.empty((num_cams, num_gauss, 2), **opts)
        conics = torch.empty((num_cams, num_gauss, 3), **opts)
        depths = torch.empty((num_cams, num_gauss), **opts)
        radii = torch.empty((num_cams, num_gauss, 2), dtype=torch.int32, device=means.device)
        tile_counts = torch.empty((num_cams, num_gauss), dtype=torch.int32, device=means.device)
        records = torch.empty((num_cams, num_gauss, RECORD), **opts)
        launch_tensors(
            kern.forward,
            (num_cams, num_gauss),
            [means, quats, scales, opacities, viewmats, ks, width, height, near, far, tiles_x, tiles_y,
             means2d, conics, depths, radii, tile_counts, records],
            means.device,
        )  # fmt: skip
        ctx.save_for_backward(means, quats, scales, viewmats, ks, radii, conics)
        ctx.size = (width, height)
        ctx.mark_non_differentiable(radii, tile_counts, records)
        return means2d, conics, depths, radii, tile_counts, records

    @staticmethod
    @once_differentiable
    def backward(ctx, v_means2d, v_conics, v_depths, _v_radii, _v_counts, _v_records):
        means, quats, scales, viewmats, ks, radii, conics = ctx.saved_tensors
        kern = project_kernels(means.dtype)
        v_means = fresh_empty(means)
        v_quats = fresh_empty(quats)
        v_scales = fresh_empty(scales)
        launch_tensors(
            kern.backward,
            means.shape[0],
            [means, quats, scales, viewmats, ks, *ctx.size, radii, conics, v_means2d, v_conics, v_depths,
             v_means, v_quats, v_scales],
            means.device,
        )  # fmt: skip
        return v_means, v_quats, v_scales, None, None, None, None, None, None, None


#: A CPU pass is split over threads (``bridge.cpu_parts``) only with this many tile–Gaussian
#: intersections a part (a part then takes about a millisecond): below it the split's fixed costs, a
#: hand-over to the pool and, backward, a part's own gradient buffers and their sum, start to show.
SPLIT_MIN_INTERSECTIONS = 2048


def _scene_inputs(records, feats, bgs, flat_ids, tile_offsets, meta) -> list:
    """The leading arguments shared by the forward and backward rasterisation kernels."""
    width, height, tiles_x, tiles_y = meta[-4:]
    return [records, feats, bgs, flat_ids, tile_offsets, width, height, tiles_x, tiles_x * tiles_y]


def _launch_blocks(pass_of, blocks: int, lead: list, tail_of, parts: int, device: torch.device, block_dim: int):
    """Launch a rasterisation pass of ``blocks`` blocks: ``pass_of(replica)`` its kernel, ``lead`` the
    arguments before the block range, ``tail_of(part)`` those after it.

    In one launch, or (``parts`` > 1, CPU) in ``parts`` launches at once, part ``p`` the blocks
    ``p, p + parts, …``: interleaved, so that every part gets tiles from all over the image (the busy
    ones are where the subject is). A block writes only its own pixels, so the parts' writes are disjoint."""
    if parts == 1:
        launch_tensors(pass_of(0), blocks, [*lead, 0, 1, *tail_of(0)], device, block_dim=block_dim)
        return
    launch_split(
        [(pass_of(p), -(-(blocks - p) // parts), [*lead, p, parts, *tail_of(p)]) for p in range(parts)],
        device,
        block_dim=block_dim,
    )


class _Rasterize(torch.autograd.Function):
    @staticmethod
    def forward(ctx, means2d, conics, depths, opacities, features, backgrounds, records, isect, width, height):
        # means2d, conics, depths and opacities carry the gradients; the kernels read their values
        # from the projection's records (the same numbers, laid out for the rasteriser)
        num_cams, num_gauss = means2d.shape[:2]
        num_channels = features.shape[1]
        k = channel_width(num_channels)
        blocks_per_tile = -(-num_channels // k)
        is_cuda = means2d.device.type == "cuda"
        kern = raster_kernels(means2d.dtype, k, is_cuda)
        records = records.reshape(num_cams * num_gauss, RECORD)
        feats = features.contiguous()
        bgs = backgrounds.contiguous() if backgrounds is not None else feats.new_zeros((num_cams, num_channels))
        pixels = num_cams * height * width
        opts = dict(dtype=means2d.dtype, device=means2d.device)
        render = torch.empty((pixels, num_channels), **opts)
        alpha = torch.empty(pixels, **opts)
        depth = torch.empty(pixels, **opts)
        trans = torch.empty(pixels, **opts)
        last = torch.empty(pixels, dtype=torch.int32, device=means2d.device)
        ctx.meta = (num_cams, num_gauss, k, blocks_per_tile, width, height, isect.tiles_x, isect.tiles_y)
        scene = (records, feats, bgs, isect.flat_ids, isect.tile_offsets)
        blocks = num_cams * isect.tiles_x * isect.tiles_y * kern.forward_bands * blocks_per_tile
        ctx.parts = min(cpu_parts(means2d.device, isect.count, SPLIT_MIN_INTERSECTIONS), blocks)
        _launch_blocks(
            lambda replica: raster_kernels(means2d.dtype, k, is_cuda, replica).forward,
            blocks,
            _scene_inputs(*scene, ctx.meta),
            lambda part: [render, alpha, depth, trans, last],
            ctx.parts,
            means2d.device,
            kern.fwd_shape.block_dim(is_cuda),
        )
        ctx.save_for_backward(*scene, depth, trans, last)
        ctx.has_background = backgrounds is not None
        shape = (num_cams, height, width)
        return render.reshape(*shape, num_channels), alpha.reshape(*shape, 1), depth.reshape(*shape, 1)

    @staticmethod
    @once_differentiable
    def backward(ctx, v_render, v_alpha, v_depth):
        records, feats, bgs, flat_ids, tile_offsets, depth, trans, last = ctx.saved_tensors
        num_cams, num_gauss, k, blocks_per_tile, width, height, tiles_x, tiles_y = ctx.meta
        is_cuda = records.device.type == "cuda"
        kern = raster_kernels(records.dtype, k, is_cuda)
        pixels = num_cams * height * width
        blocks = num_cams * tiles_x * tiles_y * kern.backward_bands * blocks_per_tile
        parts = min(ctx.parts, blocks)
        # The kernel adds each block's sums into the gradients with (on the CPU, plain) adds: each part
        # of a split pass gets buffers of its own, summed afterwards.
        sums = [
            (
                records.new_zeros((num_cams * num_gauss, GRAD_RECORD)),
                torch.zeros(feats.shape, dtype=feats.dtype, device=feats.device),
                torch.zeros(bgs.shape, dtype=bgs.dtype, device=bgs.device),
            )
            for _ in range(parts)
        ]
        cotangents = [
            v_render.reshape(pixels, -1),  # autograd materialises missing cotangents as zeros
            v_alpha.reshape(pixels),
            v_depth.reshape(pixels),
        ]
        _launch_blocks(
            lambda replica: raster_kernels(records.dtype, k, is_cuda, replica).backward,
            blocks,
            _scene_inputs(records, feats, bgs, flat_ids, tile_offsets, ctx.meta),
            lambda part: [depth, trans, last, *cotangents, *sums[part]],
            parts,
            records.device,
            kern.bwd_shape.block_dim(is_cuda),
        )
        v_records, v_feats, v_bgs = sums[0]
        for other in sums[1:]:
            v_records += other[0]
            v_feats += other[1]
            v_bgs += other[2]
        v_records = v_records.reshape(num_cams, num_gauss, GRAD_RECORD)
        v_bg = v_bgs if ctx.has_background and ctx.needs_input_grad[5] else None
        return (
            v_records[..., MEAN_X : MEAN_Y + 1],
            v_records[..., CONIC_A : CONIC_C + 1],
            v_records[..., DEPTH],
            v_records[..., OPACITY].sum(0),
            v_feats,
            v_bg,
            None,
            None,
            None,
            None,
        )


def _validate(means, quats, scales, opacities, features, viewmats, ks, width, height, backgrounds, near, far):
    for name, t in dict(means=means, quats=quats, scales=scales, opacities=opacities, features=features).items():
        checks.tensor(name, t, checks.FLOATS)
    checks.tensor("viewmats", viewmats, checks.FLOATS)
    checks.tensor("Ks", ks, checks.FLOATS)
    if backgrounds is not None:
        checks.tensor("backgrounds", backgrounds, checks.FLOATS)
    others = dict(quats=quats, scales=scales, opacities=opacities, features=features, viewmats=viewmats, Ks=ks)
    checks.same_dtype("means", means, **others, backgrounds=backgrounds)
    checks.same_device("means", means, **others, backgrounds=backgrounds)
    shapes = checks.Shapes()
    shapes.check("means", means, ("N", 3))
    shapes.check("quats", quats, ("N", 4))
    shapes.check("scales", scales, ("N", 3))
    shapes.check("opacities", opacities, ("N",))
    shapes.check("features", features, ("N", "D"))
    if shapes["D"] < 1:
        raise ValueError(f"features: expected at least one channel, got shape {list(features.shape)}")
    shapes.check("viewmats", viewmats, ("C", 4, 4))
    shapes.check("Ks", ks, ("C", 3, 3))
    if backgrounds is not None:
        shapes.check("backgrounds", backgrounds, ("C", "D"))
    if shapes["C"] < 1:
        raise ValueError("viewmats: expected at least one camera, got shape [0, 4, 4]")
    for name, value in (("width", width), ("height", height)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{name}: expected a positive int, got {value!r}")
    if shapes["C"] * max(shapes["N"], height * width) >= 2**31:
        raise ValueError(
            f"viewmats: {shapes['C']} cameras × max(N={shapes['N']}, H×W={height * width}) exceed the int32 index range"
        )
    if not (0 < near < far):
        raise ValueError(f"near, far: expected 0 < near < far, got near={near!r}, far={far!r}")
    for name, t in (("viewmats", viewmats), ("Ks", ks)):
        if t.requires_grad:
            raise ValueError(f"{name}: gradients w.r.t. cameras are not supported; pass {name}.detach()")


def rasterize_gaussians(
    means: torch.Tensor,
    quats: torch.Tensor,
    scales: torch.Tensor,
    opacities: torch.Tensor,
    features: torch.Tensor,
    viewmats: torch.Tensor,
    Ks: torch.Tensor,
    width: int,
    height: int,
    backgrounds: torch.Tensor | None = None,
    near: float = 0.01,
    far: float = 1e4,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, dict]:
    """Render 3D Gaussians into C pinhole cameras (differentiable, float32 or float64, CPU or CUDA).

    Args:
        means: ``[N, 3]`` world-space centres (metres).
        quats: ``[N, 4]`` orientations, wxyz; any nonzero norm (normalised inside, differentiably).
        scales: ``[N, 3]`` standard deviations along the Gaussian's axes (linear, not log).
        opacities: ``[N]`` in [0, 1].
        features: ``[N, D]`` any D ≥ 1 channels composited per pixel (RGB, normals, part labels, …).
        viewmats: ``[C, 4, 4]`` world→camera transforms, OpenCV (x right, y down, z forward). No gradient.
        Ks: ``[C, 3, 3]`` pinhole intrinsics in pixels. No gradient.
        width, height: image size in pixels; pixel ``(i, j)`` has its centre at ``(i + 0.5, j + 0.5)``.
        backgrounds: ``[C, D]`` colour behind the Gaussians, or None for zeros.
        near, far: Gaussians whose camera z lies outside ``[near, far]`` are culled.

    All tensors share one dtype and device; the work runs there, on torch's current CUDA stream.

    Returns:
        ``render [C, H, W, D]`` = ``Σ wᵢ fᵢ + T · background`` with ``wᵢ = αᵢ Πⱼ<ᵢ (1 − αⱼ)`` front to back;
        ``alpha [C, H, W, 1]`` = ``1 − T`` (T the final transmittance);
        ``depth [C, H, W, 1]`` = ``Σ wᵢ zᵢ / max(alpha, 1e-10)``, the alpha-normalised expected camera z
        (0 where alpha is 0); its gradient flows through the weights, the Gaussians' depths and alpha;
        ``meta``: ``radii [C, N, 2] int32`` pixel half-widths of each Gaussian's box (x, y; 0 = culled),
        ``means2d [C, N, 2]`` projected centres (in the autograd graph), ``depths [C, N]`` camera z,
        ``conics [C, N, 3]`` inverse 2D covariances (a, b, c), ``num_intersections`` (int) tile–Gaussian pairs.

    Gradients flow to means, quats, scales, opacities, features and backgrounds. Sizing the tile
    intersection buffer reads one integer back from the device (a synchronisation); memory grows with
    the number of intersections, never with N × H × W. Constants and rules are in ``splat_project``
    and ``splat_raster`` (EWA with a guard band, +0.3 px² blur, opacity-aware boxes, 16×16 tiles,
    α ≤ 0.99, skip α < 1/255, stop before T would drop below 1e-4).
    """
    _validate(means, quats, scales, opacities, features, viewmats, Ks, width, height, backgrounds, near, far)
    means2d, conics, depths, radii, tile_counts, records = _Project.apply(
        means, quats, scales, opacities, viewmats, Ks, width, height, float(near), float(far)
    )
    isect: Intersections = intersect_tiles(means2d, radii, depths, tile_counts, width, height)
    render, alpha, depth = _Rasterize.apply(
        means2d, conics, depths, opacities, features, backgrounds, records, isect, width, height
    )
    meta = {
        "radii": radii,
        "means2d": means2d,
        "depths": depths,
        "conics": conics,
        "num_intersections": isect.count,
    }
    return render, alpha, depth, meta


__all__ = ["rasterize_gaussians"]

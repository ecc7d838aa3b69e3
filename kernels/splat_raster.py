"""Gaussian splatting, stage 3: tile-based front-to-back compositing and its hand-written backward.

Forward, per pixel, over its tile's Gaussians in depth order (the rules of 3DGS)::

    σ = ½(a dx² + c dy²) + b dx dy,   d = mean2d − pixel centre (pixel centres at +0.5)
    α = min(0.99, opacity · exp(−σ));  skip the Gaussian when σ < 0 or α < 1/255
    stop before a Gaussian when T · (1 − α) < 1e-4
    w = α T;  out += w · feature;  depth += w · z;  T ← T (1 − α)
    out += T_final · background

It stores the final transmittance ``T_final`` and the sorted-list index of the last contributor.

**Backward** (``rasterize_backward`` below): each pixel walks its list back to front from its last
contributor, rebuilding ``T_i = T_{i+1} / (1 − α_i)`` and the suffix sums ``S_i = Σ_{j>i} w_j f_j +
T_final · bg``, so that ``∂out/∂α_i = T_i f_i − S_i / (1 − α_i)``. The gradients of one Gaussian are
summed over the pixels of a block with a tile reduction (``wp.tile_sum``, a warp shuffle when the block
is one warp) and added to global memory once per block by one thread, not once per pixel; Gaussians
whose box misses the block, or that reach none of its pixels, cost no reduction or no global add.

Layout of the work, identical in both passes and on both devices: a launch block covers ``rows`` rows
of one 16×16 tile, for one camera and one chunk of ``K`` feature channels; the block's threads load
batches of the tile's Gaussians cooperatively into shared memory, then each thread composites its
pixels against the batch. On CUDA a block has one thread per pixel (forward: the whole tile, 256
threads; backward: 2 rows, one warp). Warp's CPU backend runs one thread per block, which then loops
over the block's pixels with the very same code, so the CPU tests exercise the CUDA code path.

Feature channels are composited ``K`` at a time (``K`` ∈ {4, 8}, the accumulators stay in registers);
wider features run as several chunks, each recomputing α.
"""

import functools
from dataclasses import dataclass

import warp as wp

from ._bridge import warp_scalar
from .splat_project import ALPHA_THRESHOLD, TILE_SIZE

#: Largest α one Gaussian may reach (3DGS; gsplat uses 0.999).
ALPHA_MAX = 0.99
#: Compositing stops before a Gaussian that would bring the transmittance below this (3DGS; gsplat: ≤).
TRANSMITTANCE_MIN = 1e-4
#: Record of one projected Gaussian in one camera: mean2d (2), conic (3), opacity, depth, radii (2), pad.
RECORD = 10
#: Gradient record: mean2d (2), conic (3), opacity, depth, and the number of pixels reached.
GRAD_RECORD = 8
#: Channel widths compiled; wider features are split into chunks of the widest.
CHANNEL_WIDTHS = (4, 8)


@dataclass(frozen=True)
class LaunchShape:
    """How one pass is cut into blocks: ``rows`` pixel rows of a tile per block, ``batch`` Gaussians per load."""

    rows: int
    batch: int

    def block_dim(self, is_cuda: bool) -> int:
        return TILE_SIZE * self.rows if is_cuda else 1


#: One thread per pixel on CUDA; batches as large as the block (gsplat's choice) in the forward pass.
FORWARD_CUDA = LaunchShape(rows=16, batch=256)
#: One warp per block on CUDA, so the per-Gaussian reduction is a warp shuffle.
BACKWARD_CUDA = LaunchShape(rows=2, batch=32)
#: On the CPU a thread reloads the batches for each of its pixels: small batches waste less.
FORWARD_CPU = LaunchShape(rows=16, batch=32)
BACKWARD_CPU = LaunchShape(rows=2, batch=32)


def channel_width(num_channels: int) -> int:
    """The compiled width ``K`` used for ``num_channels`` feature channels."""
    for k in CHANNEL_WIDTHS:
        if num_channels <= k:
            return k
    return CHANNEL_WIDTHS[-1]


@functools.cache
def _make_kernels(s: type, width: int, fwd: LaunchShape, bwd: LaunchShape):
    vec_k = wp.types.vector(width, s)
    record = wp.types.vector(RECORD, s)
    grad_record = wp.types.vector(GRAD_RECORD, s)
    zero = s(0.0)
    one = s(1.0)
    half = s(0.5)
    alpha_max = s(ALPHA_MAX)
    alpha_min = s(ALPHA_THRESHOLD)
    trans_min = s(TRANSMITTANCE_MIN)
    tile = TILE_SIZE
    f_rows, f_batch, f_pixels, f_bands = fwd.rows, fwd.batch, TILE_SIZE * fwd.rows, TILE_SIZE // fwd.rows
    b_rows, b_batch, b_pixels, b_bands = bwd.rows, bwd.batch, TILE_SIZE * bwd.rows, TILE_SIZE // bwd.rows

    @wp.func
    def sigma_at(r: record, dx: s, dy: s) -> s:
        return half * (r[2] * dx * dx + r[4] * dy * dy) + r[3] * dx * dy

    @wp.kernel(enable_backward=False, module="unique")
    def rasterize_forward(
        records: wp.array(dtype=record),  # [C·N]
        features: wp.array2d(dtype=vec_k),  # [N, chunks]
        backgrounds: wp.array2d(dtype=vec_k),  # [C, chunks]
        flat_ids: wp.array(dtype=wp.int32),  # [M] sorted intersections
        tile_offsets: wp.array(dtype=wp.int32),  # [C·T + 1]
        width: int,
        height: int,
        tiles_x: int,
        tiles_per_cam: int,
        out_features: wp.array2d(dtype=vec_k),  # [C·H·W, chunks] out
        out_depth: wp.array(dtype=s),  # [C·H·W] out, Σ w z
        out_trans: wp.array(dtype=s),  # [C·H·W] out, T_final
        out_last: wp.array(dtype=wp.int32),  # [C·H·W] out, index of the last contributor
    ):
        block, lane = wp.tid()
        threads = wp.block_dim()
        chunks = features.shape[1]
        num_gauss = features.shape[0]
        chunk = block % chunks
        band = (block // chunks) % f_bands
        ct = block // (chunks * f_bands)
        cam = ct // tiles_per_cam
        ty = (ct - cam * tiles_per_cam) // tiles_x
        tx = ct - cam * tiles_per_cam - ty * tiles_x
        start = tile_offsets[ct]
        end = tile_offsets[ct + 1]
        num_batches = (end - start + f_batch - 1) // f_batch
        bg = backgrounds[cam, chunk]
        for p in range(lane, f_pixels, threads):
            px = tx * tile + p % tile
            py = ty * tile + band * f_rows + p // tile
            inside = px < width and py < height
            pxf = s(px) + half
            pyf = s(py) + half
            trans = one
            acc = vec_k()
            depth = zero
            last = start - 1
            done = int(0)
            if not inside:
                done = 1
            for b in range(num_batches):
                base = start + b * f_batch
                ids = wp.tile_load(flat_ids, shape=(f_batch,), offset=(base,), storage="shared")
                batch = wp.tile_load_indexed(records, indices=ids, shape=(f_batch,), axis=0, storage="shared")
                if done == 0:
                    for j in range(wp.min(f_batch, end - base)):
                        r = batch[j]
                        dx = r[0] - pxf
                        dy = r[1] - pyf
                        sigma = sigma_at(r, dx, dy)
                        alpha = wp.min(alpha_max, r[5] * wp.exp(-sigma))
                        if sigma < zero or alpha < alpha_min:
                            continue
                        next_trans = trans * (one - alpha)
                        if next_trans < trans_min:
                            done = 1
                            break
                        w = alpha * trans
                        acc += w * features[ids[j] - cam * num_gauss, chunk]
                        depth += w * r[6]
                        last = base + j
                        trans = next_trans
                # every pixel of the block finished: stop loading (the vote is uniform over the block)
                if wp.tile_sum(wp.tile(done))[0] == threads:
                    break
            if inside:
                i = (cam * height + py) * width + px
                out_features[i, chunk] = acc + trans * bg
                if chunk == 0:
                    out_depth[i] = depth
                    out_trans[i] = trans
                    out_last[i] = wp.int32(last)

    @wp.kernel(enable_backward=False, module="unique")
    def rasterize_backward(
        records: wp.array(dtype=record),  # [C·N]
        features: wp.array2d(dtype=vec_k),  # [N, chunks]
        backgrounds: wp.array2d(dtype=vec_k),  # [C, chunks]
        flat_ids: wp.array(dtype=wp.int32),  # [M]
        tile_offsets: wp.array(dtype=wp.int32),  # [C·T + 1]
        width: int,
        height: int,
        tiles_x: int,
        tiles_per_cam: int,
        out_trans: wp.array(dtype=s),  # [C·H·W] T_final from the forward pass
        out_last: wp.array(dtype=wp.int32),  # [C·H·W] last contributor from the forward pass
        v_out: wp.array2d(dtype=vec_k),  # [C·H·W, chunks] cotangent of the features image
        v_alpha: wp.array(dtype=s),  # [C·H·W] cotangent of 1 − T_final
        v_depth: wp.array(dtype=s),  # [C·H·W] cotangent of Σ w z
        v_records: wp.array(dtype=grad_record),  # [C·N] out, accumulated
        v_features: wp.array(dtype=vec_k),  # [N·chunks] out, accumulated
    ):
        block, lane = wp.tid()
        threads = wp.block_dim()
        chunks = features.shape[1]
        num_gauss = features.shape[0]
        chunk = block % chunks
        band = (block // chunks) % b_bands
        ct = block // (chunks * b_bands)
        cam = ct // tiles_per_cam
        ty = (ct - cam * tiles_per_cam) // tiles_x
        tx = ct - cam * tiles_per_cam - ty * tiles_x
        start = tile_offsets[ct]
        bg = backgrounds[cam, chunk]
        # pixel centres of this block, for the uniform test that skips Gaussians missing all of them
        x_lo = s(tx * tile) + half
        x_hi = x_lo + s(tile - 1)
        y_lo = s(ty * tile + band * b_rows) + half
        y_hi = y_lo + s(b_rows - 1)
        for p in range(lane, b_pixels, threads):
            px = tx * tile + p % tile
            py = ty * tile + band * b_rows + p // tile
            inside = px < width and py < height
            pxf = s(px) + half
            pyf = s(py) + half
            trans_final = one
            last = start - 1
            v_c = vec_k()
            v_a = zero
            v_z = zero
            if inside:
                i = (cam * height + py) * width + px
                trans_final = out_trans[i]
                last = int(out_last[i])
                v_c = v_out[i, chunk]
                if chunk == 0:
                    v_a = v_alpha[i]
                    v_z = v_depth[i]
            top = wp.tile_max(wp.tile(last))[0]  # the block's furthest last contributor
            trans = trans_final
            suffix = trans_final * bg
            suffix_z = zero
            num_batches = (top - start + b_batch) // b_batch
            for bb in range(num_batches):
                base = start + (num_batches - 1 - bb) * b_batch
                ids = wp.tile_load(flat_ids, shape=(b_batch,), offset=(base,), storage="shared")
                batch = wp.tile_load_indexed(records, indices=ids, shape=(b_batch,), axis=0, storage="shared")
                count = wp.min(b_batch, top - base + 1)
                for jj in range(count):
                    j = count - 1 - jj
                    r = batch[j]
                    near_x = wp.clamp(r[0], x_lo, x_hi)
                    near_y = wp.clamp(r[1], y_lo, y_hi)
                    if wp.abs(r[0] - near_x) <= r[7] and wp.abs(r[1] - near_y) <= r[8]:
                        g_rec = grad_record()
                        g_feat = vec_k()
                        if inside and base + j <= last:
                            dx = r[0] - pxf
                            dy = r[1] - pyf
                            sigma = sigma_at(r, dx, dy)
                            vis = wp.exp(-sigma)
                            raw = r[5] * vis
                            alpha = wp.min(alpha_max, raw)
                            if sigma >= zero and alpha >= alpha_min:
                                ra = one / (one - alpha)
                                trans = trans * ra
                                w = alpha * trans
                                f = features[ids[j] - cam * num_gauss, chunk]
                                g_feat = w * v_c
                                v_al = wp.dot(v_c, trans * f - ra * suffix)
                                v_al += v_z * (trans * r[6] - ra * suffix_z) + v_a * trans_final * ra
                                suffix += w * f
                                suffix_z += w * r[6]
                                v_sig = zero
                                v_op = zero
                                if raw <= alpha_max:
                                    v_sig = -alpha * v_al
                                    v_op = vis * v_al
                                g_rec = grad_record(
                                    v_sig * (r[2] * dx + r[3] * dy),
                                    v_sig * (r[3] * dx + r[4] * dy),
                                    half * dx * dx * v_sig,
                                    dx * dy * v_sig,
                                    half * dy * dy * v_sig,
                                    v_op,
                                    w * v_z,
                                    one,  # counts the pixels this Gaussian reached
                                )
                        # Sum over the block's pixels, then one global add per Gaussian and block; skip
                        # Gaussians that reached no pixel here (the sum is broadcast, so this is uniform).
                        sum_rec = wp.tile_sum(wp.tile(g_rec, preserve_type=True))[0]
                        if sum_rec[GRAD_RECORD - 1] > zero:
                            sum_feat = wp.tile_sum(wp.tile(g_feat, preserve_type=True))[0]
                            if lane == 0:
                                gid = ids[j]
                                wp.atomic_add(v_records, gid, sum_rec)
                                wp.atomic_add(v_features, (gid - cam * num_gauss) * chunks + chunk, sum_feat)

    return {
        "vec_k": vec_k,
        "record": record,
        "grad_record": grad_record,
        "forward": rasterize_forward,
        "backward": rasterize_backward,
        "forward_bands": f_bands,
        "backward_bands": b_bands,
    }


def kernels(dtype, width: int, is_cuda: bool) -> dict:
    """The forward/backward rasterisation kernels for a torch dtype, channel width and device kind."""
    fwd, bwd = (FORWARD_CUDA, BACKWARD_CUDA) if is_cuda else (FORWARD_CPU, BACKWARD_CPU)
    return _make_kernels(warp_scalar(dtype), width, fwd, bwd) | {"fwd_shape": fwd, "bwd_shape": bwd}

"""Gaussian splatting, stage 3: tile-based front-to-back compositing and its hand-written backward.

Forward, per pixel, over its tile's Gaussians in depth order (the rules of 3DGS)::

    σ = ½(a dx² + c dy²) + b dx dy,   d = mean2d − pixel centre (pixel centres at +0.5)
    α = min(0.99, opacity · exp(−σ));  skip the Gaussian when σ < 0 or α < 1/255
    stop before a Gaussian when T · (1 − α) < 1e-4
    w = α T;  out += w · feature;  Z += w · z;  T ← T (1 − α)
    render = out + T · background,  alpha = 1 − T,  depth = Z / max(alpha, 1e-10)

It also stores ``T`` and the sorted-list index of the last contributor for the backward pass.

**Backward** (``rasterize_backward`` below): the cotangents of alpha and depth are first turned into
those of ``1 − T`` and ``Z`` (the chain rule of the division and of the clamp, which passes no
gradient below 1e-10). Then each pixel walks its list back to front from its last contributor,
rebuilding ``T_i = T_{i+1} / (1 − α_i)`` and the suffix sums ``S_i = Σ_{j>i} w_j f_j + T · bg``, so
that ``∂out/∂α_i = T_i f_i − S_i / (1 − α_i)``. The gradients of one Gaussian are summed over the
pixels of a block and added to global memory once per block, not once per pixel; Gaussians that
reach none of a block's pixels cost no global add. The background's gradient ``Σ T · v_render`` is
summed the same way, once per block.

A launch block covers ``rows`` rows of one 16×16 tile, for one camera and one chunk of ``K`` feature
channels. Both kernels have two loop orders over a block's (pixel, Gaussian) pairs, chosen per device
by :class:`LaunchShape`. The per-pair arithmetic (``sigma_at``, ``alpha_of``, ``pixel_grads``) is
shared, and each pixel sees the same Gaussians in the same order, so both orders give the same image
to the last bit and the same gradients up to the order of the per-block sums:

* **pixel-major** (CUDA): one thread per pixel. The block's threads load batches of the tile's
  Gaussians cooperatively into shared memory, then each thread composites its pixel against the
  batch. The backward block is one warp, so the per-Gaussian sum is a warp vote and butterfly
  shuffles (``LaunchShape.native_sums``; Warp's ``wp.tile_sum`` otherwise).
* **Gaussian-major** (CPU, where Warp runs one thread per block): the thread walks the tile's list
  once and visits only the pixels on each Gaussian's ellipse (``row_span``, ``column_span``),
  keeping the block's pixel state in block scratch (shared-storage tiles). An ellipse covers a few
  pixels of the tile's 256, so this skips most pairs before any arithmetic, and per-Gaussian work
  (its record, its features, the σ cut-off) is done once per block instead of once per pixel; rows
  whose pixels have all stopped (forward) or not yet started (backward) are skipped whole. The spans
  cover the projection's box rows and, in each row, every pixel with ``σ ≤ ln(255 · opacity) +
  SIGMA_MARGIN``, with half a pixel to spare; a pixel outside has α < 1/255 by a wide margin (one
  above that cut-off is skipped before the exponential for the same reason), so leaving such pixels
  out changes nothing.

Features are ``[N, D]`` with any D: channels are composited ``K`` at a time (``K`` ∈ {4, 8}, the
accumulators stay in registers), wider features as several chunks, each recomputing α.
"""

import functools
from dataclasses import dataclass
from typing import Any, NamedTuple

import warp as wp

from .bridge import warp_scalar
from .splat_project import (
    ALPHA_THRESHOLD,
    CONIC_A,
    CONIC_B,
    CONIC_C,
    DEPTH,
    MEAN_X,
    MEAN_Y,
    OPACITY,
    RADIUS_X,
    RADIUS_Y,
    RECORD,
    TILE_SIZE,
)

#: Largest α one Gaussian may reach (3DGS; gsplat uses 0.999).
ALPHA_MAX = 0.99
#: Compositing stops before a Gaussian that would bring the transmittance below this (3DGS; gsplat: ≤).
TRANSMITTANCE_MIN = 1e-4
#: The expected depth divides by ``max(alpha, DEPTH_ALPHA_MIN)``.
DEPTH_ALPHA_MIN = 1e-10
#: Gradient record: the record's first slots (mean2d, conic, opacity, depth: the same slot numbers),
#: then the number of pixels the Gaussian reached.
GRAD_COUNT = 7
GRAD_RECORD = 8
#: Channel widths compiled; wider features are split into chunks of the widest.
CHANNEL_WIDTHS = (4, 8)
#: σ above ``ln(opacity / (1/255))`` by this much gives α < e^-0.001 / 255: skipped without ``exp``
#: (rounding of σ, the logarithm and the exponential is below 1e-6 relative, far inside the margin).
SIGMA_MARGIN = 1e-3


@dataclass(frozen=True)
class LaunchShape:
    """How one pass is cut into blocks and walked.

    ``rows`` pixel rows of a tile per block. Pixel-major (``gaussian_major=False``): one thread per
    pixel on CUDA, Gaussians loaded ``batch`` at a time into shared memory. Gaussian-major: one thread
    per block walking the tile's list once (``batch`` is unused).
    """

    rows: int
    batch: int
    gaussian_major: bool = False
    #: Pixel-major on CUDA only: reduce with CUDA's warp intrinsics instead of Warp's block-wide tile
    #: reductions: the backward's per-Gaussian sums become a warp vote and butterfly shuffles with one
    #: global add per warp (``rows`` × 16 must be a multiple of 32), the forward's stop vote one
    #: ``__syncthreads_count``. ``wp.tile_sum`` pays two barriers and a shared-memory broadcast a call.
    native_sums: bool = False
    #: CUDA: compile with ``--use_fast_math`` (approximate float32 ``exp``, division and square root,
    #: denormals flushed; what gsplat's build uses). The CPU and float64 are unaffected.
    fast_math: bool = False

    def block_dim(self, is_cuda: bool) -> int:
        return TILE_SIZE * self.rows if is_cuda and not self.gaussian_major else 1


#: One thread per pixel on CUDA; batches as large as the block (gsplat's choice) in the forward pass.
#: Warp intrinsics and fast math in both passes (the backward rebuilds the forward's α, so both use
#: the same exponential): on an H100 at 1920×1080 with 100k Gaussians the backward takes 4.3 ms
#: instead of 5.4 (``bench_splat.py --plain`` times the exact-math, tile-sum kernels); the forward
#: does not change (1.6 ms).
FORWARD_CUDA = LaunchShape(rows=16, batch=256, native_sums=True, fast_math=True)
#: One warp per block on CUDA: the per-Gaussian reduction is a vote and warp shuffles.
BACKWARD_CUDA = LaunchShape(rows=2, batch=32, native_sums=True, fast_math=True)
#: On the CPU one thread walks each whole tile's list once per pass.
FORWARD_CPU = LaunchShape(rows=16, batch=0, gaussian_major=True)
BACKWARD_CPU = LaunchShape(rows=16, batch=0, gaussian_major=True)


_BLOCK_COUNT = """
#if defined(__CUDA_ARCH__)
return __syncthreads_count(flag);
#else
return flag;
#endif
"""

_LANE_ANY = """
#if defined(__CUDA_ARCH__)
return __any_sync(0xffffffff, flag);
#else
return flag;
#endif
"""


def _lane_sum_snippet(length: int) -> str:
    return f"""
#if defined(__CUDA_ARCH__)
for (int offset = 16; offset > 0; offset >>= 1)
    for (int i = 0; i < {length}; ++i)
        v.c[i] += __shfl_xor_sync(0xffffffff, v.c[i], offset);
#endif
return v;
"""


def channel_width(num_channels: int) -> int:
    """The compiled width ``K`` used for ``num_channels`` feature channels."""
    for k in CHANNEL_WIDTHS:
        if num_channels <= k:
            return k
    return CHANNEL_WIDTHS[-1]


# CUDA's warp vote and the block-wide count of nonzero flags (no shared memory, no barrier of
# Warp's); on the CPU a block is one thread, and these are that thread's own flag.
@wp.func_native(_LANE_ANY)
def lane_any(flag: int) -> int: ...


@wp.func_native(_BLOCK_COUNT)
def block_count(flag: int) -> int: ...


# The per-pair arithmetic shared by both loop orders and both passes, generic over the scalar type
# (records are vectors of RECORD scalars). Constants are written r.dtype(c) / type(x)(c): Warp
# emits them as literals of the instantiated type, the values the factories' s(c) gave.


@wp.func
def sigma_at(r: Any, dx: Any, dy: Any):
    """σ of the pixel at offset (dx, dy) from the Gaussian's mean."""
    return type(dx)(0.5) * (r[CONIC_A] * dx * dx + r[CONIC_C] * dy * dy) + r[CONIC_B] * dx * dy


@wp.func
def alpha_of(opacity: Any, sigma: Any):
    """α of a pair, or 0 where the rules skip it (an accepted α is at least 1/255)."""
    zero = type(sigma)(0.0)
    alpha = wp.min(type(sigma)(ALPHA_MAX), opacity * wp.exp(-sigma))
    if sigma < zero or alpha < type(sigma)(ALPHA_THRESHOLD):
        return zero
    return alpha


@wp.func
def sigma_cut(r: Any):
    """The σ beyond which a pixel's α is below 1/255 by SIGMA_MARGIN."""
    return wp.log(r[OPACITY] / r.dtype(ALPHA_THRESHOLD)) + r.dtype(SIGMA_MARGIN)


@wp.func
def row_span(r: Any, lo: int, hi: int):
    """Rows lo..hi whose pixel centres lie within the box's half-height plus half a pixel.

    Empty when first > last. Clamped as floats so that far-away boxes cannot overflow.
    """
    first = wp.max(wp.ceil(r[MEAN_Y] - r[RADIUS_Y] - r.dtype(1.0)), r.dtype(lo))
    last = wp.min(wp.floor(r[MEAN_Y] + r[RADIUS_Y]), r.dtype(hi))
    return wp.vec2i(int(first), int(last))


@wp.func
def chord(r: Any, cut: Any):
    """Per Gaussian: 2 a cut, det = a c − b², b / a, 1 / a (a, b, c the conic)."""
    inv_a = r.dtype(1.0) / r[CONIC_A]
    return wp.vector(
        r.dtype(2.0) * r[CONIC_A] * cut, r[CONIC_A] * r[CONIC_C] - r[CONIC_B] * r[CONIC_B], r[CONIC_B] * inv_a, inv_a
    )


@wp.func
def column_span(r: Any, e: Any, dy: Any, lo: int, hi: int):
    """Columns lo..hi of the row at offset dy whose pixel centres may have σ ≤ cut (``e = chord(r, cut)``).

    The chord mean_x + b dy / a ± sqrt(2 a cut − det dy²) / a of the ellipse, grown by half a pixel
    plus 1e-3 of the box's half-width (far beyond the rounding of the chord, whose error grows like
    sqrt(ulp) · half-width near the ellipse's top and bottom).
    """
    half = r.dtype(0.5)
    centre = r[MEAN_X] + e[2] * dy - half
    reach = wp.sqrt(wp.max(e[0] - e[1] * dy * dy, r.dtype(0.0))) * e[3] + half + r.dtype(1e-3) * r[RADIUS_X]
    first = wp.max(wp.ceil(centre - reach), r.dtype(lo))
    last = wp.min(wp.floor(centre + reach), r.dtype(hi))
    return wp.vec2i(int(first), int(last))


@wp.func
def output_cotangents(trans: Any, depth: Any, v_alpha: Any, v_depth: Any):
    """Cotangents of 1 − T and of Z = Σ w z, from those of alpha = 1 − T and depth = Z / max(alpha, ε)."""
    depth_alpha_min = type(trans)(DEPTH_ALPHA_MIN)
    alpha = type(trans)(1.0) - trans
    alpha_c = wp.max(alpha, depth_alpha_min)
    v_a = v_alpha
    if alpha >= depth_alpha_min:
        v_a = v_alpha - v_depth * (depth / alpha_c)
    return v_a, v_depth / alpha_c


@wp.func
def pixel_grads(
    r: Any,
    f: Any,
    dx: Any,
    dy: Any,
    vis: Any,
    alpha: Any,
    v_c: Any,
    v_a: Any,
    v_z: Any,
    trans_final: Any,
    trans: Any,
    suffix: Any,
    suffix_z: Any,
):
    """One pixel's step back over a Gaussian it composited (α = min(0.99, opacity · vis)).

    Returns the pixel's new (T, S, S_z), the Gaussian's gradient record and its feature gradient.
    """
    one = type(dx)(1.0)
    half = type(dx)(0.5)
    ra = one / (one - alpha)
    trans = trans * ra
    w = alpha * trans
    v_al = wp.dot(v_c, trans * f - ra * suffix)
    v_al += v_z * (trans * r[DEPTH] - ra * suffix_z) + v_a * trans_final * ra
    suffix += w * f
    suffix_z += w * r[DEPTH]
    v_sig = type(dx)(0.0)
    v_op = type(dx)(0.0)
    if r[OPACITY] * vis <= type(dx)(ALPHA_MAX):
        v_sig = -alpha * v_al
        v_op = vis * v_al
    g_rec = wp.vector(
        v_sig * (r[CONIC_A] * dx + r[CONIC_B] * dy),
        v_sig * (r[CONIC_B] * dx + r[CONIC_C] * dy),
        half * dx * dx * v_sig,
        dx * dy * v_sig,
        half * dy * dy * v_sig,
        v_op,
        w * v_z,
        one,  # counts the pixels this Gaussian reached (slot GRAD_COUNT)
    )
    return trans, suffix, suffix_z, g_rec, w * v_c


class _ChannelFuncs(NamedTuple):
    """The helpers of one scalar type and channel width K: a pixel's K channels and their sums."""

    vec_k: type
    load_k: wp.Function
    add_k: wp.Function
    lane_sum_k: wp.Function
    lane_sum_record: wp.Function
    store_pixel: wp.Function


@functools.cache
def _channel_funcs(s: type, k: int) -> _ChannelFuncs:
    # K is a compile-time constant: the channel loops unroll and vec_k is built from it; the native
    # sums' C++ snippets loop over a fixed length, so they are declared with concrete vector types.
    vec_k = wp.types.vector(k, s)
    grad_record = wp.types.vector(GRAD_RECORD, s)
    one = s(1.0)
    depth_alpha_min = s(DEPTH_ALPHA_MIN)

    # CUDA's butterfly sums over a warp: every lane ends with the warp's sum (a no-op on the CPU).
    @wp.func_native(_lane_sum_snippet(GRAD_RECORD))
    def lane_sum_record(v: grad_record) -> grad_record: ...

    @wp.func_native(_lane_sum_snippet(k))
    def lane_sum_k(v: vec_k) -> vec_k: ...

    @wp.func
    def load_k(a: wp.array2d[s], row: int, chunk: int) -> vec_k:
        # channels chunk·K … chunk·K + K − 1 of a row, zero past the last channel
        v = vec_k()
        for c in range(k):
            if chunk * k + c < a.shape[1]:
                v[c] = a[row, chunk * k + c]
        return v

    @wp.func
    def store_k(a: wp.array2d[s], row: int, chunk: int, v: vec_k):
        for c in range(k):
            if chunk * k + c < a.shape[1]:
                a[row, chunk * k + c] = v[c]

    @wp.func
    def add_k(a: wp.array2d[s], row: int, chunk: int, v: vec_k):
        for c in range(k):
            if chunk * k + c < a.shape[1]:
                wp.atomic_add(a, row, chunk * k + c, v[c])

    # Here because it stores K channels with store_k.
    @wp.func
    def store_pixel(
        out_render: wp.array2d[s],
        out_alpha: wp.array[s],
        out_depth: wp.array[s],
        out_trans: wp.array[s],
        out_last: wp.array[wp.int32],
        i: int,
        chunk: int,
        acc: vec_k,
        bg: vec_k,
        depth: s,
        trans: s,
        last: int,
    ):
        store_k(out_render, i, chunk, acc + trans * bg)
        if chunk == 0:
            alpha = one - trans
            out_alpha[i] = alpha
            out_depth[i] = depth / wp.max(alpha, depth_alpha_min)
            out_trans[i] = trans
            out_last[i] = wp.int32(last)

    return _ChannelFuncs(vec_k, load_k, add_k, lane_sum_k, lane_sum_record, store_pixel)


@functools.cache
def _forward_kernel(s: type, k: int, fwd: LaunchShape, replica: int) -> wp.Kernel:
    # The launch shape's loop order, rows and batch are compile-time constants of the kernel.
    ch = _channel_funcs(s, k)
    vec_k, load_k, store_pixel = ch.vec_k, ch.load_k, ch.store_pixel
    record = wp.types.vector(RECORD, s)
    zero = s(0.0)
    one = s(1.0)
    half = s(0.5)
    trans_min = s(TRANSMITTANCE_MIN)
    tile = TILE_SIZE
    f_rows, f_batch, f_pixels, f_bands = fwd.rows, fwd.batch, TILE_SIZE * fwd.rows, TILE_SIZE // fwd.rows
    f_native = fwd.native_sums

    @wp.kernel(
        enable_backward=False,
        module="unique",
        module_options={"fast_math": fwd.fast_math},
        name=f"rasterize_forward_part{replica}" if replica else None,
    )
    def rasterize_forward(
        records: wp.array[record],  # [C·N]
        features: wp.array2d[s],  # [N, D]
        backgrounds: wp.array2d[s],  # [C, D]
        flat_ids: wp.array[wp.int32],  # [M] sorted intersections
        tile_offsets: wp.array[wp.int32],  # [C·T + 1]
        width: int,
        height: int,
        tiles_x: int,
        tiles_per_cam: int,
        first_block: int,  # this launch runs blocks first_block, first_block + block_step, …
        block_step: int,
        out_render: wp.array2d[s],  # [C·H·W, D] out
        out_alpha: wp.array[s],  # [C·H·W] out, 1 − T
        out_depth: wp.array[s],  # [C·H·W] out, Σ w z / max(alpha, ε)
        out_trans: wp.array[s],  # [C·H·W] out, T
        out_last: wp.array[wp.int32],  # [C·H·W] out, index of the last contributor
    ):
        launched, lane = wp.tid()
        block = first_block + launched * block_step
        threads = wp.block_dim()
        chunks = (features.shape[1] + k - 1) // k
        num_gauss = features.shape[0]
        chunk = block % chunks
        band = (block // chunks) % f_bands
        ct = block // (chunks * f_bands)
        cam = ct // tiles_per_cam
        ty = (ct - cam * tiles_per_cam) // tiles_x
        tx = ct - cam * tiles_per_cam - ty * tiles_x
        start = tile_offsets[ct]
        end = tile_offsets[ct + 1]
        bg = load_k(backgrounds, cam, chunk)
        x0 = tx * tile
        y0 = ty * tile + band * f_rows
        if wp.static(fwd.gaussian_major):
            cols = wp.min(tile, width - x0)
            rows = wp.min(f_rows, height - y0)
            if end == start:  # no Gaussian: the background, without the scratch
                for q in range(rows * tile):
                    if q % tile < cols:
                        i = (cam * height + y0 + q // tile) * width + x0 + q % tile
                        store_pixel(
                            out_render, out_alpha, out_depth, out_trans, out_last,
                            i, chunk, vec_k(), bg, zero, one, start - 1,
                        )  # fmt: skip
            else:
                live = cols * rows  # pixels still compositing
                # block-local pixel q = (y − y0) · 16 + (x − x0)
                trans_t = wp.tile_ones(shape=(f_pixels,), dtype=s, storage="shared")
                acc_t = wp.tile_zeros(shape=(f_pixels,), dtype=vec_k, storage="shared")
                depth_t = wp.tile_zeros(shape=(f_pixels,), dtype=s, storage="shared")
                last_t = wp.tile_full(shape=(f_pixels,), value=start - 1, dtype=int, storage="shared")
                done_t = wp.tile_zeros(shape=(f_pixels,), dtype=int, storage="shared")
                row_live = wp.tile_full(shape=(f_rows,), value=cols, dtype=int, storage="shared")
                for j in range(start, end):
                    if live <= 0:
                        break
                    gid = flat_ids[j]
                    r = records[gid]
                    ys = row_span(r, y0, y0 + rows - 1)
                    while ys[0] <= ys[1] and row_live[ys[0] - y0] == 0:
                        ys[0] += 1
                    while ys[0] <= ys[1] and row_live[ys[1] - y0] == 0:
                        ys[1] -= 1
                    if ys[0] > ys[1]:
                        continue
                    f = load_k(features, gid - cam * num_gauss, chunk)
                    cut = sigma_cut(r)
                    e = chord(r, cut)
                    for py in range(ys[0], ys[1] + 1):
                        if row_live[py - y0] == 0:
                            continue
                        dy = r[MEAN_Y] - (s(py) + half)
                        xs = column_span(r, e, dy, x0, x0 + cols - 1)
                        for px in range(xs[0], xs[1] + 1):
                            q = (py - y0) * tile + px - x0
                            if done_t[q] != 0:
                                continue
                            dx = r[MEAN_X] - (s(px) + half)
                            sigma = sigma_at(r, dx, dy)
                            if sigma > cut:
                                continue
                            alpha = alpha_of(r[OPACITY], sigma)
                            if alpha == zero:
                                continue
                            trans = trans_t[q]
                            next_trans = trans * (one - alpha)
                            if next_trans < trans_min:
                                done_t[q] = 1
                                row_live[py - y0] = row_live[py - y0] - 1
                                live -= 1
                                continue
                            w = alpha * trans
                            acc_t[q] = acc_t[q] + w * f
                            depth_t[q] = depth_t[q] + w * r[DEPTH]
                            last_t[q] = j
                            trans_t[q] = next_trans
                for q in range(rows * tile):
                    if q % tile < cols:
                        i = (cam * height + y0 + q // tile) * width + x0 + q % tile
                        store_pixel(
                            out_render, out_alpha, out_depth, out_trans, out_last,
                            i, chunk, acc_t[q], bg, depth_t[q], trans_t[q], last_t[q],
                        )  # fmt: skip
        else:
            num_batches = (end - start + f_batch - 1) // f_batch
            for p in range(lane, f_pixels, threads):
                px = x0 + p % tile
                py = y0 + p // tile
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
                            alpha = alpha_of(r[OPACITY], sigma_at(r, r[MEAN_X] - pxf, r[MEAN_Y] - pyf))
                            if alpha == zero:
                                continue
                            next_trans = trans * (one - alpha)
                            if next_trans < trans_min:
                                done = 1
                                break
                            w = alpha * trans
                            acc += w * load_k(features, ids[j] - cam * num_gauss, chunk)
                            depth += w * r[DEPTH]
                            last = base + j
                            trans = next_trans
                    # every pixel of the block finished: stop loading (the vote is uniform over the block)
                    if wp.static(f_native):
                        if block_count(done) == threads:
                            break
                    else:
                        if wp.tile_sum(wp.tile(done))[0] == threads:
                            break
                if inside:
                    i = (cam * height + py) * width + px
                    store_pixel(
                        out_render, out_alpha, out_depth, out_trans, out_last, i, chunk, acc, bg, depth, trans, last
                    )

    return rasterize_forward


@functools.cache
def _backward_kernel(s: type, k: int, bwd: LaunchShape, replica: int) -> wp.Kernel:
    # The launch shape's loop order, rows and batch are compile-time constants of the kernel.
    ch = _channel_funcs(s, k)
    vec_k, load_k, add_k = ch.vec_k, ch.load_k, ch.add_k
    lane_sum_k, lane_sum_record = ch.lane_sum_k, ch.lane_sum_record
    record = wp.types.vector(RECORD, s)
    grad_record = wp.types.vector(GRAD_RECORD, s)
    zero = s(0.0)
    one = s(1.0)
    half = s(0.5)
    alpha_max = s(ALPHA_MAX)
    alpha_min = s(ALPHA_THRESHOLD)
    tile = TILE_SIZE
    b_rows, b_batch, b_pixels, b_bands = bwd.rows, bwd.batch, TILE_SIZE * bwd.rows, TILE_SIZE // bwd.rows
    b_native = bwd.native_sums

    @wp.kernel(
        enable_backward=False,
        module="unique",
        module_options={"fast_math": bwd.fast_math},
        name=f"rasterize_backward_part{replica}" if replica else None,
    )
    def rasterize_backward(
        records: wp.array[record],  # [C·N]
        features: wp.array2d[s],  # [N, D]
        backgrounds: wp.array2d[s],  # [C, D]
        flat_ids: wp.array[wp.int32],  # [M]
        tile_offsets: wp.array[wp.int32],  # [C·T + 1]
        width: int,
        height: int,
        tiles_x: int,
        tiles_per_cam: int,
        first_block: int,  # this launch runs blocks first_block, first_block + block_step, …
        block_step: int,
        out_depth: wp.array[s],  # [C·H·W] depth from the forward pass
        out_trans: wp.array[s],  # [C·H·W] T from the forward pass
        out_last: wp.array[wp.int32],  # [C·H·W] last contributor from the forward pass
        v_render: wp.array2d[s],  # [C·H·W, D] cotangent of the render
        v_alpha: wp.array[s],  # [C·H·W] cotangent of alpha
        v_depth: wp.array[s],  # [C·H·W] cotangent of depth
        v_records: wp.array[grad_record],  # [C·N] out, accumulated
        v_features: wp.array2d[s],  # [N, D] out, accumulated
        v_backgrounds: wp.array2d[s],  # [C, D] out, accumulated
    ):
        launched, lane = wp.tid()
        block = first_block + launched * block_step
        threads = wp.block_dim()
        chunks = (features.shape[1] + k - 1) // k
        num_gauss = features.shape[0]
        chunk = block % chunks
        band = (block // chunks) % b_bands
        ct = block // (chunks * b_bands)
        cam = ct // tiles_per_cam
        ty = (ct - cam * tiles_per_cam) // tiles_x
        tx = ct - cam * tiles_per_cam - ty * tiles_x
        start = tile_offsets[ct]
        bg = load_k(backgrounds, cam, chunk)
        x0 = tx * tile
        y0 = ty * tile + band * b_rows
        if wp.static(bwd.gaussian_major):
            cols = wp.min(tile, width - x0)
            rows = wp.min(b_rows, height - y0)
            # Block scratch, set for the pixels with a contributor (the only ones read): T, S, S_z as
            # they walk back; T_final, v_render, v_a, v_z; and, for every pixel, the last contributor.
            trans_t = wp.tile_empty(shape=(b_pixels,), dtype=s, storage="shared")
            suffix_t = wp.tile_empty(shape=(b_pixels,), dtype=vec_k, storage="shared")
            suffix_z_t = wp.tile_empty(shape=(b_pixels,), dtype=s, storage="shared")
            final_t = wp.tile_empty(shape=(b_pixels,), dtype=s, storage="shared")
            v_c_t = wp.tile_empty(shape=(b_pixels,), dtype=vec_k, storage="shared")
            v_a_t = wp.tile_empty(shape=(b_pixels,), dtype=s, storage="shared")
            v_z_t = wp.tile_empty(shape=(b_pixels,), dtype=s, storage="shared")
            last_t = wp.tile_empty(shape=(b_pixels,), dtype=int, storage="shared")
            row_top = wp.tile_full(shape=(b_rows,), value=start - 1, dtype=int, storage="shared")
            top = start - 1  # the block's furthest last contributor
            sum_bg = vec_k()
            for q in range(rows * tile):
                if q % tile < cols:
                    i = (cam * height + y0 + q // tile) * width + x0 + q % tile
                    trans_final = out_trans[i]
                    v_c = load_k(v_render, i, chunk)
                    sum_bg += trans_final * v_c
                    last = int(out_last[i])
                    last_t[q] = last
                    if last >= start:
                        trans_t[q] = trans_final
                        final_t[q] = trans_final
                        suffix_t[q] = trans_final * bg
                        suffix_z_t[q] = zero
                        v_c_t[q] = v_c
                        v_a = zero
                        v_z = zero
                        if chunk == 0:
                            v_a, v_z = output_cotangents(trans_final, out_depth[i], v_alpha[i], v_depth[i])
                        v_a_t[q] = v_a
                        v_z_t[q] = v_z
                        row_top[q // tile] = wp.max(row_top[q // tile], last)
                        top = wp.max(top, last)
            add_k(v_backgrounds, cam, chunk, sum_bg)
            for jj in range(top - start + 1):
                j = top - jj
                gid = flat_ids[j]
                r = records[gid]
                ys = row_span(r, y0, y0 + rows - 1)
                while ys[0] <= ys[1] and j > row_top[ys[0] - y0]:
                    ys[0] += 1
                while ys[0] <= ys[1] and j > row_top[ys[1] - y0]:
                    ys[1] -= 1
                if ys[0] > ys[1]:
                    continue
                row = gid - cam * num_gauss
                f = load_k(features, row, chunk)
                cut = sigma_cut(r)
                e = chord(r, cut)
                sum_rec = grad_record()
                sum_feat = vec_k()
                for py in range(ys[0], ys[1] + 1):
                    if j > row_top[py - y0]:
                        continue
                    dy = r[MEAN_Y] - (s(py) + half)
                    xs = column_span(r, e, dy, x0, x0 + cols - 1)
                    for px in range(xs[0], xs[1] + 1):
                        q = (py - y0) * tile + px - x0
                        if j > last_t[q]:
                            continue
                        dx = r[MEAN_X] - (s(px) + half)
                        sigma = sigma_at(r, dx, dy)
                        if sigma > cut:
                            continue
                        vis = wp.exp(-sigma)
                        alpha = wp.min(alpha_max, r[OPACITY] * vis)
                        if sigma < zero or alpha < alpha_min:
                            continue
                        trans, suffix, suffix_z, g_rec, g_feat = pixel_grads(
                            r, f, dx, dy, vis, alpha, v_c_t[q], v_a_t[q], v_z_t[q],
                            final_t[q], trans_t[q], suffix_t[q], suffix_z_t[q],
                        )  # fmt: skip
                        trans_t[q] = trans
                        suffix_t[q] = suffix
                        suffix_z_t[q] = suffix_z
                        sum_rec += g_rec
                        sum_feat += g_feat
                if sum_rec[GRAD_COUNT] > zero:
                    wp.atomic_add(v_records, gid, sum_rec)
                    add_k(v_features, row, chunk, sum_feat)
        else:
            # pixel centres of this block, for the uniform test that skips Gaussians missing all of them
            x_lo = s(x0) + half
            x_hi = x_lo + s(tile - 1)
            y_lo = s(y0) + half
            y_hi = y_lo + s(b_rows - 1)
            for p in range(lane, b_pixels, threads):
                px = x0 + p % tile
                py = y0 + p // tile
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
                    v_c = load_k(v_render, i, chunk)
                    if chunk == 0:
                        v_a, v_z = output_cotangents(trans_final, out_depth[i], v_alpha[i], v_depth[i])
                sum_bg = wp.tile_sum(wp.tile(trans_final * v_c, preserve_type=True))[0]
                if lane == 0:
                    add_k(v_backgrounds, cam, chunk, sum_bg)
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
                        near_x = wp.clamp(r[MEAN_X], x_lo, x_hi)
                        near_y = wp.clamp(r[MEAN_Y], y_lo, y_hi)
                        if wp.abs(r[MEAN_X] - near_x) <= r[RADIUS_X] and wp.abs(r[MEAN_Y] - near_y) <= r[RADIUS_Y]:
                            g_rec = grad_record()
                            g_feat = vec_k()
                            row = ids[j] - cam * num_gauss
                            hit = int(0)
                            if inside and base + j <= last:
                                dx = r[MEAN_X] - pxf
                                dy = r[MEAN_Y] - pyf
                                sigma = sigma_at(r, dx, dy)
                                vis = wp.exp(-sigma)
                                alpha = wp.min(alpha_max, r[OPACITY] * vis)
                                if sigma >= zero and alpha >= alpha_min:
                                    hit = 1
                                    trans, suffix, suffix_z, g_rec, g_feat = pixel_grads(
                                        r, load_k(features, row, chunk), dx, dy, vis, alpha, v_c, v_a, v_z,
                                        trans_final, trans, suffix, suffix_z,
                                    )  # fmt: skip
                            if wp.static(b_native):
                                # Sum over each warp's pixels, one global add per Gaussian and warp;
                                # Gaussians that reached none of them cost one vote (uniform over the warp).
                                if lane_any(hit) != 0:
                                    sum_rec = lane_sum_record(g_rec)
                                    sum_feat = lane_sum_k(g_feat)
                                    if lane % 32 == 0:
                                        wp.atomic_add(v_records, ids[j], sum_rec)
                                        add_k(v_features, row, chunk, sum_feat)
                            else:
                                # Sum over the block's pixels, then one global add per Gaussian and block;
                                # skip Gaussians that reached no pixel here (the sum is broadcast: uniform).
                                sum_rec = wp.tile_sum(wp.tile(g_rec, preserve_type=True))[0]
                                if sum_rec[GRAD_COUNT] > zero:
                                    sum_feat = wp.tile_sum(wp.tile(g_feat, preserve_type=True))[0]
                                    if lane == 0:
                                        wp.atomic_add(v_records, ids[j], sum_rec)
                                        add_k(v_features, row, chunk, sum_feat)

    return rasterize_backward


class RasterKernels(NamedTuple):
    """The compositing kernels of one scalar type, channel width and pair of launch shapes."""

    record: type
    grad_record: type
    forward: wp.Kernel
    backward: wp.Kernel
    #: Blocks per tile and channel chunk: the tile's rows split into bands of ``rows`` rows.
    forward_bands: int
    backward_bands: int
    fwd_shape: LaunchShape
    bwd_shape: LaunchShape


@functools.cache
def _make_kernels(s: type, k: int, fwd: LaunchShape, bwd: LaunchShape, replica: int) -> RasterKernels:
    return RasterKernels(
        record=wp.types.vector(RECORD, s),
        grad_record=wp.types.vector(GRAD_RECORD, s),
        forward=_forward_kernel(s, k, fwd, replica),
        backward=_backward_kernel(s, k, bwd, replica),
        forward_bands=TILE_SIZE // fwd.rows,
        backward_bands=TILE_SIZE // bwd.rows,
        fwd_shape=fwd,
        bwd_shape=bwd,
    )


def kernels(dtype, k: int, is_cuda: bool, replica: int = 0) -> RasterKernels:
    """The forward/backward rasterisation kernels for a torch dtype, channel width and device kind.

    ``replica`` > 0: the same kernels compiled again as Warp modules of their own, for the parts of
    a CPU pass that run at once (see ``bridge.launch_split``); the CUDA path uses replica 0 only."""
    fwd, bwd = (FORWARD_CUDA, BACKWARD_CUDA) if is_cuda else (FORWARD_CPU, BACKWARD_CPU)
    for name, shape in (("forward", fwd), ("backward", bwd)):
        if shape.native_sums and shape.gaussian_major:
            raise ValueError(f"the {name} launch shape {shape}: native_sums needs the pixel-major order")
    if bwd.native_sums and bwd.block_dim(True) % 32:
        raise ValueError(f"the backward's native warp sums need rows × 16 to be a multiple of 32, got {bwd}")
    return _make_kernels(warp_scalar(dtype), k, fwd, bwd, replica)

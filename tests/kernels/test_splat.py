"""rasterize_gaussians against its dense float64 torch reference and finite differences; edge cases; bad inputs."""

from __future__ import annotations

import pytest
import torch

from monocloth_warp.kernels import rasterize_gaussians, splat_raster
from monocloth_warp.kernels import reference as ref
from monocloth_warp.kernels.reference.splat import random_scene
from monocloth_warp.kernels.splat_raster import BACKWARD_CPU as BACKWARD_CPU_DEFAULT
from monocloth_warp.kernels.splat_raster import LaunchShape

GRAD_INPUTS = ("means", "quats", "scales", "opacities", "features", "backgrounds")


def run(op, scene: dict, dtype: torch.dtype, device, cotangents=None):
    """Render ``scene`` with ``op``; with cotangents, also return the gradients of the GRAD_INPUTS."""
    args = {k: (v.to(dtype=dtype, device=device) if isinstance(v, torch.Tensor) else v) for k, v in scene.items()}
    leaves = {}
    if cotangents is not None:
        for name in GRAD_INPUTS:
            if args.get(name) is not None:
                leaves[name] = args[name] = args[name].detach().requires_grad_()
    render, alpha, depth, meta = op(**args)
    outs = (render, alpha, depth)
    grads = {}
    if cotangents is not None:
        loss = sum((o * c.to(dtype=dtype, device=device)).sum() for o, c in zip(outs, cotangents, strict=True))
        loss.backward()
        grads = {k: v.grad.double().cpu() for k, v in leaves.items()}
    return [o.detach().double().cpu() for o in outs], meta, grads


def random_cotangents(scene: dict, seed: int = 7):
    gen = torch.Generator().manual_seed(seed)
    c, h, w = scene["viewmats"].shape[0], scene["height"], scene["width"]
    d = scene["features"].shape[1]
    return [
        torch.randn(shape, generator=gen, dtype=torch.float64) for shape in ((c, h, w, d), (c, h, w, 1), (c, h, w, 1))
    ]


def assert_close_outputs(got, want, atol):
    for name, g, w in zip(("render", "alpha", "depth"), got, want, strict=True):
        torch.testing.assert_close(g, w, atol=atol, rtol=0, msg=lambda m, name=name: f"{name}: {m}")


def assert_close_grads(got: dict, want: dict, rtol: float):
    assert got.keys() == want.keys()
    for name in want:
        scale = want[name].abs().max().clamp_min(1e-12)
        err = (got[name] - want[name]).abs().max() / scale
        assert err <= rtol, f"grad {name}: max error {float(err):.3g} relative to max |grad| {float(scale):.3g}"


@pytest.mark.parametrize(
    ("num", "cams", "width", "height", "channels"),
    [(60, 1, 32, 32, 3), (80, 3, 37, 23, 3), (50, 2, 20, 41, 1), (40, 1, 24, 17, 32)],
    ids=["square", "3cams-odd-size", "tall-D1", "D32"],
)
def test_matches_reference_float64(device, num, cams, width, height, channels):
    scene = random_scene(num, cams, width, height, channels, seed=num, scale=2.0)
    cot = random_cotangents(scene)
    got, meta, g_got = run(rasterize_gaussians, scene, torch.float64, device, cot)
    want, meta_ref, g_want = run(ref.rasterize_gaussians, scene, torch.float64, "cpu", cot)
    assert meta["num_intersections"] > 0
    assert meta["num_intersections"] == meta_ref["num_intersections"]
    torch.testing.assert_close(meta["radii"].cpu(), meta_ref["radii"])
    torch.testing.assert_close(meta["means2d"].detach().cpu(), meta_ref["means2d"].detach(), atol=1e-9, rtol=0)
    assert_close_outputs(got, want, atol=1e-10)
    assert_close_grads(g_got, g_want, rtol=1e-9)


@pytest.mark.parametrize(
    "variant",
    [{"fast_math": False}, {"fast_math": True, "native_sums": False}, {"fast_math": True, "native_sums": True}],
    ids=["exact-math", "fast-math", "fast-math-native-sums"],
)
def test_float32_matches_float64_reference(monkeypatch, device, variant):
    # fast math approximates exp and division: still within float32 limits
    from dataclasses import replace

    if variant["fast_math"] and device.type != "cuda":
        pytest.skip("fast math is a CUDA compile option (the CPU build ignores it)")
    for name in ("FORWARD_CUDA", "BACKWARD_CUDA"):
        monkeypatch.setattr(splat_raster, name, replace(getattr(splat_raster, name), **variant))
    scene = random_scene(120, 2, 40, 28, 3, seed=3, scale=2.0)
    cot = random_cotangents(scene)
    got, _, g_got = run(rasterize_gaussians, scene, torch.float32, device, cot)
    want, _, g_want = run(ref.rasterize_gaussians, scene, torch.float64, "cpu", cot)
    assert_close_outputs(got, want, atol=2e-4)
    assert_close_grads(g_got, g_want, rtol=2e-3)


def test_gradcheck_float64(device):
    # Three soft, semi-transparent Gaussians: no α crosses 1/255 or 0.99 within the finite-difference
    # step and the transmittance never reaches its cut-off, so the image is smooth in every input.
    scene = random_scene(3, 2, 12, 10, 2, seed=11, scale=6.0)
    scene["opacities"] = torch.tensor([0.5, 0.6, 0.7], dtype=torch.float64)
    names = list(GRAD_INPUTS)
    fixed = {k: v for k, v in scene.items() if k not in names}
    inputs = tuple(scene[k].to(device).requires_grad_() for k in names)

    def f(*xs):
        render, alpha, depth, _ = rasterize_gaussians(
            **dict(zip(names, xs, strict=True)),
            **{k: v.to(device) if torch.is_tensor(v) else v for k, v in fixed.items()},
        )
        return render, alpha, depth

    # On CUDA the backward pass reduces each warp's gradients and then adds them with global atomics,
    # whose order varies between runs: two backward passes agree to rounding, not bit for bit.
    nondet_tol = 1e-12 if device.type == "cuda" else 0.0
    assert torch.autograd.gradcheck(f, inputs, eps=1e-6, atol=1e-5, rtol=1e-4, fast_mode=True, nondet_tol=nondet_tol)


def test_unnormalised_quaternions_render_the_same(device):
    scene = random_scene(30, 1, 24, 24, seed=5, scale=2.0)
    a, _, _ = run(rasterize_gaussians, scene, torch.float64, device)
    scene["quats"] = scene["quats"] * torch.linspace(0.2, 5.0, 30, dtype=torch.float64)[:, None]
    b, _, _ = run(rasterize_gaussians, scene, torch.float64, device)
    assert_close_outputs(b, a, atol=1e-12)


def test_means2d_is_a_graph_node(device):
    scene = random_scene(20, 2, 24, 20, seed=2, scale=2.0)
    args = {k: (v.to(device) if torch.is_tensor(v) else v) for k, v in scene.items()}
    args["means"].requires_grad_()
    render, _, _, meta = rasterize_gaussians(**args)
    meta["means2d"].retain_grad()
    render.sum().backward()
    grad = meta["means2d"].grad
    assert grad.shape == (2, 20, 2)
    visible = (meta["radii"] > 0).any(-1)
    assert grad[visible].abs().sum() > 0
    assert grad[~visible].abs().sum() == 0


# --- degenerate scenes ---
def assert_background_only(scene, device):
    cot = random_cotangents(scene)
    (render, alpha, depth), meta, grads = run(rasterize_gaussians, scene, torch.float64, device, cot)
    c, h, w = render.shape[:3]
    assert meta["num_intersections"] == 0
    torch.testing.assert_close(render, scene["backgrounds"][:, None, None, :].expand(c, h, w, -1))
    assert alpha.abs().max() == 0 and depth.abs().max() == 0
    for name, g in grads.items():
        if name == "backgrounds":
            torch.testing.assert_close(g, cot[0].sum((1, 2)))
        else:
            assert not g.any(), name


def test_no_gaussians(device):
    assert_background_only(random_scene(0, 2, 20, 12), device)


def test_all_behind_the_camera(device):
    scene = random_scene(30, 1, 20, 12)
    scene["means"] = scene["means"] * 0.1 + torch.tensor([0.0, 0.0, 8.0], dtype=torch.float64)  # behind the eye
    assert_background_only(scene, device)


def test_all_outside_the_image(device):
    scene = random_scene(30, 1, 20, 12)
    # in front of the camera (z = 5) but far to its right, beyond the guard band and every box
    in_camera = scene["means"] * 0.1 + torch.tensor([30.0, 0.0, 5.0], dtype=torch.float64)
    view = scene["viewmats"][0]
    scene["means"] = (in_camera - view[:3, 3]) @ view[:3, :3]
    assert_background_only(scene, device)


def test_beyond_far_plane(device):
    scene = random_scene(30, 1, 20, 12)
    scene["far"] = 1.0
    assert_background_only(scene, device)


def compare(scene, device, atol=1e-10, rtol=1e-9):
    cot = random_cotangents(scene)
    got, meta, g_got = run(rasterize_gaussians, scene, torch.float64, device, cot)
    want, _, g_want = run(ref.rasterize_gaussians, scene, torch.float64, "cpu", cot)
    assert_close_outputs(got, want, atol=atol)
    assert_close_grads(g_got, g_want, rtol=rtol)
    return got, meta, g_got


def test_one_gaussian_covering_the_image(device):
    scene = random_scene(1, 1, 45, 35, seed=4)
    scene["means"] = torch.tensor([[0.0, 0.0, 0.0]], dtype=torch.float64)
    scene["scales"] = torch.tensor([[3.0, 2.5, 2.0]], dtype=torch.float64)
    scene["opacities"] = torch.tensor([0.9], dtype=torch.float64)
    (_, alpha, depth), meta, _ = compare(scene, device)
    tiles = 3 * 3
    assert meta["num_intersections"] == tiles
    assert alpha.min() > 0.4
    # one Gaussian: the expected depth is its own camera z everywhere it shows
    torch.testing.assert_close(depth, torch.full_like(depth, float(meta["depths"][0, 0].detach())))


def test_near_zero_scales(device):
    scene = random_scene(25, 2, 24, 18, seed=6)
    scene["scales"] = torch.full_like(scene["scales"], 1e-9)
    (_, alpha, _), _, grads = compare(scene, device)
    assert alpha.max() > 0  # the 0.3 px² filter keeps points visible
    assert all(torch.isfinite(g).all() for g in grads.values())


def test_opaque_gaussians_hit_the_cut_offs(device):
    # Dense opaque scene: α clamps at 0.99 and pixels terminate early; still identical to the reference.
    scene = random_scene(150, 1, 32, 24, seed=8, scale=3.0)
    scene["opacities"] = torch.full_like(scene["opacities"], 1.0)
    (_, alpha, _), _, _ = compare(scene, device)
    assert alpha.max() > 1 - 1e-3


def test_without_background(device):
    scene = random_scene(40, 2, 20, 20, seed=9, scale=2.0)
    scene["backgrounds"] = None
    compare(scene, device)


def good_args():
    return random_scene(4, 2, 8, 8)


@pytest.mark.parametrize(
    ("change", "error", "message"),
    [
        (dict(means=torch.zeros(4, 2, dtype=torch.float64)), ValueError, "means: expected shape"),
        (dict(quats=torch.zeros(3, 4, dtype=torch.float64)), ValueError, "quats: expected shape"),
        (dict(scales=torch.zeros(4, 3, dtype=torch.float32)), TypeError, "scales: expected dtype float64"),
        (dict(opacities=torch.zeros(4, 1, dtype=torch.float64)), ValueError, "opacities: expected a 1-D tensor"),
        (dict(features=torch.zeros(4, 0, dtype=torch.float64)), ValueError, "features: expected at least one"),
        (dict(features=[[0.0]] * 4), TypeError, "features: expected a torch.Tensor"),
        (dict(viewmats=torch.zeros(2, 3, 4, dtype=torch.float64)), ValueError, "viewmats: expected shape"),
        (dict(Ks=torch.zeros(3, 3, 3, dtype=torch.float64)), ValueError, "Ks: expected shape"),
        (dict(backgrounds=torch.zeros(2, 4, dtype=torch.float64)), ValueError, "backgrounds: expected shape"),
        (dict(means=torch.zeros(4, 3, dtype=torch.int64)), TypeError, "means: expected dtype"),
        (dict(width=0), ValueError, "width: expected a positive int"),
        (dict(height=12.5), ValueError, "height: expected a positive int"),
        (dict(near=2.0, far=1.0), ValueError, "near, far"),
    ],
)
def test_bad_inputs(change, error, message):
    args = good_args() | change
    with pytest.raises(error, match=message):
        rasterize_gaussians(**args)


def test_camera_gradients_are_refused():
    args = good_args()
    args["viewmats"].requires_grad_()
    with pytest.raises(ValueError, match=r"viewmats: gradients w\.r\.t\. cameras are not supported"):
        rasterize_gaussians(**args)


@pytest.mark.parametrize(
    ("forward", "backward"),
    [(splat_raster.FORWARD_CUDA, splat_raster.BACKWARD_CUDA), (LaunchShape(4, 8), LaunchShape(8, 16))],
    ids=["cuda-shapes", "small-batches"],
)
def test_launch_shapes_do_not_change_the_result(monkeypatch, forward, backward):
    # The CPU runs the CUDA code path one thread per block; here with the CUDA launch shapes (and with
    # small batches and several bands per tile), on a scene whose tiles hold hundreds of Gaussians.
    scene = random_scene(2000, 1, 40, 20, seed=12, scale=3.0)
    monkeypatch.setattr(splat_raster, "FORWARD_CPU", forward)
    monkeypatch.setattr(splat_raster, "BACKWARD_CPU", backward)
    _, meta, _ = compare(scene, "cpu")
    assert meta["num_intersections"] / (3 * 2) > 1.5 * forward.batch  # several batches per tile


NATIVE = (LaunchShape(16, 256, native_sums=True), LaunchShape(2, 32, native_sums=True))
TILE_SUMS = (LaunchShape(16, 256), LaunchShape(2, 32))


@pytest.mark.parametrize(
    "backward",
    [NATIVE[1], LaunchShape(4, 64, native_sums=True), LaunchShape(16, 256, native_sums=True)],
    ids=["one-warp", "two-warps", "whole-tile"],
)
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_native_warp_sums_agree_with_block_sums(monkeypatch, device, backward, dtype):
    # CUDA's warp vote/shuffle sums (one add per warp; blocks of one and of two warps) and the
    # __syncthreads_count stop vote against Warp's block-wide tile sums: the same image to the last
    # bit and the same gradients up to the order of the sums. On the CPU a block is one thread and
    # the intrinsics are that thread's values, so this checks the fallback path there.
    scene = random_scene(600, 2, 37, 29, 11, seed=13, scale=3.0)
    scene["opacities"][::3] = 1.0
    cot = random_cotangents(scene)
    prefix = "CUDA" if device.type == "cuda" else "CPU"
    results = []
    for fwd, bwd in ((NATIVE[0], backward), TILE_SUMS):
        monkeypatch.setattr(splat_raster, f"FORWARD_{prefix}", fwd)
        monkeypatch.setattr(splat_raster, f"BACKWARD_{prefix}", bwd)
        results.append(run(rasterize_gaussians, scene, dtype, device, cot))
    (got, meta, g_got), (want, _, g_want) = results
    assert meta["num_intersections"] > 20 * 6
    for g, w in zip(got, want, strict=True):
        assert torch.equal(g, w)
    assert_close_grads(g_got, g_want, rtol=1e-5 if dtype == torch.float32 else 1e-12)


@pytest.mark.parametrize(
    ("forward", "backward", "message"),
    [
        (LaunchShape(16, 0, gaussian_major=True, native_sums=True), BACKWARD_CPU_DEFAULT, "pixel-major"),
        (splat_raster.FORWARD_CUDA, LaunchShape(1, 16, native_sums=True), "multiple of 32"),
    ],
    ids=["gaussian-major", "half-warp"],
)
def test_native_sums_refuse_launch_shapes_they_cannot_serve(monkeypatch, forward, backward, message):
    monkeypatch.setattr(splat_raster, "FORWARD_CPU", forward)
    monkeypatch.setattr(splat_raster, "BACKWARD_CPU", backward)
    with pytest.raises(ValueError, match=message):
        rasterize_gaussians(**random_scene(20, 1, 16, 16, seed=1))


GAUSSIAN_MAJOR = (LaunchShape(16, 0, gaussian_major=True), LaunchShape(4, 0, gaussian_major=True))


@pytest.mark.parametrize(
    ("forward", "backward"),
    [GAUSSIAN_MAJOR, GAUSSIAN_MAJOR[::-1]],
    ids=["whole-tiles", "bands"],
)
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_loop_orders_agree(monkeypatch, forward, backward, dtype):
    # The CPU's Gaussian-major order against the CUDA pixel-major order, both run here: the same image
    # to the last bit (each pixel sees the same Gaussians in the same order) and the same gradients up
    # to the order of the per-block sums. Dense, partly opaque, two chunks of channels, two cameras,
    # odd image sizes; the bands case also splits tiles into blocks of 4 rows.
    scene = random_scene(600, 2, 37, 29, 11, seed=13, scale=3.0)
    scene["opacities"][::3] = 1.0
    cot = random_cotangents(scene)
    results = []
    for fwd, bwd in ((forward, backward), (splat_raster.FORWARD_CUDA, splat_raster.BACKWARD_CUDA)):
        monkeypatch.setattr(splat_raster, "FORWARD_CPU", fwd)
        monkeypatch.setattr(splat_raster, "BACKWARD_CPU", bwd)
        results.append(run(rasterize_gaussians, scene, dtype, "cpu", cot))
    (got, meta, g_got), (want, _, g_want) = results
    assert meta["num_intersections"] > 20 * 6  # tiles of 16×16: 3 × 2 per camera
    for g, w in zip(got, want, strict=True):
        assert torch.equal(g, w)
    assert_close_grads(g_got, g_want, rtol=1e-5 if dtype == torch.float32 else 1e-12)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_binning_emits_exactly_the_projection_tile_counts(device, dtype):
    # Box edges a hair inside a tile boundary, closer than float32 can tell apart in float64: the
    # binning must apply the projection's tile rule in the projection's precision, or it would emit
    # a different number of entries than the slots the prefix sum of the counts reserved.
    from monocloth_warp.kernels.splat_bin import intersect_tiles

    width, height, size = 70, 50, 16
    eps = 1e-12 if dtype == torch.float64 else 1e-5
    r = torch.tensor([[3, 2], [5, 4], [1, 1], [7, 3], [0, 0]], dtype=torch.int32)
    mx = torch.tensor([16 + 3 - eps, 32 - 5 + eps, 48 + 1 - eps, 10.0, 30.0], dtype=dtype)
    my = torch.tensor([20.0, 16 + 4 - eps, 32 - 1 + eps, 48 - 3 + eps, 30.0], dtype=dtype)

    def tiles(m, rad, limit):
        lo = torch.floor((m - rad) / size).long().clamp(0, limit)
        hi = (torch.floor((m + rad) / size).long() + 1).clamp(0, limit)
        return lo, hi

    x0, x1 = tiles(mx, r[:, 0].to(dtype), -(-width // size))
    y0, y1 = tiles(my, r[:, 1].to(dtype), -(-height // size))
    counts = ((x1 - x0) * (y1 - y0)).to(torch.int32)
    counts[4] = 0  # culled (radii 0)
    means2d = torch.stack([mx, my], -1)[None].to(device)
    depths = torch.tensor([[2.0, 1.0, 3.0, 1.5, 1.0]], dtype=dtype, device=device)
    isect = intersect_tiles(means2d, r[None].to(device), depths, counts[None].to(device), width, height)
    assert isect.count == int(counts.sum())
    ids = isect.flat_ids.cpu()
    assert torch.equal(torch.bincount(ids.long(), minlength=5).to(torch.int32), counts)
    offsets = isect.tile_offsets.cpu()
    tiles_x = isect.tiles_x
    for t in range(offsets.numel() - 1):
        members = ids[offsets[t] : offsets[t + 1]].long()
        tx, ty = t % tiles_x, t // tiles_x
        assert bool(((x0[members] <= tx) & (tx < x1[members]) & (y0[members] <= ty) & (ty < y1[members])).all())
        assert bool((depths[0, members].cpu().diff() >= 0).all())  # front to back

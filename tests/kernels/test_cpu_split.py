"""The CPU passes split over threads (``bridge.launch_split``) against the same passes on one thread.

The rasteriser's forward pass is cut into parts over disjoint blocks, so the image must be the same to
the last bit; the backward's parts sum into buffers of their own, added afterwards, so the gradients
agree up to the order of the sums (odd numbers of tiles, a single tile, several cameras, two chunks of
channels, two and three parts, both scalar types). The collision query, the ray casting and
posed_frames are cut into ranges of points, each written by one part: the same numbers to the last
bit, batched and not.
Also the threshold below which a pass is not split, and the thread-count setting."""

from __future__ import annotations

import pytest
import torch
import trimesh
from test_splat import assert_close_grads, random_cotangents, run

import monocloth_warp.kernels as K
from monocloth_warp.kernels import bridge, rasterize_gaussians, splat
from monocloth_warp.kernels.reference.splat import random_scene
from monocloth_warp.kernels.splat_raster import kernels as raster_kernels


class Threads:
    """Sets the CPU thread count (``threads(n)``) and counts the split launches (``splits``: parts each)."""

    def __init__(self) -> None:
        self.splits: list[int] = []

    def __call__(self, n: int) -> None:
        bridge.set_cpu_threads(n)


@pytest.fixture
def threads(monkeypatch):
    """A :class:`Threads` for one test; every size of scene is split (no threshold)."""
    monkeypatch.setattr(splat, "SPLIT_MIN_INTERSECTIONS", 1)
    control, real = Threads(), bridge.launch_split

    def spy(parts, *args, **kwargs):
        control.splits.append(len(parts))
        return real(parts, *args, **kwargs)

    monkeypatch.setattr(splat, "launch_split", spy)
    monkeypatch.setattr(bridge, "launch_split", spy)
    before = bridge.cpu_threads()
    yield control
    bridge.set_cpu_threads(before)


def split_against_one_thread(threads, scene, dtype, parts):
    cot = random_cotangents(scene)
    threads(1)
    want, meta, g_want = run(rasterize_gaussians, scene, dtype, "cpu", cot)
    threads(parts)
    got, _, g_got = run(rasterize_gaussians, scene, dtype, "cpu", cot)
    for g, w in zip(got, want, strict=True):
        assert torch.equal(g, w)
    return g_got, g_want, meta


@pytest.mark.parametrize(
    ("num", "cams", "width", "height", "channels"),
    [
        (1500, 1, 80, 48, 3),  # 5 × 3 tiles: an odd count
        (300, 1, 16, 16, 3),  # a single tile: nothing to split
        (200, 1, 12, 7, 1),  # a single partial tile
        (800, 3, 37, 23, 3),  # 3 × 2 tiles a camera, partial tiles at the edges
        (900, 2, 33, 29, 12),  # two chunks of channels: blocks alternate chunks
    ],
    ids=["odd-tiles", "one-tile", "partial-tile", "3cams", "two-chunks"],
)
@pytest.mark.parametrize("parts", [2, 3])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_split_passes_match_one_thread(threads, num, cams, width, height, channels, parts, dtype):
    scene = random_scene(num, cams, width, height, channels, seed=21, scale=3.0)
    scene["opacities"][::4] = 1.0  # some pixels stop early
    g_got, g_want, meta = split_against_one_thread(threads, scene, dtype, parts)
    assert meta["num_intersections"] > 0
    blocks = cams * -(-width // 16) * -(-height // 16) * -(-channels // 8)
    assert threads.splits == ([] if blocks == 1 else [min(parts, blocks)] * 2)  # forward and backward
    assert_close_grads(g_got, g_want, rtol=1e-5 if dtype == torch.float32 else 1e-12)


def _body(gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    m = trimesh.creation.icosphere(subdivisions=3)
    verts = torch.tensor(m.vertices, dtype=torch.float64) * torch.tensor([0.3, 0.5, 0.2], dtype=torch.float64)
    points = torch.randn((2, 1001, 3), generator=gen, dtype=torch.float64) * 0.4  # inside and outside
    return verts, torch.tensor(m.faces, dtype=torch.int64), points


@pytest.mark.parametrize("parts", [2, 3])
def test_split_collision_query_matches_one_thread(threads, dtype, gen, parts):
    verts, faces, points = _body(gen)
    bodies = torch.stack([verts, verts * 1.1]).to(dtype)
    results = []
    for n in (1, parts):
        threads(n)
        results.append(
            (
                K.body_signed_distance(points[0].to(dtype), verts.to(dtype), faces),  # one body, unbatched
                K.body_signed_distance(points.to(dtype), bodies, faces),  # a body per batch element
            )
        )
    for got, want in zip(results[1], results[0], strict=True):
        assert torch.equal(got, want)
    assert (results[0][0] < 0).any() and (results[0][0] > 0).any()
    assert threads.splits == [parts] * 2


@pytest.mark.parametrize("parts", [2, 3])
def test_split_ray_visibility_matches_one_thread(threads, gen, parts):
    verts, faces, points = _body(gen)
    origins = points[0] * 2.0
    rays = K.cone_directions(torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64), 30.0, 5)
    results = []
    for n in (1, parts):
        threads(n)
        results.append(K.ray_visibility(origins, rays, verts, faces))
    assert torch.equal(results[1], results[0])
    assert 0 < results[0].mean() < 1
    assert threads.splits == [parts]


@pytest.mark.parametrize("parts", [2, 3])
def test_split_posed_frames_matches_one_thread(threads, dtype, gen, parts):
    blended = torch.eye(3, dtype=torch.float64) + 0.3 * torch.randn((2, 3100, 3, 3), generator=gen, dtype=torch.float64)
    shared = torch.randn((3100, 4), generator=gen, dtype=torch.float64)
    v_out = torch.randn((2, 3100, 4), generator=gen, dtype=torch.float64).to(dtype)
    v_rotations = torch.randn((2, 3100, 3, 3), generator=gen, dtype=torch.float64).to(dtype)
    results = []
    for n in (1, parts):
        threads(n)
        for quats in (shared, shared.expand(2, -1, -1).contiguous()):  # shared by the batch, then one per element
            leaves = [t.to(dtype).requires_grad_() for t in (blended, quats)]
            out, rotations = K.posed_frames(*leaves)
            results.append((out, rotations, *torch.autograd.grad((out, rotations), leaves, (v_out, v_rotations))))
    for got, want in zip(results[2:], results[:2], strict=True):
        for g, w in zip(got, want, strict=True):
            assert torch.equal(g, w)
    assert threads.splits == [parts] * 4  # forward and backward, twice


def test_small_passes_are_not_split(monkeypatch, gen):
    # Below the thresholds a pass runs as one launch, not through launch_split.
    calls = []
    monkeypatch.setattr(splat, "launch_split", lambda *a, **k: calls.append(a))
    monkeypatch.setattr(bridge, "launch_split", lambda *a, **k: calls.append(a))
    monkeypatch.setattr(bridge, "_cpu_threads", 2)
    scene = random_scene(20, 1, 48, 48, seed=2)
    render, *_ = rasterize_gaussians(**scene)
    assert render.abs().sum() > 0
    verts, faces, points = _body(gen)
    assert K.body_signed_distance(points[0, :100], verts, faces).abs().sum() > 0
    assert K.ray_visibility(points[0, :100] * 2.0, torch.tensor([[0.0, 0.0, 1.0]]).double(), verts, faces).sum() > 0
    assert not calls


def test_launch_split_refuses_cuda_tensors_and_shared_kernels():
    with pytest.raises(ValueError, match="launch_split runs CPU launches"):
        bridge.launch_split([], torch.device("cuda", 0))
    kernel = raster_kernels(torch.float32, 4, False).forward
    with pytest.raises(ValueError, match="a kernel of its own for each part"):
        bridge.launch_split([(kernel, 1, []), (kernel, 1, [])], torch.device("cpu"))


def test_cpu_threads_setting(monkeypatch):
    monkeypatch.setattr(bridge, "_cpu_threads", None)
    monkeypatch.setenv(bridge.CPU_THREADS_ENV, "3")
    assert bridge.cpu_threads() == 3
    monkeypatch.setattr(bridge, "_cpu_threads", None)
    monkeypatch.setenv(bridge.CPU_THREADS_ENV, "zero")
    with pytest.raises(ValueError, match="MONOCLOTH_CPU_THREADS"):
        bridge.cpu_threads()
    monkeypatch.delenv(bridge.CPU_THREADS_ENV)
    assert 1 <= bridge.cpu_threads() <= 2
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="n: expected a positive int"):
            bridge.set_cpu_threads(bad)

"""CloSim: shapes, its zero-offset start, locality of pose features, gradients, the sampling strategy, and its
split first layer and fused GRU against the formulation they replace (float64)."""

from __future__ import annotations

import pytest
import torch

from monocloth_warp.avatar import closim as closim_module
from monocloth_warp.avatar.closim import (
    ROOT_FEATURES,
    CloSim,
    CloSimConfig,
    dense,
    forward_as_written,
    from_rest,
    interpolate_offsets,
    pose_features,
    root_motion_features,
    split_offsets,
)
from monocloth_warp.body.kinematics import rotation_6d


def ring_graph(n: int) -> torch.Tensor:
    i = torch.arange(n)
    return torch.stack([i, (i + 1) % n], dim=1)


def random_rotations(gen, *shape) -> torch.Tensor:
    q, _ = torch.linalg.qr(torch.randn(*shape, 3, 3, generator=gen))
    return q * torch.linalg.det(q)[..., None, None].sign()


def test_pose_features_are_zero_at_rest_and_local(gen):
    influence = torch.zeros(5, 21)
    influence[0, 3] = 1.0  # Gaussian 0 hears joint 3 only
    influence[1, 4] = 0.5
    rest = rotation_6d(torch.eye(3).expand(2, 21, 3, 3))
    assert torch.all(pose_features(rest, influence) == 0)
    joints = rotation_6d(random_rotations(gen, 2, 21))
    feat = pose_features(joints, influence).reshape(2, 5, 21, 6)
    assert torch.all(feat[:, 2:] == 0)
    assert torch.all(feat[:, 0, [j for j in range(21) if j != 3]] == 0) and feat[:, 0, 3].abs().sum() > 0
    torch.testing.assert_close(feat[:, 1, 4], 0.5 * (joints[:, 4] - rest[:, 4]))


def random_pose(gen, frames: int, dtype=torch.float32) -> torch.Tensor:
    """``[T, 21, 6]`` random joint rotations as CloSim reads them (minus the identity's)."""
    return from_rest(rotation_6d(random_rotations(gen, frames, 21))).to(dtype)


def random_influence(gen, n: int, dtype=torch.float32) -> torch.Tensor:
    """``[n, 21]`` influences as the template's: one or two joints per Gaussian, rows summing to ≤ 1."""
    influence = torch.zeros(n, 21, dtype=dtype)
    rows = torch.arange(n)
    influence[rows, torch.randint(21, (n,), generator=gen)] = torch.rand(n, generator=gen, dtype=dtype) * 0.6
    influence[rows, torch.randint(21, (n,), generator=gen)] += torch.rand(n, generator=gen, dtype=dtype) * 0.4
    return influence


def test_forward_shapes_small_start_and_gradients(gen):
    torch.manual_seed(0)
    model = CloSim(CloSimConfig(hidden=16, mlp_hidden=16))
    n = 12
    feat_cano = torch.randn(n, 96, generator=gen, requires_grad=True)
    pose, influence = random_pose(gen, 3).requires_grad_(), random_influence(gen, n)
    offsets, hidden = model(feat_cano, pose, influence, ring_graph(n))
    assert offsets.shape == (3, n, 7) and hidden.shape == (n, 16)
    assert offsets.abs().max() < 0.05  # the last layer starts scaled down: offsets grow from ~0
    offsets.square().sum().backward()
    assert feat_cano.grad.abs().sum() > 0 and pose.grad.abs().sum() > 0
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in model.parameters())
    # The recurrent state carries across windows: a different h0 changes the output.
    again, _ = model(feat_cano, pose, influence, ring_graph(n), hidden=hidden)
    assert not torch.allclose(again, offsets)


def test_graph_propagates_information(gen):
    torch.manual_seed(0)
    model = CloSim(CloSimConfig(hidden=16, mlp_hidden=16, init_scale=1.0))
    n = 10
    feat_cano = torch.randn(n, 96, generator=gen)
    pose = random_pose(gen, 1)
    influence = torch.zeros(n, 21)
    base, _ = model(feat_cano, pose, influence, ring_graph(n))
    poked = influence.clone()
    poked[0, 3] = 1.0  # only Gaussian 0 hears the pose
    out, _ = model(feat_cano, pose, poked, ring_graph(n))
    changed = (out - base).abs().sum(dim=(0, 2)) > 1e-7
    # Two graph convolutions reach two hops on the ring, no further.
    assert changed[[9, 0, 1, 8, 2]].all() and not changed[4:7].any()


def test_empty_cloth_and_bad_shapes(gen):
    model = CloSim(CloSimConfig(hidden=8, mlp_hidden=8))
    out, hidden = model(
        torch.zeros(0, 96), torch.zeros(3, 21, 6), torch.zeros(0, 21), torch.zeros(0, 2, dtype=torch.int64)
    )
    assert out.shape == (3, 0, 7) and hidden.shape == (0, 8)
    with pytest.raises(ValueError, match=r"feat_cano: expected shape \[N, 96\]"):
        model(torch.zeros(4, 95), torch.zeros(3, 21, 6), torch.zeros(4, 21), ring_graph(4))
    with pytest.raises(ValueError, match=r"pose: expected shape \[T, 21, 6\]"):
        model(torch.zeros(4, 96), torch.zeros(3, 20, 6), torch.zeros(4, 20), ring_graph(4))
    with pytest.raises(ValueError, match=r"influence: expected shape \[4, 21\]"):
        model(torch.zeros(4, 96), torch.zeros(3, 21, 6), torch.zeros(5, 21), ring_graph(4))


@pytest.mark.parametrize(
    "config",
    [
        dict(),
        dict(gcn_layers=1),
        dict(gcn_layers=3),
        dict(root_motion=True),
        dict(motion_basis=3, motion_hidden=8),
        dict(root_motion=True, motion_basis=2, motion_hidden=8, gcn_layers=3),
    ],
    ids=["paper", "one-layer", "three-layers", "root-motion", "motion-basis", "everything"],
)
@pytest.mark.parametrize("carried", [False, True], ids=["zero-state", "carried-state"])
def test_split_first_layer_and_fused_gru_are_the_formulation_they_replace(config, carried, gen):
    """Offsets, the last state and every gradient (parameters, features, pose, root, state) agree with
    :func:`forward_as_written` in float64; random biases, so that none of the folds hides behind a zero."""
    torch.manual_seed(0)
    model = CloSim(CloSimConfig(hidden=12, mlp_hidden=10, init_scale=1.0, **config)).double()
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.3 * torch.randn(p.shape, generator=gen, dtype=p.dtype))
    n, frames = 15, 3
    edges = torch.cat([ring_graph(n), torch.tensor([[0, 7], [3, 11]])])
    inputs = {
        "feat_cano": torch.randn(n, 96, generator=gen, dtype=torch.float64),
        "pose": random_pose(gen, frames, torch.float64),
        "hidden": torch.randn(n, 12, generator=gen, dtype=torch.float64) if carried else None,
        "root": torch.randn(frames, ROOT_FEATURES, generator=gen, dtype=torch.float64)
        if model.config.reads_root else None,
    }  # fmt: skip
    leaves = [t.requires_grad_() for t in inputs.values() if t is not None] + list(model.parameters())
    influence = random_influence(gen, n, torch.float64)
    cotangents = (torch.randn(frames, n, 7, generator=gen, dtype=torch.float64),
                  torch.randn(n, 12, generator=gen, dtype=torch.float64))  # fmt: skip
    results = []
    for forward in (model, lambda *a, **k: forward_as_written(model, *a, **k)):
        p = inputs
        outputs = forward(p["feat_cano"], p["pose"], influence, edges, hidden=p["hidden"], root=p["root"])
        grads = torch.autograd.grad(outputs, leaves, cotangents)
        results.append((outputs, grads))
    (ours, our_grads), (theirs, their_grads) = results
    for a, b in zip([*ours, *our_grads], [*theirs, *their_grads], strict=True):
        torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12)


def test_dense_products_from_bfloat16_operands(gen):
    """``dense`` with ``low``: the product of the operands rounded to bfloat16, summed in float32 and
    rounded to bfloat16 once (to its 8 bits), widened back, the bias added in the inputs' dtype;
    gradients in the leaves' dtype, from bfloat16 products too; without ``low`` exactly ``addmm``."""
    x = torch.randn(300, 40, generator=gen, dtype=torch.float64, requires_grad=True)
    w = torch.randn(40, 24, generator=gen, dtype=torch.float64, requires_grad=True)
    b = torch.randn(24, generator=gen, dtype=torch.float64, requires_grad=True)
    assert torch.equal(dense(x, w, b), torch.addmm(b, x, w)) and torch.equal(dense(x, w), x @ w)
    low = dense(x, w, b, low=True)
    assert low.dtype == torch.float64
    with torch.no_grad():
        exact = x.bfloat16().double() @ w.bfloat16().double()  # the operands' rounding, the sum exact
        # one rounding of the sum to bfloat16 (relative 2^-8), plus float32 summation
        torch.testing.assert_close(low - b, exact, rtol=2.0**-8, atol=1e-5)
        assert not torch.equal(low, torch.addmm(b, x, w))
    cot = torch.randn(300, 24, generator=gen, dtype=torch.float64)
    got = torch.autograd.grad(low, (x, w, b), cot)
    want = torch.autograd.grad(torch.addmm(b, x, w), (x, w, b), cot)
    for g, h in zip(got, want, strict=True):
        assert g.dtype == torch.float64
        assert float((g - h).norm() / h.norm()) < 2e-2  # bfloat16's three digits
    torch.testing.assert_close(got[2], want[2])  # the bias's gradient sees no product


def test_closim_with_bfloat16_products_follows_the_float32_one(gen, monkeypatch):
    """``matmul = "bfloat16"`` on the CPU: offsets, state and gradients within bfloat16's precision of
    the float32 forward (a few parts in a thousand), not equal to it; ``auto`` is bfloat16 exactly where
    the CPU has it natively; a bad value is refused by name."""
    torch.manual_seed(0)
    model = CloSim(CloSimConfig(init_scale=1.0))
    n = 200
    edges = ring_graph(n)
    feat = torch.randn(n, 96, generator=gen) * 0.5
    pose, influence = random_pose(gen, 3), random_influence(gen, n)
    hidden = torch.randn(n, 128, generator=gen) * 0.5
    cot = torch.randn(3, n, 7, generator=gen)
    outputs = {}
    for matmul in ("float32", "bfloat16"):
        model.config = CloSimConfig(init_scale=1.0, matmul=matmul)
        offsets, h = model(feat, pose, influence, edges, hidden=hidden)
        grads = torch.autograd.grad((offsets * cot).sum() + h.sum(), list(model.parameters()))
        outputs[matmul] = (offsets.detach(), h.detach(), grads)
    (o32, h32, g32), (o16, h16, g16) = outputs["float32"], outputs["bfloat16"]
    assert o16.dtype == h16.dtype == torch.float32
    assert not torch.equal(o16, o32)
    assert float((o16 - o32).abs().max() / o32.abs().max()) < 2e-2
    assert float((h16 - h32).abs().max()) < 2e-2
    for a, b in zip(g16, g32, strict=True):
        assert float((a - b).norm() / b.norm().clamp_min(1e-12)) < 5e-2
    for native in (True, False):
        monkeypatch.setattr(closim_module, "native_bfloat16", lambda native=native: native)
        assert CloSimConfig(matmul="auto").low_precision() is native
        assert CloSimConfig(matmul="bfloat16").low_precision() and not CloSimConfig().low_precision()
    with pytest.raises(ValueError, match=r"closim\.matmul: expected one of"):
        CloSimConfig(matmul="half")


def test_sampling_strategy_interpolates_the_window_ends(gen):
    offsets = torch.randn(3, 5, 7, generator=gen)
    torch.testing.assert_close(interpolate_offsets(offsets, 0.0), offsets[0])
    torch.testing.assert_close(interpolate_offsets(offsets, 1.0), offsets[2])
    torch.testing.assert_close(interpolate_offsets(offsets, 0.25), 0.75 * offsets[0] + 0.25 * offsets[2])
    dx, dc, ds = split_offsets(offsets)
    assert dx.shape == (3, 5, 3) and dc.shape == (3, 5, 3) and ds.shape == (3, 5, 1)


def turn_y(angle: float) -> torch.Tensor:
    c, s = torch.cos(torch.tensor(angle)), torch.sin(torch.tensor(angle))
    return torch.tensor([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def test_root_motion_by_hand_and_independent_of_the_world_frame(gen):
    rot = torch.stack([turn_y(-0.2), turn_y(0.1), turn_y(0.5)])  # turning left through the window
    transl = torch.tensor([[0.0, 0.0, -0.3], [0.1, 0.9, 0.0], [0.1, 0.9, 0.4]])
    feat = root_motion_features(rot, transl, centre=1)
    assert feat.shape == (3, ROOT_FEATURES) and torch.all(feat[1] == 0)
    rest = rotation_6d(torch.eye(3))
    torch.testing.assert_close(feat[2, :6], rotation_6d(turn_y(0.4)) - rest)  # 0.5 − 0.1 about y
    torch.testing.assert_close(feat[0, :6], rotation_6d(turn_y(-0.3)) - rest)
    torch.testing.assert_close(feat[2, 6:], turn_y(0.1).T @ torch.tensor([0.0, 0.0, 0.4]))  # in the centre's axes
    # The same motion seen from another world frame (a camera's, say): the same features.
    world = random_rotations(gen)
    moved = root_motion_features(world @ rot, transl @ world.T + torch.tensor([1.0, -2.0, 3.0]), centre=1)
    torch.testing.assert_close(moved, feat)
    # A body standing still through the window hears nothing.
    still = root_motion_features(rot[1].expand(3, 3, 3), transl[1].expand(3, 3), centre=1)
    assert torch.allclose(still, torch.zeros_like(still), atol=1e-7)


def test_root_motion_bad_inputs():
    rot, transl = torch.eye(3).expand(3, 3, 3), torch.zeros(3, 3)
    with pytest.raises(ValueError, match=r"root_rotation: expected shape \[T, 3, 3\]"):
        root_motion_features(torch.eye(3), transl, 1)
    with pytest.raises(ValueError, match=r"transl: expected shape \[3, 3\]"):
        root_motion_features(rot, torch.zeros(2, 3), 1)
    with pytest.raises(ValueError, match="centre"):
        root_motion_features(rot, transl, 3)


def test_closim_with_root_motion_hears_the_root(gen):
    torch.manual_seed(0)
    config = CloSimConfig(hidden=16, mlp_hidden=16, init_scale=1.0, root_motion=True)
    model = CloSim(config)
    assert model.gcn[0].in_features == 96 + 126 + ROOT_FEATURES
    n = 10
    feat_cano, pose, influence = torch.randn(n, 96, generator=gen), random_pose(gen, 3), random_influence(gen, n)
    still = torch.zeros(3, ROOT_FEATURES)
    turning = still.clone()
    turning[0, :6], turning[2, :6] = -0.2, 0.2
    turning.requires_grad_(True)
    a, _ = model(feat_cano, pose, influence, ring_graph(n), root=still)
    b, _ = model(feat_cano, pose, influence, ring_graph(n), root=turning)
    assert a.shape == b.shape == (3, n, 7) and not torch.allclose(a, b)
    b.square().sum().backward()
    assert turning.grad is not None and turning.grad.abs().sum() > 0
    with pytest.raises(ValueError, match=r"root: expected the root's motion \[3, 9\]"):
        model(feat_cano, pose, influence, ring_graph(n))
    with pytest.raises(ValueError, match="reads no root motion"):
        CloSim(CloSimConfig(hidden=16, mlp_hidden=16))(feat_cano, pose, influence, ring_graph(n), root=still)


def test_motion_basis_starts_at_zero_and_learns_a_swing(gen):
    """A skirt-like swing that follows the root's turn: the motion term regresses it within a few hundred
    steps (on a real fit's mesh and features the per-Gaussian inputs alone do not: docs/fidelity.md)."""
    n, frames = 24, 40
    edges = ring_graph(n)
    feat_cano = 0.3 * torch.randn(n, 96, generator=gen)
    turn = 0.3 * torch.randn(frames, 3, 9, generator=gen)  # the root's motion in each window
    response = 0.05 * torch.randn(n, 3, generator=gen)  # how each Gaussian swings with the turn
    rest, nowhere = torch.zeros(3, 21, 6), torch.zeros(n, 21)  # the joints at rest

    def target(root):
        return root[:, None, :1] * response[None]  # [3, n, 3]

    def fit(config):
        torch.manual_seed(0)
        model = CloSim(config)
        optimizer = torch.optim.Adam(model.parameters(), lr=3e-3)
        for step in range(300):
            root = turn[step % frames]
            out, _ = model(feat_cano, rest, nowhere, edges, root=root)
            loss = (out[..., :3] - target(root)).square().mean()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
        with torch.no_grad():
            err = sum(float((model(feat_cano, rest, nowhere, edges, root=r)[0][..., :3]
                             - target(r)).square().sum()) for r in turn)  # fmt: skip
        return 1.0 - err / sum(float(target(r).square().sum()) for r in turn)

    small = dict(hidden=32, mlp_hidden=32, motion_hidden=16)
    fresh = CloSim(CloSimConfig(**small, motion_basis=4))
    out, _ = fresh(feat_cano, rest, nowhere, edges, root=turn[0])
    plain, _ = fresh(feat_cano, rest, nowhere, edges, root=turn[1])
    torch.testing.assert_close(out, plain)  # the term is zero at the start: the root's motion changes nothing
    assert fit(CloSimConfig(**small, motion_basis=4)) > 0.6


def test_motion_basis_inputs_and_config():
    model = CloSim(CloSimConfig(hidden=8, mlp_hidden=8, motion_basis=2, motion_hidden=4))
    assert model.config.reads_root and not model.config.root_motion
    cano, pose, influence, edges = torch.zeros(5, 96), torch.zeros(3, 21, 6), torch.zeros(5, 21), ring_graph(5)
    with pytest.raises(ValueError, match=r"root: expected the root's motion \[3, 9\]"):
        model(cano, pose, influence, edges)
    with pytest.raises(ValueError, match="motion_basis ≥ 0"):
        CloSimConfig(motion_basis=-1)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_forward_on_cuda_equals_the_cpu(gen):
    """On CUDA CloSim runs the concatenated formulation (fewer launches): the same offsets, state and
    gradients as the CPU's split one, to float32 rounding (cuDNN's GRU without TF32, which rounds its
    products to 10 bits by default)."""
    torch.manual_seed(0)
    model = CloSim(CloSimConfig(hidden=16, mlp_hidden=16, root_motion=True))
    n = 40
    feat, pose, influence = torch.randn(n, 96, generator=gen), random_pose(gen, 3), random_influence(gen, n)
    root, hidden = torch.randn(3, ROOT_FEATURES, generator=gen) * 0.1, torch.randn(n, 16, generator=gen) * 0.1
    results = []
    for device in ("cpu", "cuda"):
        m = model.to(device)
        m.zero_grad()
        f = feat.to(device).clone().requires_grad_()  # a leaf on each device
        with torch.backends.cudnn.flags(enabled=True, allow_tf32=False):
            offsets, h = m(f, pose.to(device), influence.to(device), ring_graph(n).to(device), hidden.to(device),
                           root.to(device))  # fmt: skip
            (offsets.square().sum() + h.sum()).backward()
        results.append([t.detach().cpu() for t in (offsets, h, f.grad, m.gru.weight_hh_l0.grad)])
    for got, want in zip(results[1], results[0], strict=True):
        torch.testing.assert_close(got, want, rtol=1e-4, atol=1e-5)

"""skin_points and posed_frames: Warp kernels against the pure-torch references, gradients, edge cases,
bad inputs."""

from __future__ import annotations

import pytest
import roma
import torch

from monocloth_warp.kernels import posed_frames, reference, skin_points


def random_rig(gen, batch, num_points, num_bones, per_point, dtype, device, batched_points=False, dense=False):
    """Random points, near-rigid bone transforms and normalised weights (drawn on the CPU, then moved)."""
    shape = (batch, num_points, 3) if batched_points else (num_points, 3)
    points = torch.randn(shape, generator=gen, dtype=torch.float64)
    transforms = torch.eye(4, dtype=torch.float64).repeat(batch, num_bones, 1, 1)
    transforms[..., :3, :] += 0.3 * torch.randn((batch, num_bones, 3, 4), generator=gen, dtype=torch.float64)
    transforms[..., 3, :3] = torch.randn((batch, num_bones, 3), generator=gen, dtype=torch.float64)  # ignored row
    if dense:
        weights = torch.rand((num_points, num_bones), generator=gen, dtype=torch.float64)
        weights[weights < 0.5] = 0.0
        indices = None
    else:
        weights = torch.rand((num_points, per_point), generator=gen, dtype=torch.float64)
        indices = torch.randint(0, num_bones, (num_points, per_point), generator=gen).to(device)
    weights = weights / weights.sum(dim=1, keepdim=True).clamp_min(1e-6)
    return points.to(device, dtype), transforms.to(device, dtype), weights.to(device, dtype), indices


def tolerance(dtype):
    return dict(rtol=1e-5, atol=1e-5) if dtype == torch.float32 else dict(rtol=1e-11, atol=1e-11)


CASES = [
    # batch, points, bones, per_point, batched points, dense
    (1, 37, 5, 3, False, False),
    (3, 64, 9, 4, False, False),
    (2, 50, 6, 2, True, False),
    (2, 40, 7, 7, False, True),
    (2, 33, 1, 1, True, False),  # J = 1
    (1, 20, 4, 4, False, False),  # K = J
]


@pytest.mark.parametrize("case", CASES, ids=lambda c: "B{}N{}J{}K{}{}{}".format(*c[:4], "b" * c[4], "d" * c[5]))
def test_forward_matches_reference(case, dtype, device, gen):
    batch, n, j, k, batched, dense = case
    points, transforms, weights, indices = random_rig(gen, batch, n, j, k, dtype, device, batched, dense)
    posed, blended = skin_points(points, transforms, weights, indices)
    ref_posed, ref_blended = reference.skin_points(points.double(), transforms.double(), weights.double(), indices)
    assert posed.shape == (batch, n, 3) and blended.shape == (batch, n, 3, 3)
    assert posed.dtype == dtype and posed.device.type == device.type
    torch.testing.assert_close(posed.double(), ref_posed, **tolerance(dtype))
    torch.testing.assert_close(blended.double(), ref_blended, **tolerance(dtype))


@pytest.mark.parametrize("case", CASES, ids=lambda c: "B{}N{}J{}K{}{}{}".format(*c[:4], "b" * c[4], "d" * c[5]))
def test_backward_matches_reference(case, dtype, device, gen):
    batch, n, j, k, batched, dense = case
    inputs = random_rig(gen, batch, n, j, k, dtype, device, batched, dense)
    points, transforms, weights = (t.clone().requires_grad_() for t in inputs[:3])
    indices = inputs[3]
    v_posed = torch.randn((batch, n, 3), generator=gen, dtype=torch.float64).to(device, dtype)
    v_blended = torch.randn((batch, n, 3, 3), generator=gen, dtype=torch.float64).to(device, dtype)

    def grads(fn):
        posed, blended = fn(points, transforms, weights, indices)
        loss = (posed * v_posed).sum() + (blended * v_blended).sum()
        return torch.autograd.grad(loss, (points, transforms, weights))

    tol = dict(rtol=1e-4, atol=1e-4) if dtype == torch.float32 else tolerance(dtype)
    for ours, ref, name in zip(
        grads(skin_points), grads(reference.skin_points), ("points", "transforms", "weights"), strict=True
    ):
        torch.testing.assert_close(ours, ref, **tol, msg=lambda m, name=name: f"grad {name}: {m}")
    # The ignored bottom row of each transform gets exactly zero gradient.
    assert torch.all(grads(skin_points)[1][..., 3, :] == 0)


@pytest.mark.parametrize("dense", [False, True])
@pytest.mark.parametrize("batched", [False, True])
def test_gradcheck_float64(dense, batched, device, gen):
    points, transforms, weights, indices = random_rig(gen, 2, 6, 3, 2, torch.float64, device, batched, dense)
    args = tuple(t.clone().requires_grad_() for t in (points, transforms, weights))
    assert torch.autograd.gradcheck(lambda p, t, w: skin_points(p, t, w, indices), args)


def test_repeated_backward_and_no_grad(device, gen):
    points, transforms, weights, indices = random_rig(gen, 2, 30, 4, 3, torch.float64, device)
    transforms.requires_grad_()
    posed, _ = skin_points(points, transforms, weights, indices)
    loss = posed.square().sum()
    (first,) = torch.autograd.grad(loss, transforms, retain_graph=True)
    (second,) = torch.autograd.grad(loss, transforms)
    torch.testing.assert_close(first, second, rtol=0, atol=0)
    with torch.no_grad():
        posed_ng, _ = skin_points(points, transforms, weights, indices)
    assert not posed_ng.requires_grad
    torch.testing.assert_close(posed_ng, posed.detach())


def test_non_contiguous_inputs(device, gen):
    points, transforms, weights, indices = random_rig(gen, 2, 25, 5, 3, torch.float64, device)
    points_nc = torch.stack([points, points], dim=-1)[..., 0]  # strided view [N, 3]
    transforms_nc = transforms.transpose(-1, -2).contiguous().transpose(-1, -2)
    weights_nc = weights.t().contiguous().t()
    indices_nc = indices.t().contiguous().t()
    assert not (points_nc.is_contiguous() or transforms_nc.is_contiguous() or weights_nc.is_contiguous())
    ours = skin_points(points_nc, transforms_nc, weights_nc, indices_nc)
    ref = reference.skin_points(points, transforms, weights, indices)
    for a, b in zip(ours, ref, strict=True):
        torch.testing.assert_close(a, b)


def test_empty_inputs(dtype, device, gen):
    points, transforms, weights, indices = random_rig(gen, 2, 0, 4, 3, dtype, device)
    transforms.requires_grad_()
    posed, blended = skin_points(points, transforms, weights, indices)
    assert posed.shape == (2, 0, 3) and blended.shape == (2, 0, 3, 3)
    posed.sum().backward()
    assert torch.all(transforms.grad == 0)


def test_zero_weights_give_origin_and_zero_frame(device):
    points = torch.ones(4, 3, device=device)
    transforms = torch.eye(4, device=device).repeat(1, 2, 1, 1)
    weights = torch.zeros(4, 2, device=device)
    posed, blended = skin_points(points, transforms, weights)
    assert torch.all(posed == 0) and torch.all(blended == 0)


def test_index_cache_follows_in_place_changes(device, gen):
    points, transforms, weights, indices = random_rig(gen, 1, 20, 6, 2, torch.float64, device)
    transforms.requires_grad_()
    for _ in range(2):  # second round hits the cached sort order of the changed tensor
        posed, _ = skin_points(points, transforms, weights, indices)
        (ours,) = torch.autograd.grad(posed.sum(), transforms)
        posed_ref, _ = reference.skin_points(points, transforms, weights, indices)
        (ref,) = torch.autograd.grad(posed_ref.sum(), transforms)
        torch.testing.assert_close(ours, ref)
        indices.copy_((indices + 1) % 6)


def _good(device):
    points = torch.zeros(5, 3, device=device)
    transforms = torch.eye(4, device=device).repeat(2, 3, 1, 1)
    weights = torch.full((5, 2), 0.5, device=device)
    indices = torch.zeros(5, 2, dtype=torch.int64, device=device)
    return points, transforms, weights, indices


@pytest.mark.parametrize(
    "mutate, error, pattern",
    [
        (lambda p, t, w, i: (p[:, :2], t, w, i), ValueError, r"points: .*dimension 1 must be 3"),
        (lambda p, t, w, i: (p, t[..., :3, :], w, i), ValueError, r"bone_transforms: expected shape \[B, J, 4, 4\]"),
        (lambda p, t, w, i: (p.expand(3, 5, 3), t, w, i), ValueError, r"points: .*B=2"),
        (lambda p, t, w, i: (p, t, w[:4], i), ValueError, r"skin_weights: .*N=5"),
        (lambda p, t, w, i: (p, t, w, i[:, :1]), ValueError, r"skin_indices: .*K=2"),
        (lambda p, t, w, i: (p, t, w, i + 3), ValueError, r"skin_indices: expected indices in \[0, 3\)"),
        (lambda p, t, w, i: (p, t, w, i - 1), ValueError, r"skin_indices: expected indices in \[0, 3\)"),
        (lambda p, t, w, i: (p, t, w * float("nan"), i), ValueError, r"skin_weights: expected finite"),
        (lambda p, t, w, i: (p.double(), t, w, i), TypeError, r"bone_transforms: expected dtype float64"),
        (lambda p, t, w, i: (p.half(), t.half(), w.half(), i), TypeError, r"points: expected dtype float32"),
        (lambda p, t, w, i: (p, t, w, i.float()), TypeError, r"skin_indices: expected dtype int32 or int64"),
        (lambda p, t, w, i: (p.tolist(), t, w, i), TypeError, r"points: expected a torch.Tensor"),
        (lambda p, t, w, i: (p, t, w[:, :1].expand(5, 4), None), ValueError, r"skin_weights: .*J=3"),
    ],
)
def test_bad_inputs(mutate, error, pattern, device):
    with pytest.raises(error, match=pattern):
        skin_points(*mutate(*_good(device)))


def test_mismatched_devices():
    if not torch.cuda.is_available():
        pytest.skip("needs a CUDA device to mismatch with the CPU")
    points, transforms, weights, indices = _good(torch.device("cpu"))
    with pytest.raises(ValueError, match=r"bone_transforms: expected a tensor on cpu"):
        skin_points(points, transforms.cuda(), weights, indices)


# ------------------------------------------------------------------------------------ posed_frames


def frame_inputs(gen, batch, num_points, dtype, device, spread=0.1, batched_quats=False, dominant=False):
    """Blends near rotations, ``R(q) · (I + spread · noise)``, and non-unit wxyz quaternions (drawn in
    float64 on the CPU, then moved). ``dominant``: each rotation's quaternion has one component
    clearly the largest, cycling through x, y, z, w, so that roma's branch is each of its four in turn
    and no small perturbation switches it."""
    q = torch.randn((batch, num_points, 4), generator=gen, dtype=torch.float64)  # xyzw
    if dominant:
        q *= 0.3
        q[:, torch.arange(num_points), torch.arange(num_points) % 4] += 2.0
    noise = torch.randn((batch, num_points, 3, 3), generator=gen, dtype=torch.float64)
    rigid = roma.unitquat_to_rotmat(q / q.norm(dim=-1, keepdim=True))
    blended = rigid @ (torch.eye(3, dtype=torch.float64) + spread * noise)
    shape = (batch, num_points, 4) if batched_quats else (num_points, 4)
    quats = torch.randn(shape, generator=gen, dtype=torch.float64)
    quats *= 0.5 + 1.5 * torch.rand((*shape[:-1], 1), generator=gen, dtype=torch.float64)
    return blended.to(device, dtype), quats.to(device, dtype)


def roma_branch(rotations):
    """The branch ``roma.rotmat_to_unitquat`` takes for each rotation (its argmax of the 4·q_i²)."""
    a = rotations.transpose(-1, -2)
    tr = a.diagonal(dim1=-2, dim2=-1)
    diag = torch.stack([1 + tr[..., 0] - tr[..., 1] - tr[..., 2], 1 + tr[..., 1] - tr[..., 2] - tr[..., 0],
                        1 + tr[..., 2] - tr[..., 0] - tr[..., 1], 1 + tr.sum(-1)], dim=-1)  # fmt: skip
    return diag.argmax(dim=-1)


def special_blends(gen):
    """``[1, 64, 3, 3]`` float64 blends: the identity and half turns about the axes exactly, rigid and
    slightly blended rotations near the identity and near half turns about random axes."""
    half_turns = torch.diag_embed(torch.tensor([[1.0, -1, -1], [-1, 1, -1], [-1, -1, 1]], dtype=torch.float64))
    axes = torch.randn((24, 3), generator=gen, dtype=torch.float64)
    axes /= axes.norm(dim=-1, keepdim=True)
    near_half = torch.cat([axes, 1e-3 * torch.randn((24, 1), generator=gen, dtype=torch.float64)], dim=-1)  # xyzw
    near_identity = torch.cat([1e-3 * torch.randn((12, 3), generator=gen, dtype=torch.float64), torch.ones(12, 1)], -1)
    q = torch.cat([near_half, near_identity])
    rigid = roma.unitquat_to_rotmat(q / q.norm(dim=-1, keepdim=True))  # [36, 3, 3]
    blends = rigid[:24] @ (torch.eye(3) + 0.02 * torch.randn((24, 3, 3), generator=gen, dtype=torch.float64))
    return torch.cat([torch.eye(3, dtype=torch.float64)[None], half_turns, rigid, blends])[None]


def frame_tolerance(dtype):
    return dict(rtol=1e-5, atol=2e-6) if dtype == torch.float32 else dict(rtol=1e-12, atol=1e-12)


FRAME_CASES = [
    # batch, points, batched quats, spread of the blends around rotations
    (1, 300, False, 0.1),
    (3, 64, False, 0.3),
    (2, 50, True, 0.1),
    (2, 40, False, 0.0),  # exactly rigid
    (1, 1, False, 0.1),
]


@pytest.mark.parametrize("case", FRAME_CASES, ids=lambda c: "B{}N{}{}s{}".format(c[0], c[1], "b" * c[2], c[3]))
def test_posed_frames_matches_reference(case, dtype, device, gen):
    batch, n, batched, spread = case
    blended, quats = frame_inputs(gen, batch, n, dtype, device, spread, batched)
    out, rotations = posed_frames(blended, quats)
    ref_out, ref_rotations = reference.posed_frames(blended.double(), quats.double())
    assert out.shape == (batch, n, 4) and rotations.shape == (batch, n, 3, 3)
    assert out.dtype == dtype and out.device.type == device.type
    # signs included: the quaternions are roma's, not merely the same rotations
    torch.testing.assert_close(out.double(), ref_out, **frame_tolerance(dtype))
    torch.testing.assert_close(rotations.double(), ref_rotations, **frame_tolerance(dtype))


def test_posed_frames_takes_roma_branches(dtype, device, gen):
    blended = special_blends(gen)
    quats = torch.randn((blended.shape[1], 4), generator=gen, dtype=torch.float64)
    ref_out, ref_rotations = reference.posed_frames(blended, quats)
    assert set(roma_branch(ref_rotations).flatten().tolist()) == {0, 1, 2, 3}
    out, rotations = posed_frames(blended.to(device, dtype), quats.to(device, dtype))
    torch.testing.assert_close(out.double().cpu(), ref_out, **frame_tolerance(dtype))
    torch.testing.assert_close(rotations.double().cpu(), ref_rotations, **frame_tolerance(dtype))
    # exactly rigid inputs come back as themselves (the identity and the half turns to rounding)
    torch.testing.assert_close(rotations[0, :4].double().cpu(), blended[0, :4], **frame_tolerance(dtype))


# which inputs require grad (blended, quats), which outputs the loss reads (the rotations alone
# do not depend on the quaternions)
GRAD_CASES = [((True, True), "both"), ((True, False), "both"), ((False, True), "both"), ((True, True), "quats"),
              ((False, True), "quats"), ((True, True), "rotations"), ((True, False), "rotations")]  # fmt: skip


def _grad_case_id(c):
    return c if isinstance(c, str) else "".join(name for name, want in zip("bq", c, strict=True) if want)


@pytest.mark.parametrize("wants, uses", GRAD_CASES, ids=_grad_case_id)
@pytest.mark.parametrize("batched", [False, True])
def test_posed_frames_backward_matches_reference(batched, wants, uses, dtype, device, gen):
    blended, quats = frame_inputs(gen, 2, 60, dtype, device, 0.2, batched)
    blended.requires_grad_(wants[0])
    quats.requires_grad_(wants[1])
    v_out = torch.randn((2, 60, 4), generator=gen, dtype=torch.float64).to(device, dtype)
    v_rotations = torch.randn((2, 60, 3, 3), generator=gen, dtype=torch.float64).to(device, dtype)
    leaves = [t for t, want in zip((blended, quats), wants, strict=True) if want]

    def grads(fn):
        out, rotations = fn(blended, quats)
        loss = (out * v_out).sum() if uses != "rotations" else 0
        loss = loss + (rotations * v_rotations).sum() if uses != "quats" else loss
        return torch.autograd.grad(loss, leaves, allow_unused=True)

    tol = dict(rtol=1e-4, atol=1e-4) if dtype == torch.float32 else frame_tolerance(dtype)
    for ours, ref in zip(grads(posed_frames), grads(reference.posed_frames), strict=True):
        if ref is None:  # the quaternions, when the loss reads only the rotations
            assert ours is None
            continue
        torch.testing.assert_close(ours, ref, **tol)
    if wants[0]:
        (v_blended,) = torch.autograd.grad(posed_frames(blended, quats)[0].sum(), blended)
        assert torch.all(v_blended[..., 2] == 0)  # the third column is never read


@pytest.mark.parametrize("batched", [False, True])
def test_posed_frames_gradcheck_float64(batched, device, gen):
    blended, quats = frame_inputs(gen, 2, 8, torch.float64, device, 0.1, batched, dominant=True)
    assert set(roma_branch(reference.posed_frames(blended, quats)[1]).flatten().tolist()) == {0, 1, 2, 3}
    assert torch.autograd.gradcheck(posed_frames, (blended.requires_grad_(), quats.requires_grad_()))


def test_posed_frames_shared_quats_are_the_batch_sum(device, gen):
    blended, quats = frame_inputs(gen, 3, 20, torch.float64, device)
    shared = quats.clone().requires_grad_()
    per_batch = quats.expand(3, -1, -1).clone().requires_grad_()
    out_shared, _ = posed_frames(blended, shared)
    out_batched, _ = posed_frames(blended, per_batch)
    torch.testing.assert_close(out_shared, out_batched, rtol=0, atol=0)
    v = torch.randn(out_shared.shape, generator=gen, dtype=torch.float64).to(device)
    (g_shared,) = torch.autograd.grad(out_shared, shared, v)
    (g_batched,) = torch.autograd.grad(out_batched, per_batch, v)
    torch.testing.assert_close(g_shared, g_batched.sum(0))
    # an expanded (stride-0) batch of quaternions reads as the shared one
    expanded = shared.expand(3, -1, -1)
    torch.testing.assert_close(posed_frames(blended, expanded)[0], out_shared, rtol=0, atol=0)


def test_posed_frames_non_contiguous_and_no_grad(device, gen):
    blended, quats = frame_inputs(gen, 2, 30, torch.float64, device, batched_quats=True)
    blended_nc = blended.transpose(-1, -2).contiguous().transpose(-1, -2)  # 3×3 blocks column-major
    quats_nc = torch.stack([quats, quats], dim=-1)[..., 0]
    assert not (blended_nc.is_contiguous() or quats_nc.is_contiguous())
    with torch.no_grad():
        ours = posed_frames(blended_nc, quats_nc)
    ref = reference.posed_frames(blended, quats)
    assert not ours[0].requires_grad
    for a, b in zip(ours, ref, strict=True):
        torch.testing.assert_close(a, b, **frame_tolerance(torch.float64))


def test_posed_frames_repeated_backward(device, gen):
    blended, quats = (t.requires_grad_() for t in frame_inputs(gen, 1, 25, torch.float64, device))
    out, rotations = posed_frames(blended, quats)
    loss = out.square().sum() + rotations.sum()
    first = torch.autograd.grad(loss, (blended, quats), retain_graph=True)
    second = torch.autograd.grad(loss, (blended, quats))
    for a, b in zip(first, second, strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)


@pytest.mark.parametrize("batch", [0, 2])
def test_posed_frames_empty_inputs(batch, dtype, device):
    blended = torch.zeros((batch, 0, 3, 3), dtype=dtype, device=device, requires_grad=True)
    quats = torch.zeros((0, 4), dtype=dtype, device=device, requires_grad=True)
    out, rotations = posed_frames(blended, quats)
    assert out.shape == (batch, 0, 4) and rotations.shape == (batch, 0, 3, 3)
    (out.sum() + rotations.sum()).backward()
    assert blended.grad.shape == blended.shape and quats.grad.shape == quats.shape


def test_posed_frames_no_batch_gives_zero_quat_gradient(device, gen):
    quats = torch.randn((5, 4), generator=gen, dtype=torch.float64).to(device).requires_grad_()
    out, _ = posed_frames(torch.zeros((0, 5, 3, 3), dtype=torch.float64, device=device), quats)
    (grad,) = torch.autograd.grad(out.sum(), quats)
    assert torch.all(grad == 0)


def test_posed_frames_zero_quaternion_follows_torch_normalize(device):
    blended = torch.eye(3, dtype=torch.float64, device=device).expand(1, 2, 3, 3)
    quats = torch.tensor([[0.0, 0.0, 0.0, 0.0], [1e-13, 0.0, 0.0, 0.0]], dtype=torch.float64, device=device)
    quats.requires_grad_()
    ours = posed_frames(blended, quats)[0]
    ref = reference.posed_frames(blended, quats)[0]
    torch.testing.assert_close(ours, ref)
    v = torch.arange(8.0, dtype=torch.float64, device=device).view(1, 2, 4)
    torch.testing.assert_close(torch.autograd.grad(ours, quats, v)[0], torch.autograd.grad(ref, quats, v)[0])


def _good_frames(device):
    return torch.eye(3, device=device).repeat(2, 5, 1, 1), torch.ones(5, 4, device=device)


@pytest.mark.parametrize(
    "mutate, error, pattern",
    [
        (lambda m, q: (m[..., :2], q), ValueError, r"blended: .*dimension 3 must be 3"),
        (lambda m, q: (m[0], q), ValueError, r"blended: expected a 4-D tensor of shape \[B, N, 3, 3\]"),
        (lambda m, q: (m, q[:, :3]), ValueError, r"quats: .*dimension 1 must be 4"),
        (lambda m, q: (m, q[:4]), ValueError, r"quats: .*N=5"),
        (lambda m, q: (m, q.expand(3, 5, 4)), ValueError, r"quats: .*B=2"),
        (lambda m, q: (m, q[None, None]), ValueError, r"quats: expected a 3-D tensor"),
        (lambda m, q: (m, q.double()), TypeError, r"quats: expected dtype float32 like blended"),
        (lambda m, q: (m.half(), q.half()), TypeError, r"blended: expected dtype float32 or float64"),
        (lambda m, q: (m, q.int()), TypeError, r"quats: expected dtype float32 or float64"),
        (lambda m, q: (m.tolist(), q), TypeError, r"blended: expected a torch.Tensor"),
        (lambda m, q: (m * float("nan"), q), ValueError, r"blended: expected finite"),
        (lambda m, q: (m, q * float("inf")), ValueError, r"quats: expected finite"),
    ],
)
def test_posed_frames_bad_inputs(mutate, error, pattern, device):
    with pytest.raises(error, match=pattern):
        posed_frames(*mutate(*_good_frames(device)))


def test_posed_frames_skips_value_checks_when_asked(device):
    blended, quats = _good_frames(device)
    out, _ = posed_frames(blended * float("nan"), quats, check_values=False)
    assert torch.isnan(out).all()


def test_posed_frames_mismatched_devices():
    if not torch.cuda.is_available():
        pytest.skip("needs a CUDA device to mismatch with the CPU")
    blended, quats = _good_frames(torch.device("cpu"))
    with pytest.raises(ValueError, match=r"quats: expected a tensor on cpu"):
        posed_frames(blended, quats.cuda())

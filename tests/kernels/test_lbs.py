"""skin_points: Warp kernels against the pure-torch reference, gradients, edge cases, bad inputs."""

from __future__ import annotations

import pytest
import torch

from monocloth_warp.kernels import reference, skin_points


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

"""sh_to_color against its torch reference and finite differences; bad inputs."""

from __future__ import annotations

import pytest
import torch

from monocloth_warp.kernels import reference as ref
from monocloth_warp.kernels import sh_to_color
from monocloth_warp.kernels.reference.splat import random_scene


def inputs(num: int, bases: int, channels: int, cams: int, seed: int = 0):
    gen = torch.Generator().manual_seed(seed)
    sh = 0.8 * torch.randn(num, bases, channels, generator=gen, dtype=torch.float64)
    scene = random_scene(num, cams, 16, 16, seed=seed)
    return sh, scene["means"], scene["viewmats"]


def evaluate(op, sh, means, viewmats, degree, dtype, device, cotangent):
    sh = sh.to(dtype=dtype, device=device).requires_grad_()
    means = means.to(dtype=dtype, device=device).requires_grad_()
    colors = op(sh, means, viewmats.to(dtype=dtype, device=device), degree)
    (colors * cotangent.to(dtype=dtype, device=device)).sum().backward()
    return colors.detach().double().cpu(), sh.grad.double().cpu(), means.grad.double().cpu()


@pytest.mark.parametrize("degree", [0, 1, 2, 3])
@pytest.mark.parametrize("channels", [1, 3])
def test_matches_reference(device, dtype, degree, channels):
    sh, means, viewmats = inputs(40, 16, channels, 3, seed=degree)
    cot = torch.randn(3, 40, channels, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    got = evaluate(sh_to_color, sh, means, viewmats, degree, dtype, device, cot)
    want = evaluate(ref.sh_to_color, sh, means, viewmats, degree, torch.float64, "cpu", cot)
    tol = 1e-12 if dtype == torch.float64 else 1e-5
    for name, g, w in zip(("colors", "v_sh", "v_means"), got, want, strict=True):
        torch.testing.assert_close(g, w, atol=tol, rtol=tol, msg=lambda m, name=name: f"{name}: {m}")
    assert (got[0] == 0).any() or degree == 0  # the clamp at zero is exercised


def test_gradcheck(device):
    sh, means, viewmats = inputs(5, 16, 2, 2, seed=3)
    sh = (0.2 * sh + 0.6).to(device).requires_grad_()  # colours well above the clamp at zero
    means = means.to(device).requires_grad_()
    viewmats = viewmats.to(device)
    assert torch.autograd.gradcheck(lambda s, m: sh_to_color(s, m, viewmats, 3), (sh, means), eps=1e-6, atol=1e-7)


def test_only_the_degree_bases_are_read(device):
    sh, means, viewmats = inputs(10, 16, 3, 1)
    low = sh_to_color(sh[:, :4].to(device), means.to(device), viewmats.to(device), 1)
    full = sh_to_color(sh.to(device), means.to(device), viewmats.to(device), 1)
    torch.testing.assert_close(low, full)


@pytest.mark.parametrize(
    ("change", "error", "message"),
    [
        (dict(degree=4), ValueError, r"degree: expected an int in \[0, 3\]"),
        (dict(degree=2.0), ValueError, "degree: expected an int"),
        (dict(sh=torch.zeros(6, 4, 3, dtype=torch.float64)), ValueError, "sh: degree 2 needs at least 9 bases"),
        (dict(sh=torch.zeros(5, 9, 3, dtype=torch.float64)), ValueError, "means: expected shape"),
        (dict(means=torch.zeros(6, 3, dtype=torch.float32)), TypeError, "means: expected dtype float64"),
        (dict(viewmats=torch.zeros(2, 3, 4, dtype=torch.float64)), ValueError, "viewmats: expected shape"),
    ],
)
def test_bad_inputs(change, error, message):
    args = (
        dict(
            sh=torch.zeros(6, 9, 3, dtype=torch.float64),
            means=torch.zeros(6, 3, dtype=torch.float64),
            viewmats=torch.eye(4, dtype=torch.float64)[None],
            degree=2,
        )
        | change
    )
    with pytest.raises(error, match=message):
        sh_to_color(**args)

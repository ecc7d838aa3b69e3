"""Every op gives the same values and gradients for inputs in any memory layout.

A dense but permuted tensor (e.g. the transpose of a contiguous one, as a GRU or a ``transpose`` in the
caller produces) is not contiguous, yet ``torch.empty_like`` would copy its strides; an output buffer
allocated that way is silently left unwritten once the bridge hands the kernel a contiguous copy.
These tests feed each op permuted views and compare with contiguous inputs.
"""

from __future__ import annotations

import pytest
import torch

from monocloth_warp import kernels as K
from monocloth_warp.kernels.reference.splat import random_scene


def permuted(t: torch.Tensor) -> torch.Tensor:
    """The same values, dense, with the first and last dimensions' strides swapped (not contiguous)."""
    out = t.transpose(0, -1).contiguous().transpose(0, -1)
    assert t.dim() < 2 or min(t.shape[0], t.shape[-1]) < 2 or not out.is_contiguous()
    return out


def check_same(fn, inputs: dict[str, torch.Tensor], grad_names: list[str]) -> None:
    results = []
    for transform in (lambda t: t.clone(), permuted):
        leaves = {k: transform(v) for k, v in inputs.items()}
        for name in grad_names:
            leaves[name].requires_grad_()
        outs = fn(**leaves)
        outs = [o for o in (outs if isinstance(outs, tuple) else (outs,)) if isinstance(o, torch.Tensor)]
        gen = torch.Generator().manual_seed(3)
        loss = sum((o * torch.randn(o.shape, generator=gen, dtype=o.dtype).to(o.device)).sum() for o in outs)
        grads = torch.autograd.grad(loss, [leaves[n] for n in grad_names])
        results.append(([o.detach() for o in outs], grads))
    (outs_a, grads_a), (outs_b, grads_b) = results
    for a, b in zip(outs_a, outs_b, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-10)
    for name, a, b in zip(grad_names, grads_a, grads_b, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-10, msg=lambda m, name=name: f"grad {name}: {m}")


def rnd(gen, *shape):
    return torch.randn(shape, generator=gen, dtype=torch.float64)


def test_skin_points(device, gen):
    transforms = torch.eye(4, dtype=torch.float64).repeat(3, 5, 1, 1) + 0.2 * rnd(gen, 3, 5, 4, 4)
    inputs = {
        "points": rnd(gen, 3, 7, 3),
        "bone_transforms": transforms,
        "skin_weights": torch.rand(7, 4, generator=gen, dtype=torch.float64),
    }
    indices = torch.randint(0, 5, (7, 4), generator=gen).to(device)
    inputs = {k: v.to(device) for k, v in inputs.items()}
    check_same(lambda **kw: K.skin_points(**kw, skin_indices=indices), inputs, list(inputs))


def test_graph_ops(device, gen):
    edges = torch.tensor([[0, 1], [1, 2], [2, 3], [3, 0], [1, 3]], device=device)
    index = torch.tensor([0, 2, 2, 3, 1], device=device)
    x = rnd(gen, 4, 3).to(device)
    w = torch.rand(5, generator=gen, dtype=torch.float64).to(device)
    check_same(lambda x: K.gather_rows(x, index), {"x": x}, ["x"])
    check_same(lambda src: K.scatter_add_rows(src, index, 4), {"src": rnd(gen, 5, 3).to(device)}, ["src"])
    check_same(lambda x, w: K.gcn_aggregate(x, edges, w[:, 0]), {"x": x, "w": w[:, None].expand(5, 2)}, ["x", "w"])


def test_rasterize_and_sh(device):
    scene = random_scene(40, 2, 20, 17, 3, seed=5, device=device)
    names = ["means", "quats", "scales", "features", "backgrounds"]
    fixed = {k: v for k, v in scene.items() if k not in names}
    check_same(lambda **kw: K.rasterize_gaussians(**kw, **fixed)[:3], {k: scene[k] for k in names}, names)
    sh = torch.randn(40, 4, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(1)).to(device)
    check_same(
        lambda sh, means: K.sh_to_color(sh, means, scene["viewmats"], 1),
        {"sh": sh, "means": scene["means"]},
        ["sh", "means"],
    )


@pytest.mark.parametrize("energy", ["stretch_energy", "dihedral_bending_energy", "cotangent_bending_energy"])
def test_cloth_energies(energy, device, gen):
    grid = torch.stack(torch.meshgrid(torch.arange(4.0), torch.arange(3.0), indexing="ij"), -1).reshape(-1, 2)
    rest = torch.cat([grid, torch.zeros(12, 1)], 1).double().to(device)
    quads = [(i * 3 + j, (i + 1) * 3 + j, i * 3 + j + 1) for i in range(3) for j in range(2)]
    quads += [((i + 1) * 3 + j, (i + 1) * 3 + j + 1, i * 3 + j + 1) for i in range(3) for j in range(2)]
    faces = torch.tensor(quads, device=device)
    positions = rest + 0.1 * rnd(gen, 12, 3).to(device)
    fn = getattr(K, energy)
    check_same(lambda positions: fn(positions, faces, rest), {"positions": positions}, ["positions"])


def test_a_device_without_an_index_is_the_current_one(device):
    # torch.device("cuda") has no index: ops (and `--device cuda` on the command line) must run on
    # torch's current CUDA device instead of failing inside Warp's device lookup.
    from monocloth_warp.kernels.bridge import warp_device

    bare = torch.device(device.type)
    assert warp_device(bare) == warp_device(torch.device(device.type, 0) if device.type == "cuda" else device)
    scene = random_scene(10, 1, 16, 16, seed=1)
    scene = {k: v.to(bare) if torch.is_tensor(v) else v for k, v in scene.items()}
    render, _, _, _ = K.rasterize_gaussians(**scene)
    assert render.device.type == device.type

"""LPIPS from weight files written here (never downloaded): loading, key and shape checks, clear
errors, the unavailable path, and the forward pass against an independent functional version."""

from __future__ import annotations

import importlib.util

import pytest
import torch
import torch.nn.functional as F

from monocloth_warp.metrics import LPIPS, find_lpips_weights, load_lpips
from monocloth_warp.metrics.lpips import ALEXNET_FILE

# torchvision AlexNet's features: (key index, out channels, in channels, kernel, stride, padding).
CONVS = ((0, 64, 3, 11, 4, 2), (3, 192, 64, 5, 1, 2), (6, 384, 192, 3, 1, 1), (8, 256, 384, 3, 1, 1),
         (10, 256, 256, 3, 1, 1))  # fmt: skip
LIN_CHANNELS = (64, 192, 384, 256, 256)


def _backbone_state(gen):
    state = {}
    for k, out_c, in_c, size, _, _ in CONVS:
        fan_in = in_c * size * size
        state[f"features.{k}.weight"] = torch.randn(out_c, in_c, size, size, generator=gen) * (2 / fan_in) ** 0.5
        state[f"features.{k}.bias"] = 0.01 * torch.randn(out_c, generator=gen)
    state["classifier.1.weight"] = torch.randn(4, 8, generator=gen)  # ignored, like the real 4096×9216 one
    return state


def _linear_state(gen, channels=LIN_CHANNELS):
    return {f"lin{i}.model.1.weight": torch.rand(1, c, 1, 1, generator=gen) for i, c in enumerate(channels)}


@pytest.fixture
def weight_files(tmp_path, gen):
    backbone, linear = tmp_path / ALEXNET_FILE, tmp_path / "alex.pth"
    torch.save(_backbone_state(gen), backbone)
    torch.save(_linear_state(gen), linear)
    return backbone, linear


def _reference(backbone, linear, x, y):
    """LPIPS v0.1 spelled out with functional ops straight from the two state dicts."""
    shift = torch.tensor([-0.030, -0.088, -0.188])[None, :, None, None]
    scale = torch.tensor([0.458, 0.448, 0.450])[None, :, None, None]

    def taps(z):
        z = (2 * z - 1 - shift) / scale
        out = []
        for j, (k, _, _, _, stride, pad) in enumerate(CONVS):
            if j in (1, 2):
                z = F.max_pool2d(z, 3, 2)
            z = F.relu(F.conv2d(z, backbone[f"features.{k}.weight"], backbone[f"features.{k}.bias"], stride, pad))
            out.append(z)
        return out

    total = 0.0
    for i, (fx, fy) in enumerate(zip(taps(x), taps(y), strict=True)):
        nx = fx / (fx.norm(dim=1, keepdim=True) + 1e-10)
        ny = fy / (fy.norm(dim=1, keepdim=True) + 1e-10)
        w = linear[f"lin{i}.model.1.weight"][0, :, 0, 0]
        total = total + ((nx - ny) ** 2 * w[None, :, None, None]).sum(1).mean(dim=(1, 2))
    return total


def test_forward_matches_functional_reference(weight_files, device, gen):
    model, reason = load_lpips(*weight_files, device=device)
    assert reason is None and isinstance(model, LPIPS)
    x = torch.rand(2, 3, 40, 48, generator=gen)
    y = (x + 0.2 * torch.randn(x.shape, generator=gen)).clamp(0, 1)
    ours = model(x.to(device), y.to(device))
    assert ours.shape == (2,) and ours.device == device
    backbone, linear = (torch.load(p, weights_only=True) for p in weight_files)
    ref = _reference(backbone, linear, x, y)
    assert torch.allclose(ours.cpu(), ref, rtol=1e-4, atol=1e-6)
    assert (ours > 0).all()


def test_identical_images_deterministic_and_differentiable(weight_files, gen):
    model, _ = load_lpips(*weight_files)
    x = torch.rand(1, 36, 36, 3, generator=gen, dtype=torch.float64)  # channels-last, float64 in → out
    y = torch.rand(1, 36, 36, 3, generator=gen, dtype=torch.float64)
    assert model(x, x).item() == 0.0
    first, second = model(x, y), model(x, y)
    assert torch.equal(first, second) and first.dtype == torch.float64
    assert torch.allclose(model(y, x), first)  # symmetric
    again, _ = load_lpips(*weight_files)
    assert torch.equal(again(x, y), first)  # same files, same network
    y.requires_grad_(True)
    model(x, y).sum().backward()
    assert torch.isfinite(y.grad).all() and y.grad.abs().sum() > 0
    assert all(not p.requires_grad for p in model.parameters())


def test_found_in_torch_home_and_lpips_package(tmp_path, gen, monkeypatch):
    checkpoints = tmp_path / "torch" / "hub" / "checkpoints"
    checkpoints.mkdir(parents=True)
    torch.save(_backbone_state(gen), checkpoints / ALEXNET_FILE)
    package = tmp_path / "site" / "lpips"
    (package / "weights" / "v0.1").mkdir(parents=True)
    (package / "__init__.py").write_text("raise RuntimeError('lpips must not be imported')\n")
    torch.save(_linear_state(gen), package / "weights" / "v0.1" / "alex.pth")
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch"))
    monkeypatch.syspath_prepend(str(tmp_path / "site"))
    importlib.invalidate_caches()
    weights = find_lpips_weights()
    assert weights.backbone == checkpoints / ALEXNET_FILE
    assert weights.linear == package / "weights" / "v0.1" / "alex.pth"
    model, reason = load_lpips()
    assert reason is None and model is not None


def test_unavailable_gives_reason_not_random_weights(tmp_path, weight_files, monkeypatch):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "empty"))
    model, reason = load_lpips(linear=weight_files[1])
    assert model is None and ALEXNET_FILE in reason and "unavailable" in reason
    real_find_spec = importlib.util.find_spec

    def no_lpips(name, *args):
        return None if name == "lpips" else real_find_spec(name, *args)

    monkeypatch.setattr(importlib.util, "find_spec", no_lpips)
    model, reason = load_lpips(backbone=weight_files[0])
    assert model is None and "linear weights" in reason
    with pytest.raises(FileNotFoundError, match="backbone weights"):
        load_lpips(backbone=tmp_path / "nope.pth")


def test_wrong_files_are_named(tmp_path, weight_files, gen):
    backbone, linear = weight_files
    vgg_linear = tmp_path / "vgg.pth"
    torch.save(_linear_state(gen, (64, 128, 256, 512, 512)), vgg_linear)
    with pytest.raises(ValueError, match=r"vgg\.pth: not LPIPS v0\.1 AlexNet linear weights"):
        load_lpips(backbone, vgg_linear)
    with pytest.raises(ValueError, match="not torchvision AlexNet weights"):
        load_lpips(linear, linear)  # linear layers given as the backbone: no features.* keys
    truncated = dict(_backbone_state(gen))
    del truncated["features.10.bias"]
    torch.save(truncated, tmp_path / "truncated.pth")
    with pytest.raises(ValueError, match=r"truncated\.pth.*features\.10\.bias"):
        load_lpips(tmp_path / "truncated.pth", linear)
    garbage = tmp_path / "garbage.pth"
    garbage.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match=r"garbage\.pth: not a readable torch state dict"):
        load_lpips(garbage, linear)
    torch.save(torch.zeros(3), tmp_path / "tensor.pth")
    with pytest.raises(ValueError, match="expected a state dict"):
        load_lpips(backbone, tmp_path / "tensor.pth")


def test_small_images_rejected(weight_files):
    model, _ = load_lpips(*weight_files)
    with pytest.raises(ValueError, match="at least 31"):
        model(torch.rand(1, 3, 24, 24), torch.rand(1, 3, 24, 24))

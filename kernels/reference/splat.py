"""Reference Gaussian splatting in plain torch (see ``monocloth_warp.kernels.splat`` for the contract).

Every pixel is composited against *all* visible Gaussians of its camera, sorted by depth, with the
same cut-offs and termination rule as the tiled kernels; gradients come from torch's autograd. Pixels
are processed in chunks of about ``_PAIRS_PER_CHUNK`` pixel–Gaussian pairs, each recomputed in the
backward pass (activation checkpointing), so memory stays bounded in both passes. For tests and
benchmarks only: it is slow.
"""

from __future__ import annotations

import math

import torch
from torch.utils.checkpoint import checkpoint

from ..splat_project import ALPHA_THRESHOLD, EPS2D, TILE_SIZE
from ..splat_raster import ALPHA_MAX, TRANSMITTANCE_MIN

_PAIRS_PER_CHUNK = 1 << 21


def _rotation(quats: torch.Tensor) -> torch.Tensor:
    w, x, y, z = (quats / quats.norm(dim=-1, keepdim=True)).unbind(-1)
    rows = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    return torch.stack([torch.stack(r, dim=-1) for r in rows], dim=-2)


def project_gaussians(means, quats, scales, opacities, viewmats, Ks, width, height, near, far):
    """EWA projection: ``means2d [C,N,2], conics [C,N,3], depths [C,N], radii [C,N,2] int32, valid [C,N]``."""
    rot = _rotation(quats)
    m = rot * scales[:, None, :]
    cov = m @ m.transpose(-1, -2)  # [N, 3, 3]
    rot_c = viewmats[:, None, :3, :3]  # [C, 1, 3, 3]
    p = (rot_c @ means[None, :, :, None])[..., 0] + viewmats[:, None, :3, 3]  # [C, N, 3]
    cov_c = rot_c @ cov[None] @ rot_c.transpose(-1, -2)
    x, y, z = p.unbind(-1)
    valid = (z >= near) & (z <= far) & (opacities >= ALPHA_THRESHOLD)[None]
    z = torch.where(valid, z, torch.ones_like(z))  # keep culled entries finite so no NaN reaches a gradient
    fx, fy = Ks[:, 0, 0, None], Ks[:, 1, 1, None]
    cx, cy = Ks[:, 0, 2, None], Ks[:, 1, 2, None]
    tan_x, tan_y = 0.5 * width / fx, 0.5 * height / fy
    uc = torch.clamp(x / z, min=-(cx / fx + 0.3 * tan_x), max=(width - cx) / fx + 0.3 * tan_x)
    vc = torch.clamp(y / z, min=-(cy / fy + 0.3 * tan_y), max=(height - cy) / fy + 0.3 * tan_y)
    zero = torch.zeros_like(z)
    jac = torch.stack([fx / z, zero, -fx * uc / z, zero, fy / z, -fy * vc / z], dim=-1).reshape(*z.shape, 2, 3)
    cov2 = jac @ cov_c @ jac.transpose(-1, -2) + EPS2D * torch.eye(2, dtype=means.dtype, device=means.device)
    a, b, c = cov2[..., 0, 0], cov2[..., 0, 1], cov2[..., 1, 1]
    det = a * c - b * b
    valid = valid & (det > 0)
    det = torch.where(valid, det, torch.ones_like(det))
    conics = torch.stack([c / det, -b / det, a / det], dim=-1)
    extend = torch.sqrt(2 * torch.log(opacities.clamp_min(ALPHA_THRESHOLD) / ALPHA_THRESHOLD)).clamp_max(3.33)
    half_widths = torch.stack([a, c], dim=-1).clamp_min(0).sqrt() * extend[None, :, None]
    radii = torch.ceil(half_widths.detach())
    means2d = torch.stack([fx * x / z + cx, fy * y / z + cy], dim=-1)
    mx, my = means2d.detach().unbind(-1)
    rx, ry = radii.unbind(-1)
    valid = valid & ((rx > 0) | (ry > 0))
    valid = valid & (mx + rx > 0) & (mx - rx < width) & (my + ry > 0) & (my - ry < height)
    radii = torch.where(valid[..., None], radii, torch.zeros_like(radii)).to(torch.int32)
    keep = valid[..., None].to(means.dtype)
    return means2d * keep, conics * keep, torch.where(valid, z, zero), radii, valid


def _tile_count(means2d: torch.Tensor, radii: torch.Tensor, width: int, height: int) -> int:
    tiles_x, tiles_y = math.ceil(width / TILE_SIZE), math.ceil(height / TILE_SIZE)
    m, r = means2d.detach(), radii.to(means2d.dtype)
    span = []
    for axis, tiles in ((0, tiles_x), (1, tiles_y)):
        lo = torch.floor((m[..., axis] - r[..., axis]) / TILE_SIZE).clamp(0, tiles)
        hi = (torch.floor((m[..., axis] + r[..., axis]) / TILE_SIZE) + 1).clamp(0, tiles)
        span.append(hi - lo)
    visible = (radii > 0).any(-1)
    return int((span[0] * span[1] * visible).sum())


def _composite(means2d, conics, opacities, depths, features, pixels):
    """Composite ``pixels [P, 2]`` against Gaussians already sorted by depth: weights [P, G]."""
    d = means2d[None, :, :] - pixels[:, None, :]
    a, b, c = conics.unbind(-1)
    sigma = 0.5 * (a * d[..., 0] ** 2 + c * d[..., 1] ** 2) + b * d[..., 0] * d[..., 1]
    alpha = torch.clamp_max(opacities * torch.exp(-sigma), ALPHA_MAX)
    alpha = torch.where((sigma >= 0) & (alpha >= ALPHA_THRESHOLD), alpha, torch.zeros_like(alpha))
    # Stop before the first Gaussian that would bring T below the threshold; T only falls, so the
    # kept Gaussians are a prefix of each pixel's list.
    kept = torch.cumprod(1 - alpha.detach(), dim=1) >= TRANSMITTANCE_MIN
    alpha = alpha * kept
    trans = torch.cumprod(1 - alpha, dim=1)
    before = torch.cat([torch.ones_like(trans[:, :1]), trans[:, :-1]], dim=1)
    weights = alpha * before
    return weights @ features, weights @ depths, trans[:, -1] if trans.shape[1] else torch.ones_like(pixels[:, 0])


def _chunk(*args):
    # With autograd on, recompute each chunk in the backward pass so memory stays one chunk's worth.
    if torch.is_grad_enabled() and any(a.requires_grad for a in args):
        return checkpoint(_composite, *args, use_reentrant=False)
    return _composite(*args)


def rasterize_gaussians(
    means: torch.Tensor,
    quats: torch.Tensor,
    scales: torch.Tensor,
    opacities: torch.Tensor,
    features: torch.Tensor,
    viewmats: torch.Tensor,
    Ks: torch.Tensor,
    width: int,
    height: int,
    backgrounds: torch.Tensor | None = None,
    near: float = 0.01,
    far: float = 1e4,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, dict]:
    """Same contract as :func:`monocloth_warp.kernels.rasterize_gaussians`, dense and in plain torch."""
    means2d, conics, depths, radii, valid = project_gaussians(
        means, quats, scales, opacities, viewmats, Ks, width, height, near, far
    )
    dtype, device = means.dtype, means.device
    ys, xs = torch.meshgrid(
        torch.arange(height, dtype=dtype, device=device) + 0.5,
        torch.arange(width, dtype=dtype, device=device) + 0.5,
        indexing="ij",
    )
    pixels = torch.stack([xs, ys], dim=-1).reshape(-1, 2)
    renders, alphas, depth_accs = [], [], []
    for cam in range(viewmats.shape[0]):
        idx = torch.nonzero(valid[cam]).squeeze(-1)
        idx = idx[torch.argsort(depths[cam, idx].detach(), stable=True)]
        args = (means2d[cam, idx], conics[cam, idx], opacities[idx], depths[cam, idx], features[idx])
        chunk = max(1, _PAIRS_PER_CHUNK // max(1, idx.numel()))
        parts = [_chunk(*args, pixels[i : i + chunk]) for i in range(0, pixels.shape[0], chunk)]
        feat = torch.cat([p[0] for p in parts])
        trans = torch.cat([p[2] for p in parts])
        if backgrounds is not None:
            feat = feat + trans[:, None] * backgrounds[cam]
        renders.append(feat.reshape(height, width, -1))
        alphas.append((1 - trans).reshape(height, width, 1))
        depth_accs.append(torch.cat([p[1] for p in parts]).reshape(height, width, 1))
    render, alpha, depth_acc = torch.stack(renders), torch.stack(alphas), torch.stack(depth_accs)
    depth = depth_acc / alpha.clamp_min(1e-10)
    meta = {
        "radii": radii,
        "means2d": means2d,
        "depths": depths,
        "conics": conics,
        "num_intersections": _tile_count(means2d, radii, width, height),
    }
    return render, alpha, depth, meta


def look_at(eye: torch.Tensor, target: torch.Tensor, up: torch.Tensor) -> torch.Tensor:
    """World→camera ``[4, 4]`` OpenCV view matrix (x right, y down, z toward ``target``)."""
    forward = torch.nn.functional.normalize(target - eye, dim=0)
    right = torch.nn.functional.normalize(torch.linalg.cross(forward, up), dim=0)
    down = torch.linalg.cross(forward, right)
    view = torch.eye(4, dtype=eye.dtype)
    view[:3, :3] = torch.stack([right, down, forward])
    view[:3, 3] = -view[:3, :3] @ eye
    return view


def random_scene(
    num_gaussians: int,
    num_cameras: int,
    width: int,
    height: int,
    num_channels: int = 3,
    *,
    seed: int = 0,
    dtype: torch.dtype = torch.float64,
    device: torch.device | str = "cpu",
    scale: float = 1.0,
) -> dict:
    """A reproducible scene of Gaussians in the cube [-1, 1]³ seen by cameras on a circle of radius 4.

    Scales are log-uniform around ``scale · 0.5 / N^(1/3)`` (so the screen coverage stays similar as N
    grows), opacities uniform in [0.05, 0.95] (below both 3DGS's and gsplat's α clamps), features
    uniform in [0, 1], focal length equal to the image width (a 53° horizontal field of view).

    Returns the keyword arguments of ``rasterize_gaussians`` (tensors drawn on the CPU with a seeded
    generator, then moved, so a scene is the same on every device).
    """
    gen = torch.Generator().manual_seed(seed)
    n = num_gaussians
    size = scale * 0.5 / max(n, 1) ** (1 / 3)
    log_scales = torch.empty(n, 3, dtype=torch.float64).uniform_(-0.7, 0.7, generator=gen)
    eyes = []
    for c in range(num_cameras):
        angle = 2 * math.pi * c / num_cameras + 0.3
        eyes.append(torch.tensor([4 * math.sin(angle), 0.4 + 0.1 * c, 4 * math.cos(angle)], dtype=torch.float64))
    up = torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64)
    target = torch.zeros(3, dtype=torch.float64)
    k = torch.tensor([[width, 0.0, width / 2], [0.0, width, height / 2], [0.0, 0.0, 1.0]], dtype=torch.float64)
    scene = {
        "means": torch.rand(n, 3, generator=gen, dtype=torch.float64) * 2 - 1,
        "quats": torch.randn(n, 4, generator=gen, dtype=torch.float64),
        "scales": size * torch.exp(log_scales),
        "opacities": 0.05 + 0.9 * torch.rand(n, generator=gen, dtype=torch.float64),
        "features": torch.rand(n, num_channels, generator=gen, dtype=torch.float64),
        "viewmats": torch.stack([look_at(e, target, up) for e in eyes]),
        "Ks": k.expand(num_cameras, 3, 3).clone(),
        "backgrounds": torch.rand(num_cameras, num_channels, generator=gen, dtype=torch.float64),
    }
    scene = {key: v.to(dtype=dtype, device=device) for key, v in scene.items()}
    scene.update(width=width, height=height)
    return scene

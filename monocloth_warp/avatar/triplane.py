"""Canonical features from a triplane (the paper's static-reconstruction branch).

Three axis-aligned feature planes (xy, xz, yz), each ``C × R × R``; a canonical point's feature is the
concatenation of the three bilinear samples, so ``C = 32`` gives the paper's 96-d ``feat_cano``. For a
single subject the planes are learned directly; the paper's multi-subject stage decodes them from a
64-d identity code (:class:`LatentDecoder`; an avatar with ``latent_dim > 0`` adds its decoded
features to its own planes, which then start at zero).
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F


class Triplane(nn.Module):
    """Learned planes over an axis-aligned box of the canonical space.

    Args:
        bounds_min, bounds_max: ``[3]`` corners of the box the planes span (metres, canonical frame);
            points outside are clamped to the border.
        channels: features per plane (the output has ``3 · channels``).
        resolution: samples along each side of a plane.
    """

    def __init__(self, bounds_min: torch.Tensor, bounds_max: torch.Tensor, channels: int = 32, resolution: int = 128):
        super().__init__()
        if not torch.all(bounds_max > bounds_min):
            raise ValueError(f"bounds: expected bounds_max > bounds_min, got {bounds_min} and {bounds_max}")
        self.register_buffer("bounds_min", bounds_min.detach().float().clone())
        self.register_buffer("bounds_max", bounds_max.detach().float().clone())
        self.planes = nn.Parameter(0.1 * torch.randn(3, channels, resolution, resolution))

    @property
    def out_features(self) -> int:
        return 3 * self.planes.shape[1]

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        """``points [N, 3]`` canonical positions → ``[N, 3·C]`` features (same dtype as the planes)."""
        return sample_planes(self.planes, points, self.bounds_min, self.bounds_max)


def sample_planes(planes: torch.Tensor, points: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor) -> torch.Tensor:
    """Bilinear samples of ``planes [3, C, R, R]`` (xy, xz, yz over the box ``lo, hi [3]``) at
    ``points [N, 3]`` → ``[N, 3·C]`` (the planes' dtype); points outside are clamped to the border."""
    unit = (points - lo) / (hi - lo) * 2.0 - 1.0
    unit = unit.clamp(-1.0, 1.0).to(planes.dtype)
    # grid_sample's grid is (x, y) = (width, height) coordinates in [-1, 1].
    coords = torch.stack([unit[:, [0, 1]], unit[:, [0, 2]], unit[:, [1, 2]]])  # [3, N, 2]
    sampled = F.grid_sample(planes, coords[:, :, None], mode="bilinear", align_corners=True)
    return sampled[..., 0].permute(2, 0, 1).reshape(points.shape[0], -1)  # [N, 3C]


class LatentDecoder(nn.Module):
    """The shared decoder ``D_φ`` of the paper's two-stage strategy: a subject's latent code
    ``z [L]`` → a coarse triplane ``[3, C, r, r]`` (one linear layer), sampled like :class:`Triplane`
    over the subject's own canonical box, so the same code gives the same feature at the same
    relative place of bodies of different sizes.

    Args:
        latent_dim: ``L`` (the paper's 64).
        channels: features per plane (as the avatar's :class:`Triplane`).
        resolution: ``r``, samples along each side of a decoded plane.
    """

    def __init__(self, latent_dim: int, channels: int, resolution: int):
        super().__init__()
        self.shape = (3, channels, resolution, resolution)
        self.linear = nn.Linear(latent_dim, 3 * channels * resolution * resolution)

    def forward(self, latent: torch.Tensor, points: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor) -> torch.Tensor:
        """``latent [L]``, ``points [N, 3]`` in the box ``lo, hi [3]`` → features ``[N, 3·C]``."""
        return sample_planes(self.linear(latent).reshape(self.shape), points, lo, hi)

"""Canonical features from a triplane (the paper's static-reconstruction branch).

Three axis-aligned feature planes (xy, xz, yz), each ``C × R × R``; a canonical point's feature is the
concatenation of the three bilinear samples, so ``C = 32`` gives the paper's 96-d ``feat_cano``. For a
single subject the planes are learned directly; the paper's multi-subject stage decodes them from a
64-d identity code, which a :class:`Triplane` can stand in for once such a decoder is trained.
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
        unit = (points - self.bounds_min) / (self.bounds_max - self.bounds_min) * 2.0 - 1.0
        unit = unit.clamp(-1.0, 1.0).to(self.planes.dtype)
        # grid_sample's grid is (x, y) = (width, height) coordinates in [-1, 1].
        coords = torch.stack([unit[:, [0, 1]], unit[:, [0, 2]], unit[:, [1, 2]]])  # [3, N, 2]
        sampled = F.grid_sample(self.planes, coords[:, :, None], mode="bilinear", align_corners=True)
        return sampled[..., 0].permute(2, 0, 1).reshape(points.shape[0], -1)  # [N, 3C]

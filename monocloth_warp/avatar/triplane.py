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
from torch.autograd.function import once_differentiable
from torch.nn import functional as F

from monocloth_warp.kernels.graph import sparse_csr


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
        # The learned tensor is the planes channel-last, ``texels [3, R, R, C]`` (:attr:`planes` is its
        # ``[3, C, R, R]`` view, the state dict's and the avatar file's): a plane's texels are rows of C
        # features, the layout of the CPU path's sparse product, so neither that product nor its gradient
        # copies the planes into another order, and the optimizer steps a contiguous tensor.
        planes = 0.1 * torch.randn(3, channels, resolution, resolution)
        self.texels = nn.Parameter(planes.permute(0, 2, 3, 1).contiguous())
        self._matrix: tuple | None = None  # (points, their versions, bilinear_matrix, its transpose): forward()

    def __getstate__(self) -> dict:
        """Copies and pickles leave the sampling matrix behind (it is rebuilt on the next call; torch
        can neither deep-copy nor pickle a sparse CSR tensor's storage)."""
        state = super().__getstate__()
        state["_matrix"] = None
        return state

    @property
    def planes(self) -> torch.Tensor:
        """``[3, C, R, R]``: the xy, xz and yz planes (a view of :attr:`texels`; writes go through)."""
        return self.texels.permute(0, 3, 1, 2)

    def _save_to_state_dict(self, destination, prefix, keep_vars) -> None:
        super()._save_to_state_dict(destination, prefix, keep_vars)
        destination[prefix + "planes"] = destination.pop(prefix + "texels").permute(0, 3, 1, 2)

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs) -> None:
        key = prefix + "planes"
        if key in state_dict:  # the file's [3, C, R, R] as the texels it views
            planes = state_dict.pop(key)
            state_dict[prefix + "texels"] = planes.permute(0, 2, 3, 1) if planes.dim() == 4 else planes
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    @property
    def out_features(self) -> int:
        return 3 * self.texels.shape[-1]

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        """``points [N, 3]`` canonical positions → ``[N, 3·C]`` features (same dtype as the planes).

        :func:`sample_planes`' bilinear samples are a fixed linear map of the planes for fixed points (the
        template's vertices, every step of a fit): on the CPU that map is kept as a sparse matrix
        (:func:`bilinear_matrix`, rebuilt when the points or the box change) and applied as one product,
        whose backward is the product with its transpose, instead of ``grid_sample`` and its backward."""
        if points.device.type != "cpu" or points.requires_grad:
            return sample_planes(self.planes, points, self.bounds_min, self.bounds_max)
        key = (points._version, self.bounds_min._version, self.bounds_max._version, self.texels.dtype)
        if self._matrix is None or self._matrix[0] is not points or self._matrix[1] != key:
            matrix = bilinear_matrix(points, self.bounds_min, self.bounds_max, self.texels.shape[1], self.texels.dtype)
            self._matrix = (points, key, matrix, sparse_csr(matrix.t()))
        _, _, matrix, transposed = self._matrix
        return _PlaneProduct.apply(self.texels, matrix, transposed)


def sample_planes(planes: torch.Tensor, points: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor) -> torch.Tensor:
    """Bilinear samples of ``planes [3, C, R, R]`` (xy, xz, yz over the box ``lo, hi [3]``) at
    ``points [N, 3]`` → ``[N, 3·C]`` (the planes' dtype); points outside are clamped to the border."""
    unit = (points - lo) / (hi - lo) * 2.0 - 1.0
    unit = unit.clamp(-1.0, 1.0).to(planes.dtype)
    # grid_sample's grid is (x, y) = (width, height) coordinates in [-1, 1].
    coords = torch.stack([unit[:, [0, 1]], unit[:, [0, 2]], unit[:, [1, 2]]])  # [3, N, 2]
    sampled = F.grid_sample(planes, coords[:, :, None], mode="bilinear", align_corners=True)
    return sampled[..., 0].permute(2, 0, 1).reshape(points.shape[0], -1)  # [N, 3C]


def bilinear_matrix(points: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor, resolution: int, dtype: torch.dtype):
    """:func:`sample_planes` as a matrix: sparse CSR ``[3·N, 3·R²]`` (4 entries a row; row ``3·n + p`` samples
    plane ``p`` at point ``n``) with ``sample_planes(planes, points, lo, hi)[n, p·C + c] = (M @ X)[3·n + p, c]``
    for ``X = planes.permute(0, 2, 3, 1).reshape(3·R², C)``, so ``(M @ X).reshape(N, 3·C)`` is the features:
    ``grid_sample``'s bilinear weights (``align_corners=True``, the points clamped to the box) of
    ``points [N, 3]``, in ``dtype``."""
    num = points.shape[0]
    unit = ((points - lo) / (hi - lo) * 2.0 - 1.0).clamp(-1.0, 1.0).to(dtype)
    coords = torch.stack([unit[:, [0, 1]], unit[:, [0, 2]], unit[:, [1, 2]]])  # [3, N, 2] (width, height)
    pixel = (coords + 1.0) / 2.0 * (resolution - 1)
    low = pixel.floor().clamp(max=resolution - 1)
    frac = pixel - low  # 0 at the far border, where the upper corner (clamped to it) then weighs nothing
    low = low.long()
    high = (low + 1).clamp(max=resolution - 1)
    (x0, y0), (x1, y1) = low.unbind(-1), high.unbind(-1)
    fx, fy = frac.unbind(-1)
    plane = torch.arange(3, device=points.device)[:, None] * resolution * resolution
    columns = torch.stack([y0 * resolution + x0, y0 * resolution + x1, y1 * resolution + x0, y1 * resolution + x1], -1)
    weights = torch.stack([(1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy], -1)  # [3, N, 4]
    rows = 3 * torch.arange(num, device=points.device) + torch.arange(3, device=points.device)[:, None]  # [3, N]
    index = torch.stack([rows[..., None].expand(-1, -1, 4).reshape(-1), (columns + plane[..., None]).reshape(-1)])
    size = (3 * num, 3 * resolution * resolution)
    return sparse_csr(torch.sparse_coo_tensor(index, weights.reshape(-1), size, check_invariants=True).coalesce())


class _PlaneProduct(torch.autograd.Function):
    """``texels [3, R, R, C]`` (the planes channel-last) → ``[N, 3·C]`` through a :func:`bilinear_matrix` and
    its transpose; each texel is a row of the product's operand (no copy of contiguous texels)."""

    @staticmethod
    def forward(ctx, texels, matrix, transposed):
        ctx.transposed, ctx.shape = transposed, texels.shape
        channels = texels.shape[-1]
        return (matrix @ texels.reshape(-1, channels)).reshape(-1, 3 * channels)  # [3·N, C] → [N, 3·C]

    @staticmethod
    @once_differentiable
    def backward(ctx, v_out):
        v_x = ctx.transposed @ v_out.reshape(-1, ctx.shape[-1])  # [3·R², C]
        return v_x.reshape(ctx.shape), None, None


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

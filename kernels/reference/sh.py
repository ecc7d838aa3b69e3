"""Reference spherical-harmonic colours in plain torch (see ``monocloth_warp.kernels.sh`` for the contract)."""

from __future__ import annotations

import torch

from ..sh import C0, C1, C2, C3


def _basis(d: torch.Tensor) -> torch.Tensor:
    x, y, z = d.unbind(-1)
    xx, yy, zz = x * x, y * y, z * z
    return torch.stack(
        [
            torch.full_like(x, C0),
            -C1 * y,
            C1 * z,
            -C1 * x,
            C2[0] * x * y,
            C2[1] * y * z,
            C2[2] * (2 * zz - xx - yy),
            C2[3] * x * z,
            C2[4] * (xx - yy),
            C3[0] * y * (3 * xx - yy),
            C3[1] * x * y * z,
            C3[2] * y * (4 * zz - xx - yy),
            C3[3] * z * (2 * zz - 3 * xx - 3 * yy),
            C3[4] * x * (4 * zz - xx - yy),
            C3[5] * z * (xx - yy),
            C3[6] * x * (xx - 3 * yy),
        ],
        dim=-1,
    )


def sh_to_color(sh: torch.Tensor, means: torch.Tensor, viewmats: torch.Tensor, degree: int) -> torch.Tensor:
    """Same contract as :func:`monocloth_warp.kernels.sh_to_color`, in plain torch ops."""
    num_bases = (degree + 1) ** 2
    rot, t = viewmats[:, :3, :3], viewmats[:, :3, 3]
    centres = -(rot.transpose(-1, -2) @ t[..., None])[..., 0]  # [C, 3]
    dirs = torch.nn.functional.normalize(means[None] - centres[:, None], dim=-1)  # [C, N, 3]
    y = _basis(dirs)[..., :num_bases]  # [C, N, B]
    return torch.clamp_min(0.5 + torch.einsum("cnk,nkd->cnd", y, sh[:, :num_bases]), 0.0)

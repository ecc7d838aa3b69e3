"""Posed Gaussians as the browser's splat renderer takes them, packed once per frame.

viser (pinned in the ``viewer`` extra) draws a splat node from one ``uint32 [N, 8]`` buffer per
Gaussian: the centre (3 float32), a reserved word, the upper triangle of the world covariance
(6 float16) and RGBA (4 uint8). Packing costs a covariance per Gaussian and a float16 cast; done
once per frame and cached, a timeline step only hands viser the buffers it already has
(``tests/viewer/test_splats.py`` checks the layout against viser's own packing).

Nothing here imports viser: the packing is numpy, the posing torch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import roma
import torch

from monocloth_warp.avatar.render import PosedGaussians
from monocloth_warp.avatar.template import PARTS

# The parts the viewer toggles, each a set of Gaussians: the template's parts outside the cloth set
# (both hands as one), and the cloth set.
GROUPS = ("body", "face", "hands", "cloth")
_TRIU = np.array([0, 1, 2, 4, 5, 8])  # the upper triangle of a flattened 3×3, row by row


def covariances(quats: torch.Tensor, scales: torch.Tensor) -> torch.Tensor:
    """World covariances ``R diag(s²) Rᵀ`` ``[N, 3, 3]`` of Gaussians with rotations ``quats [N, 4]``
    (wxyz, normalised here) and linear ``scales [N, 3]``; same dtype and device."""
    if quats.dim() != 2 or quats.shape[1] != 4:
        raise ValueError(f"quats: expected [N, 4] (wxyz), got {list(quats.shape)}")
    if scales.shape != (quats.shape[0], 3):
        raise ValueError(f"scales: expected [{quats.shape[0]}, 3], got {list(scales.shape)}")
    return rotated_covariances(quat_rotations(quats), scales)


def quat_rotations(quats: torch.Tensor) -> torch.Tensor:
    """``[N, 3, 3]`` rotation matrices of wxyz quaternions ``[N, 4]`` (normalised here)."""
    return roma.unitquat_to_rotmat(roma.quat_wxyz_to_xyzw(torch.nn.functional.normalize(quats, dim=1)))


def rotated_covariances(rotations: torch.Tensor, scales: torch.Tensor) -> torch.Tensor:
    """``R diag(s²) Rᵀ`` ``[..., 3, 3]`` of rotations ``[..., 3, 3]`` and linear ``scales [..., 3]``."""
    scaled = rotations * scales[..., None, :]
    return scaled @ scaled.transpose(-1, -2)


def to_uint8(values: np.ndarray) -> np.ndarray:
    """Intensities in [0, 1] (any shape) as uint8, clipped, as viser converts them."""
    return (np.clip(values, 0.0, 1.0) * 255.0).astype(np.uint8)


def pack_splats(means: np.ndarray, covs: np.ndarray, rgbs: np.ndarray, opacities: np.ndarray) -> np.ndarray:
    """viser's splat buffer ``uint32 [N, 8]`` of ``means [N, 3]``, ``covs [N, 3, 3]``, ``rgbs [N, 3]`` and
    ``opacities [N]`` (floats in [0, 1])."""
    n = means.shape[0]
    buffer = np.zeros((n, 8), dtype=np.uint32)
    buffer[:, 0:3] = np.ascontiguousarray(means, dtype=np.float32).view(np.uint32)
    triu = np.ascontiguousarray(covs.reshape(n, 9)[:, _TRIU], dtype=np.float16)
    buffer[:, 4:7] = triu.view(np.uint32)
    buffer[:, 7] = rgba_words(rgbs, opacities)
    return buffer


def rgba_words(rgbs: np.ndarray, opacities: np.ndarray) -> np.ndarray:
    """The RGBA word ``uint32 [N]`` of the splat buffer for ``rgbs [N, 3]`` and ``opacities [N]`` in [0, 1]."""
    rgba = np.concatenate([to_uint8(rgbs), to_uint8(opacities.reshape(-1, 1))], axis=1)
    return np.ascontiguousarray(rgba).view(np.uint32)[:, 0]


def cloth_colormap(prob: np.ndarray) -> np.ndarray:
    """``[N, 3]`` colours in [0, 1] of cloth probabilities ``prob [N]``: blue (body) through white
    (undecided) to red (cloth), a diverging map that keeps ½ visible."""
    p = np.clip(prob, 0.0, 1.0)[:, None]
    blue, white, red = np.array([0.13, 0.4, 0.85]), np.ones(3), np.array([0.85, 0.15, 0.12])
    return np.where(p < 0.5, blue + (white - blue) * 2 * p, white + (red - white) * (2 * p - 1))


def part_groups(parts: torch.Tensor, cloth: torch.Tensor) -> dict[str, np.ndarray]:
    """The Gaussians of each toggled group (:data:`GROUPS`) as int64 index arrays: ``parts [N]`` the
    template's part of each Gaussian (an index into ``PARTS``), ``cloth [N]`` bool the cloth set."""
    parts, cloth = parts.cpu().numpy(), cloth.cpu().numpy()
    hands = np.isin(parts, [PARTS.index("left_hand"), PARTS.index("right_hand")])
    masks = {
        "body": (parts == PARTS.index("body")) & ~cloth,
        "face": (parts == PARTS.index("face")) & ~cloth,
        "hands": hands & ~cloth,
        "cloth": cloth,
    }
    return {name: np.flatnonzero(masks[name]) for name in GROUPS}


@dataclass
class SplatFrame:
    """One posed frame, packed: a splat buffer per group (:data:`GROUPS`), and the posed skeleton."""

    buffers: dict[str, np.ndarray]  # group → uint32 [n_group, 8]
    joints: np.ndarray  # [J, 3] float32 world joint positions

    @property
    def num_gaussians(self) -> int:
        return sum(len(b) for b in self.buffers.values())


@torch.no_grad()
def splat_frame(gaussians: PosedGaussians, groups: dict[str, np.ndarray], joints: torch.Tensor) -> SplatFrame:
    """Pack posed ``gaussians`` (world frame) into one buffer per group (``groups`` from :func:`part_groups`);
    ``joints [J, 3]`` the posed skeleton."""
    covs = covariances(gaussians.quats.float(), gaussians.scales.float())
    return packed_frame(gaussians.means, covs, gaussians.colors, gaussians.opacities, groups, joints)


@torch.no_grad()
def packed_frame(
    means: torch.Tensor,  # [N, 3] world
    covs: torch.Tensor,  # [N, 3, 3] world covariances
    colors: torch.Tensor,  # [N, 3] in [0, 1]
    opacities: torch.Tensor,  # [N] in [0, 1]
    groups: dict[str, np.ndarray],
    joints: torch.Tensor,  # [J, 3]
) -> SplatFrame:
    """One buffer per group (``groups`` from :func:`part_groups`) of posed Gaussians, and the skeleton."""

    def host(x: torch.Tensor) -> np.ndarray:
        return x.detach().float().cpu().numpy()

    buffer = pack_splats(host(means), host(covs), host(colors), host(opacities))
    buffers = {name: buffer[index] for name, index in groups.items()}
    return SplatFrame(buffers, host(joints))

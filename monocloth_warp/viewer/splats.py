"""Posed Gaussians as the browser's splat renderer takes them, packed once per frame.

viser (pinned in the ``viewer`` extra) draws a splat node from one ``uint32 [N, 8]`` buffer per
Gaussian: the centre (3 float32), a reserved word, the upper triangle of the world covariance
(6 float16) and RGBA (4 uint8). Packing costs a covariance per Gaussian and a float16 cast; done
once per frame and cached, a timeline step only hands viser the buffers it already has
(``tests/viewer/test_splats.py`` checks the layout against viser's own packing). The packing is
torch (numpy's float16 cast of covariances this small, float16 subnormals, is 15× slower), and the
covariances of skinned anisotropic Gaussians come from one Warp kernel (:func:`skinned_covariances`;
the same math in torch is batched 3×3 products, several times slower on the CPU).

Nothing here imports viser.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import roma
import torch
import warp as wp

from monocloth_warp.avatar.render import PosedGaussians
from monocloth_warp.avatar.template import PARTS
from monocloth_warp.kernels.bridge import launch_tensors

# The parts the viewer toggles, each a set of Gaussians: the template's parts outside the cloth set
# (both hands as one), and the cloth set.
GROUPS = ("body", "face", "hands", "cloth")
_TRIU = (0, 1, 2, 4, 5, 8)  # the upper triangle of a flattened 3×3, row by row, as viser stores it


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


def triangles(covs: torch.Tensor) -> torch.Tensor:
    """``[..., 6]`` the upper triangles (xx, xy, xz, yy, yz, zz) of covariances ``[..., 3, 3]``."""
    return covs.flatten(-2)[..., list(_TRIU)]


@wp.kernel(enable_backward=False)
def _skinned_covariances(
    blended: wp.array[wp.mat33],  # [N] the skinning's blended linear parts
    canonical: wp.array[wp.mat33],  # [N] canonical rotations
    scales: wp.array[wp.vec3],  # [N] linear
    out: wp.array2d[wp.float32],  # [N, 6]
):
    n = wp.tid()
    b = blended[n]
    # posed_rotations: Gram–Schmidt on the blend's first two columns.
    c0 = wp.normalize(wp.vec3(b[0, 0], b[1, 0], b[2, 0]))
    c1 = wp.vec3(b[0, 1], b[1, 1], b[2, 1])
    c1 = wp.normalize(c1 - wp.dot(c0, c1) * c0)
    r = wp.matrix_from_cols(c0, c1, wp.cross(c0, c1)) @ canonical[n]
    s = scales[n]
    f = wp.matrix_from_cols(r[:, 0] * s[0], r[:, 1] * s[1], r[:, 2] * s[2])
    c = f @ wp.transpose(f)
    out[n, 0] = c[0, 0]
    out[n, 1] = c[0, 1]
    out[n, 2] = c[0, 2]
    out[n, 3] = c[1, 1]
    out[n, 4] = c[1, 2]
    out[n, 5] = c[2, 2]


def skinned_covariances(blended: torch.Tensor, canonical: torch.Tensor, scales: torch.Tensor) -> torch.Tensor:
    """``[N, 6]`` float32 world covariance triangles (:func:`triangles`) of skinned Gaussians: ``R diag(s²) Rᵀ``
    with ``R = posed_rotations(blended) @ canonical``, as :func:`~monocloth_warp.avatar.posing.posed_rotations`
    and :func:`rotated_covariances` give them (``tests/viewer/test_splats.py`` compares the two).

    ``blended [N, 3, 3]``: :func:`~monocloth_warp.kernels.skin_points`' blended linear parts;
    ``canonical [N, 3, 3]``: the canonical rotations; ``scales [N, 3]`` linear. Any float dtype (computed
    in float32), one device. No gradient."""
    n = blended.shape[0]
    if blended.shape != (n, 3, 3) or canonical.shape != (n, 3, 3) or scales.shape != (n, 3):
        raise ValueError(
            f"blended, canonical, scales: expected [N, 3, 3], [N, 3, 3] and [N, 3], got {list(blended.shape)}, "
            f"{list(canonical.shape)} and {list(scales.shape)}"
        )
    out = torch.empty((n, 6), dtype=torch.float32, device=blended.device)
    inputs = [blended.float(), canonical.float(), scales.float(), out]
    launch_tensors(_skinned_covariances, n, inputs, blended.device)
    return out


def rgba_words(rgbs: torch.Tensor, opacities: torch.Tensor) -> torch.Tensor:
    """The RGBA word of the splat buffer, ``[N]`` int32 (its bytes R, G, B, A), of ``rgbs [N, 3]`` and
    ``opacities [N]`` in [0, 1]: each clipped and scaled to 0–255, truncated, as viser converts them."""
    rgba = torch.cat([rgbs.float(), opacities.float().reshape(-1, 1)], dim=1).clamp_(0.0, 1.0).mul_(255.0)
    return rgba.to(torch.uint8).view(torch.int32)[:, 0]


def pack_splats(means: torch.Tensor, covs: torch.Tensor, rgbs: torch.Tensor, opacities: torch.Tensor) -> torch.Tensor:
    """viser's splat buffer ``[N, 8]`` (int32: its words; ``.numpy().view(np.uint32)`` is viser's ``uint32``)
    of ``means [N, 3]``, covariance triangles ``covs [N, 6]`` (:func:`triangles`), ``rgbs [N, 3]`` and
    ``opacities [N]`` in [0, 1]. Floats are rounded through float32 (the buffer's covariances are float16)."""
    n = means.shape[0]
    buffer = torch.empty((n, 8), dtype=torch.int32, device=means.device)
    buffer.view(torch.float32)[:, 0:3] = means
    buffer[:, 3] = 0  # the reserved word
    buffer[:, 4:7] = covs.float().half().view(torch.int32)  # (one contiguous cast, then whole words)
    buffer[:, 7] = rgba_words(rgbs, opacities)
    return buffer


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
    covs = triangles(covariances(gaussians.quats.float(), gaussians.scales.float()))
    return packed_frame(gaussians.means, covs, gaussians.colors, gaussians.opacities, groups, joints)


@torch.no_grad()
def packed_frame(
    means: torch.Tensor,  # [N, 3] world
    covs: torch.Tensor,  # [N, 6] world covariance triangles (triangles)
    colors: torch.Tensor,  # [N, 3] in [0, 1]
    opacities: torch.Tensor,  # [N] in [0, 1]
    groups: dict[str, np.ndarray],
    joints: torch.Tensor,  # [J, 3]
) -> SplatFrame:
    """One buffer per group (``groups`` from :func:`part_groups`) of posed Gaussians, and the skeleton: the
    groups' rows of one buffer, one after another (each group's buffer a view of it)."""
    order = torch.from_numpy(np.concatenate(list(groups.values()))).to(means.device)
    packed = pack_splats(means, covs, colors, opacities).index_select(0, order).cpu().numpy().view(np.uint32)
    ends = np.cumsum([len(index) for index in groups.values()])
    buffers = {name: packed[end - len(index) : end] for (name, index), end in zip(groups.items(), ends, strict=True)}
    return SplatFrame(buffers, joints.detach().float().cpu().numpy())

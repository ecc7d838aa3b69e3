"""One render pass of a posed avatar: colour, opacity, depth, normals and cloth probability together.

The channels are composited in a single rasterization (features ``[rgb ‖ normal ‖ cloth]``, D = 7),
so the geometry and decomposition terms cost no extra pass. Normals are the posed mesh's vertex
normals (the mesh whose vertices are the Gaussians' centres), rotated into the camera frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from monocloth_warp.kernels import rasterize_gaussians


@dataclass
class PosedGaussians:
    """One frame of the avatar in world space (``N`` Gaussians)."""

    means: torch.Tensor  # [N, 3]
    quats: torch.Tensor  # [N, 4] wxyz
    scales: torch.Tensor  # [N, 3] linear
    opacities: torch.Tensor  # [N]
    colors: torch.Tensor  # [N, 3] in [0, 1]
    normals: torch.Tensor  # [N, 3] unit, world frame
    cloth_prob: torch.Tensor  # [N] in [0, 1]

    def subset(self, index: torch.Tensor) -> PosedGaussians:
        """The Gaussians at ``index`` (int64 positions or a bool mask)."""
        return PosedGaussians(*(getattr(self, f)[index] for f in self.__dataclass_fields__))


@dataclass
class RenderOutput:
    rgb: torch.Tensor  # [C, H, W, 3]
    alpha: torch.Tensor  # [C, H, W, 1]
    depth: torch.Tensor  # [C, H, W, 1] camera z, alpha-normalised
    normal: torch.Tensor  # [C, H, W, 3] camera frame (not renormalised)
    cloth: torch.Tensor  # [C, H, W, 1] composited cloth probability (≤ alpha)
    meta: dict
    extra: torch.Tensor | None = None  # [C, H, W, E] composited extra per-Gaussian channels, when given


def render(
    gaussians: PosedGaussians,
    viewmats: torch.Tensor,
    Ks: torch.Tensor,
    width: int,
    height: int,
    background: torch.Tensor,
    channels: str = "all",
    extra: torch.Tensor | None = None,
) -> RenderOutput:
    """Render ``C`` cameras (``viewmats [C,4,4]`` world→camera OpenCV, ``Ks [C,3,3]``).

    ``background [3]`` is the colour behind the avatar. ``channels='rgb'`` composites colour only (for
    evaluation and the cloth-only pass); other outputs are then empty tensors. ``extra [N, E]``: more
    per-Gaussian channels composited in the same pass (0 behind the avatar), e.g. screen-space motion.
    """
    num_cameras = viewmats.shape[0]
    if channels == "rgb":
        features = gaussians.colors
        bg = background.expand(num_cameras, 3)
    else:
        # Normals per camera would need C passes; composite world normals and rotate per pixel instead.
        features = torch.cat([gaussians.colors, gaussians.normals, gaussians.cloth_prob[:, None]], dim=1)
        bg = torch.cat([background, background.new_zeros(4)])
        if extra is not None:
            features = torch.cat([features, extra.to(features.dtype)], dim=1)
            bg = torch.cat([bg, bg.new_zeros(extra.shape[1])])
        bg = bg.expand(num_cameras, -1)
    image, alpha, depth, meta = rasterize_gaussians(
        gaussians.means, gaussians.quats, gaussians.scales, gaussians.opacities, features, viewmats, Ks,
        width, height, bg,
    )  # fmt: skip
    if channels == "rgb":
        empty = image.new_zeros((0,))
        return RenderOutput(image, alpha, depth, empty, empty, meta)
    rot = viewmats[:, None, None, :3, :3]  # world → camera
    normal = (rot @ image[..., 3:6, None])[..., 0]
    more = image[..., 7:] if extra is not None else None
    return RenderOutput(image[..., :3], alpha, depth, normal, image[..., 6:7], meta, more)

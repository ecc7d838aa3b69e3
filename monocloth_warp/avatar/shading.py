"""Appearance that follows shading: a base colour per Gaussian lit by one directional light with shadows.

With ``ShadingConfig.model = "lambert"`` a posed Gaussian's colour is its albedo ``ρ`` (the avatar's
colour, sRGB in [0, 1]) under the irradiance of one directional light fixed in the world plus ambient::

    S = a + (1 − a) · max(0, n · l) · v          colour = ρ · S^(1/γ)

``l`` is the learned unit direction toward the light (world frame: a video's light does not move
with the person), ``a`` the learned ambient share of the light, ``n`` the normal of the surface the
Gaussian lights and ``v`` the light's visibility there: the share of ``shadow_rays`` rays in a cone of
``shadow_cone_deg`` around ``l``, cast from ``shadow_offset`` metres along the normal, that escape that
surface (:func:`~monocloth_warp.kernels.ray_visibility`).

The surface (:meth:`Shading.surface`) is the posed template — the body model's own surface, without
the Gaussians' learned offsets — at the body's Gaussians, and the posed Gaussians themselves at the
garment's. The mesh of the posed Gaussian centres is no surface to light: their offsets (about 1 cm,
the template's edges are 1–2 cm) crumple it, and on the default subject its vertex normals are a
median 49° off the true body's (43% of them more than 60°), which puts false shadows everywhere
and pulls the learned light 25–35° off. The garment's Gaussians are its surface (their normals are
a median 16° off the true garment's). Its triangles — for the normals and as the occluders — are
the template's among body vertices and among cloth vertices, without those that join the two (once
the garment moves off the skin they are stretched sheets, not surface).

Shading is in linear light, as a camera and the synthetic subjects' ray caster form images:
``(ρ_lin · S)^(1/γ)`` with ``ρ_lin = ρ^γ`` is ``ρ · S^(1/γ)``, so the albedo stays an sRGB colour like the
single colour it replaces. The overall brightness belongs to the albedo (S ≤ 1): light intensity and
albedo cannot be told apart from images, so only the ambient share is learned beside the direction.
Visibility has no gradient, and the shading does not move the geometry (the surface is detached):
gradients reach the albedo, the light direction (from the body's Gaussians only: the garment's
normals are poorer evidence of it) and the ambient share.

:func:`estimate_light` gives the fit its starting light: the direction and ambient share that best
explain a few frames' colours with one albedo per Gaussian (a search over the sphere, no shadows).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

from monocloth_warp.kernels import cone_directions, ray_visibility, skin_points

from .posing import vertex_normals
from .template import AvatarTemplate

SHADING_MODELS = ("none", "lambert")
# Frames the fit's first light estimate looks at: on the default subject (192², template geometry)
# 8 frames put it 15° from the true light, 24 frames 2°.
LIGHT_FRAMES = 24


@dataclass(frozen=True)
class ShadingConfig:
    """How a Gaussian's colour depends on the light (module docstring).

    Attributes:
        model: ``none`` (one colour per Gaussian, as before) or ``lambert``.
        gamma: the power of the images' transfer curve (2.2: sRGB-like); shading is applied in linear light.
        shadow_rays: rays per Gaussian toward the light (0: no shadows, ``v = 1``).
        shadow_cone_deg: half-angle of their cone (a soft shadow edge, the same rays every frame).
        shadow_offset: metres along the normal that shadow rays start from (a surface must not shadow itself).
        init_ambient: the ambient share ``a`` before :func:`estimate_light` sets it.
    """

    model: str = "none"
    gamma: float = 2.2
    shadow_rays: int = 4
    shadow_cone_deg: float = 3.0
    shadow_offset: float = 0.01
    init_ambient: float = 0.35

    def __post_init__(self) -> None:
        if self.model not in SHADING_MODELS:
            raise ValueError(f"shading.model: expected one of {SHADING_MODELS}, got {self.model!r}")
        if not self.gamma > 0:
            raise ValueError(f"shading.gamma: expected a power > 0, got {self.gamma!r}")
        if not (isinstance(self.shadow_rays, int) and self.shadow_rays >= 0):
            raise ValueError(f"shading.shadow_rays: expected an integer ≥ 0, got {self.shadow_rays!r}")
        if not 0 <= self.shadow_cone_deg < 90:
            raise ValueError(f"shading.shadow_cone_deg: expected degrees in [0, 90), got {self.shadow_cone_deg!r}")
        if not self.shadow_offset >= 0:
            raise ValueError(f"shading.shadow_offset: expected metres ≥ 0, got {self.shadow_offset!r}")
        if not 0 < self.init_ambient < 1:
            raise ValueError(f"shading.init_ambient: expected a share in (0, 1), got {self.init_ambient!r}")


def occluder_faces(faces: torch.Tensor, cloth: torch.Tensor) -> torch.Tensor:
    """The triangles of ``faces [F, 3]`` whose corners are all cloth or all not cloth (``cloth [N]`` bool)."""
    corners = cloth[faces]
    return faces[corners.all(1) | ~corners.any(1)]


class Shading(nn.Module):
    """The light of one video: its direction (world), its ambient share, and the shading they give.

    Parameters (stored before activation): ``light_dir [3]`` (normalised on use) and ``ambient``
    (a logit: ``a = sigmoid(ambient)``).
    """

    def __init__(self, config: ShadingConfig) -> None:
        super().__init__()
        self.config = config
        self.light_dir = nn.Parameter(torch.tensor([0.0, 1.0, 0.0]))  # from above until estimated
        self.ambient = nn.Parameter(torch.logit(torch.tensor(config.init_ambient)))
        self._occluders: tuple[torch.Tensor, torch.Tensor, tuple[int, int], torch.Tensor] | None = None

    def direction(self) -> torch.Tensor:
        """``[3]`` unit direction toward the light, world frame."""
        return nn.functional.normalize(self.light_dir, dim=0)

    def ambient_share(self) -> torch.Tensor:
        return torch.sigmoid(self.ambient)

    def set_light(self, direction: torch.Tensor, ambient_share: float) -> None:
        """Set the light to ``direction [3]`` (any length) and ambient share ``a`` in (0, 1)."""
        with torch.no_grad():
            self.light_dir.copy_(nn.functional.normalize(direction.to(self.light_dir), dim=0))
            self.ambient.fill_(math.log(ambient_share / (1.0 - ambient_share)))

    def occluders(self, faces: torch.Tensor, cloth: torch.Tensor) -> torch.Tensor:
        """:func:`occluder_faces`, kept while the cloth set is unchanged (the visibility op caches its
        BVH per faces tensor, so the same tensor must come back every step)."""
        versions = (faces._version, cloth._version)
        cached = self._occluders
        if cached is None or cached[0] is not faces or cached[1] is not cloth or cached[2] != versions:
            self._occluders = cached = (faces, cloth, versions, occluder_faces(faces, cloth))
        return cached[3]

    @torch.no_grad()
    def surface(
        self, means: torch.Tensor, bone_transforms: torch.Tensor, template: AvatarTemplate, cloth: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The surface the light is computed on (module docstring): points ``[N, 3]`` and unit normals
        ``[N, 3]`` (world frame, no gradient).

        Args:
            means: ``[N, 3]`` the posed Gaussian centres. bone_transforms: ``[1, J, 4, 4]`` their pose.
            template: the avatar's template (canonical mesh and skinning). cloth: ``[N]`` bool cloth set.
        """
        skinned, _ = skin_points(
            template.verts, bone_transforms, template.skin_weights, template.skin_indices, check_values=False
        )
        points = torch.where(cloth[:, None], means.detach(), skinned[0])
        return points, vertex_normals(points, self.occluders(template.faces, cloth))

    @torch.no_grad()
    def visibility(self, points: torch.Tensor, normals: torch.Tensor, faces: torch.Tensor, cloth: torch.Tensor):
        """``[N]`` share of the shadow rays from each surface point that escape the surface (1 where it
        faces away from the light: there the light adds nothing anyway)."""
        cfg = self.config
        light = self.direction().detach()
        vis = torch.ones(points.shape[0], dtype=points.dtype, device=points.device)
        if cfg.shadow_rays == 0:
            return vis
        lit = (normals @ light) > 0
        rays = cone_directions(light, cfg.shadow_cone_deg, cfg.shadow_rays).to(points.dtype)
        origins = points[lit] + cfg.shadow_offset * normals[lit]
        vis[lit] = ray_visibility(origins, rays, points, self.occluders(faces, cloth), check_values=False)
        return vis

    def irradiance(self, points: torch.Tensor, normals: torch.Tensor, faces: torch.Tensor, cloth: torch.Tensor):
        """``S [N]`` in [a, 1] at surface ``points`` with unit ``normals [N, 3]`` (world frame; ``faces
        [F, 3]`` the surface's triangles, ``cloth [N]`` bool the cloth set)."""
        a = self.ambient_share()
        light = self.direction()
        # The garment's normals are poorer evidence of where the light is than the body's (a skirt's
        # Gaussians come from the thighs): the direction is learned from the body's Gaussians only.
        toward = torch.where(cloth[:, None], light.detach(), light)
        lambert = (normals * toward).sum(1).clamp_min(0.0)
        return a + (1.0 - a) * lambert * self.visibility(points, normals, faces, cloth)

    def forward(
        self,
        albedo: torch.Tensor,
        means: torch.Tensor,
        bone_transforms: torch.Tensor,
        template: AvatarTemplate,
        cloth: torch.Tensor,
    ) -> torch.Tensor:
        """Shaded colours ``[N, 3]`` of albedos ``[N, 3]`` (sRGB) of the posed Gaussians (see :meth:`surface`)."""
        points, normals = self.surface(means, bone_transforms, template, cloth)
        s = self.irradiance(points, normals, template.faces, cloth)
        return albedo * s.pow(1.0 / self.config.gamma)[:, None]


def _sphere(count: int, dtype: torch.dtype) -> torch.Tensor:
    """``[count, 3]`` unit vectors spread evenly over the sphere (a Fibonacci lattice)."""
    i = torch.arange(count, dtype=dtype) + 0.5
    z = 1.0 - 2.0 * i / count
    r = (1.0 - z * z).sqrt()
    phi = i * math.pi * (3.0 - math.sqrt(5.0))
    return torch.stack([r * phi.cos(), z, r * phi.sin()], dim=1)


def _residuals(colours, weights, normals, directions, ambient: float, gamma: float) -> torch.Tensor:
    """``[M]`` weighted residual of the best albedos under each of ``directions [M, 3]`` (see
    :func:`estimate_light`)."""
    w = weights[..., None]  # [F, N, 1]
    wc = w * colours
    residual = []
    for chunk in directions.split(64):
        lambert = torch.einsum("fnk,mk->mfn", normals, chunk).clamp_min(0.0)
        s = (ambient + (1.0 - ambient) * lambert).pow(1.0 / gamma)  # [M, F, N]
        wcs = torch.einsum("mfn,fnc->mnc", s, wc)
        wss = torch.einsum("mfn,fn->mn", s.square(), weights).clamp_min(1e-12)[..., None]
        residual.append(-(wcs.square() / wss).sum((1, 2)))  # up to the constant Σ w c²
    return torch.cat(residual)


@torch.no_grad()
def estimate_light(
    colours: torch.Tensor,
    weights: torch.Tensor,
    normals: torch.Tensor,
    gamma: float = 2.2,
    ambient_shares: tuple[float, ...] = (0.15, 0.25, 0.35, 0.5, 0.7),
    max_gaussians: int = 2048,
) -> tuple[torch.Tensor, float]:
    """The light that best explains observed colours with one albedo per Gaussian, shadows ignored.

    For each candidate (direction × ambient share) the albedo of each Gaussian and channel is the
    weighted least-squares fit of ``ρ · S_f^(1/γ)`` to its colours over the frames; the candidate with
    the smallest weighted residual wins. Directions are searched on a Fibonacci sphere (about 10°
    apart), then within 12° of the best (about 2° apart). Up to ``max_gaussians`` Gaussians seen in
    two frames or more take part (evenly strided, so the answer does not depend on a random draw).

    Args:
        colours: ``[F, N, 3]`` colours (sRGB) seen at the Gaussians in ``F`` frames.
        weights: ``[F, N]`` ≥ 0, how much each observation counts (0: not seen).
        normals: ``[F, N, 3]`` the Gaussians' unit posed normals in those frames (world frame).
        gamma: the images' transfer power.
        ambient_shares: candidate ambient shares, in (0, 1).

    Returns:
        ``(direction [3] unit, toward the light, on the inputs' device and dtype; ambient share)``.
    """
    seen = torch.nonzero((weights > 0).sum(0) >= 2)[:, 0]
    seen = seen[:: max(1, -(-seen.numel() // max_gaussians))]
    colours, weights, normals = colours[:, seen], weights[:, seen], normals[:, seen]
    coarse = _sphere(400, colours.dtype).to(colours.device)
    best, direction, ambient = math.inf, coarse[0], ambient_shares[0]
    for share in ambient_shares:
        residual = _residuals(colours, weights, normals, coarse, share, gamma)
        if float(residual.min()) < best:
            best, direction, ambient = float(residual.min()), coarse[int(residual.argmin())], share
    fine = cone_directions(direction, 12.0, 121)  # the first is the coarse winner itself
    index = _residuals(colours, weights, normals, fine, ambient, gamma).argmin()
    return fine[int(index)], ambient

"""The decomposed Gaussian avatar: one Gaussian per template vertex, split into face, hands, body, cloth.

Per-Gaussian learnable attributes live in canonical space: position offset, colour (RGB through a
sigmoid), log-scale, rotation (wxyz quaternion) and opacity (through a sigmoid). Canonical features
come from a triplane (or, for Gaussians given a feature override, from a fixed per-Gaussian table:
:meth:`GaussianAvatar.set_feature_override`); a light classifier on them predicts which Gaussians
are cloth; CloSim predicts per-frame offsets of the cloth Gaussians; a small pose-conditioned MLP
predicts the minor offsets of exposed body parts. Posing is ``LBS(v_cano + Δx_t)`` (the paper's Eq. for ``v_t``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import nn

from monocloth_warp.avatar.closim import CloSim, CloSimConfig, dense, from_rest, matmul_precision, split_offsets
from monocloth_warp.kernels import edges_from_faces

from .cloth_binding import reference_neighbours
from .garment import garment_means, surface_rotations
from .posing import pose_gaussians, rotate_quats, vertex_normals
from .render import PosedGaussians
from .shading import Shading, ShadingConfig
from .template import PARTS, AvatarTemplate
from .triplane import LatentDecoder, Triplane


@dataclass(frozen=True)
class AvatarConfig:
    """How the avatar is parameterised (see the paper's Method section for the defaults)."""

    triplane_channels: int = 32  # 3 planes × 32 = the paper's 96-d canonical feature
    triplane_resolution: int = 128
    isotropic: bool = False  # the paper fixes isotropic Gaussians for monocular input
    learn_opacity: bool = True  # the paper fixes opacity to 1
    init_opacity: float = 0.95
    scale_factor: float = 0.6  # initial scale as a fraction of the mean incident edge length
    body_offsets: bool = True  # pose-dependent offsets of non-cloth Gaussians
    cloth_threshold: float = 0.5
    closim: CloSimConfig = field(default_factory=CloSimConfig)
    shading: ShadingConfig = field(default_factory=ShadingConfig)  # see monocloth_warp.avatar.shading
    # The paper's identity code z (64-d; 0: none, a single-subject fit as before): a learned latent
    # whose shared decoder's coarse triplane (latent_resolution², see triplane.LatentDecoder) is added
    # to the avatar's own planes, which then start at zero (monocloth_warp.training.pretrain).
    latent_dim: int = 0
    latent_resolution: int = 8
    # The operands of the cloth classifier's and the body-offset MLP's products of the canonical features
    # on the CPU (``[N, 96] × [96, 64]`` over every Gaussian, and their backward): as ``closim.matmul``
    # (:func:`~monocloth_warp.avatar.closim.dense`): ``float32``, ``bfloat16`` or ``auto`` (bfloat16 where the
    # CPU has it natively). Other devices compute in float32. Avatar files that predate it load as float32.
    matmul: str = "float32"

    def __post_init__(self) -> None:
        matmul_precision("model.avatar.matmul", self.matmul)  # a bad value raises, naming the field
        for name in ("triplane_channels", "triplane_resolution"):
            value = getattr(self, name)
            if not (isinstance(value, int) and not isinstance(value, bool) and value >= 1):
                raise ValueError(f"model.avatar.{name}: expected an integer ≥ 1, got {value!r}")
        for name in ("init_opacity", "cloth_threshold"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and 0 < value < 1):
                raise ValueError(f"model.avatar.{name}: expected a number in (0, 1), got {value!r}")
        if not (isinstance(self.scale_factor, (int, float)) and self.scale_factor > 0):
            raise ValueError(f"model.avatar.scale_factor: expected a number > 0, got {self.scale_factor!r}")
        if not (isinstance(self.latent_dim, int) and self.latent_dim >= 0):
            raise ValueError(f"model.avatar.latent_dim: expected an integer ≥ 0, got {self.latent_dim!r}")
        if not (isinstance(self.latent_resolution, int) and self.latent_resolution >= 2):
            raise ValueError(f"model.avatar.latent_resolution: expected an integer ≥ 2, got {self.latent_resolution!r}")

    def low_precision(self) -> bool:
        """Whether the classifier's and body MLP's feature products take bfloat16 operands on the CPU
        (``matmul``, resolved on this machine)."""
        return matmul_precision("model.avatar.matmul", self.matmul)


def _positional_encoding(x: torch.Tensor, bands: int = 4) -> torch.Tensor:
    freqs = 2.0 ** torch.arange(bands, dtype=x.dtype, device=x.device) * torch.pi
    angles = x[..., None] * freqs  # [N, 3, bands]
    return torch.cat([x, angles.sin().flatten(1), angles.cos().flatten(1)], dim=1)


def _initial_log_scale(verts: torch.Tensor, edges: torch.Tensor, factor: float) -> torch.Tensor:
    """``[N, 1]`` log of ``factor`` × the mean length of each vertex's edges."""
    length = (verts[edges[:, 0]] - verts[edges[:, 1]]).norm(dim=1)
    ones = torch.ones_like(length)
    total = torch.zeros(verts.shape[0]).index_add(0, edges[:, 0], length).index_add(0, edges[:, 1], length)
    count = torch.zeros(verts.shape[0]).index_add(0, edges[:, 0], ones).index_add(0, edges[:, 1], ones)
    return torch.log(factor * (total / count.clamp_min(1)).clamp_min(1e-4))[:, None]


class GaussianAvatar(nn.Module):
    """Canonical Gaussians + triplane + cloth classifier + CloSim, for one subject.

    Args:
        template: the canonical mesh, skinning, parts and graph (see :class:`AvatarTemplate`).
        config: parameterisation options.
    """

    def __init__(self, template: AvatarTemplate, config: AvatarConfig = AvatarConfig()) -> None:
        super().__init__()
        self.config = config
        n = template.num_verts
        for name, value in template.state().items():
            # Copies: on the CPU the template's tensors are the body model's own, which in-place changes
            # of the avatar's buffers (a garment re-rigged by rigging.hip_skinning) must not touch.
            self.register_buffer(f"t_{name}", value.clone())
        self.offset = nn.Parameter(torch.zeros(n, 3))
        self.color = nn.Parameter(torch.zeros(n, 3))  # sigmoid(0) = mid grey
        init = _initial_log_scale(template.verts, template.edges, config.scale_factor)
        self.log_scale = nn.Parameter(init.expand(n, 1 if config.isotropic else 3).clone())
        self.rotation = nn.Parameter(torch.tensor([1.0, 0.0, 0.0, 0.0]).repeat(n, 1))
        logit = torch.logit(torch.tensor(config.init_opacity))
        self.opacity = nn.Parameter(torch.full((n,), float(logit)), requires_grad=config.learn_opacity)

        lo, hi = template.verts.min(0).values, template.verts.max(0).values
        pad = 0.05 * (hi - lo).max()
        self.triplane = Triplane(lo - pad, hi + pad, config.triplane_channels, config.triplane_resolution)
        feat = self.triplane.out_features
        self.classifier = nn.Sequential(nn.Linear(feat + 27, 64), nn.ReLU(), nn.Linear(64, 1))
        self.closim = CloSim(config.closim)
        pose_width = template.feature_influence.shape[1] * 6
        self.body_mlp = nn.Sequential(nn.Linear(feat + pose_width, 64), nn.ReLU(), nn.Linear(64, 3))
        with torch.no_grad():
            self.body_mlp[-1].weight.mul_(1e-3)
            self.body_mlp[-1].bias.zero_()
        # The light of the video (model "lambert"): colours are then albedos, shaded when posed.
        self.shading = Shading(config.shading) if config.shading.model != "none" else None
        self.register_buffer("cloth", torch.zeros(n, dtype=torch.bool))
        self.register_buffer("cloth_edges", torch.zeros((0, 2), dtype=torch.int64))
        self.register_buffer("cloth_faces", torch.zeros((0, 3), dtype=torch.int64))
        # Derived from the cloth set by set_cloth (not saved): its positions and skinning.
        k = template.skin_indices.shape[1]
        self.register_buffer("cloth_index", torch.zeros(0, dtype=torch.int64), persistent=False)
        self.register_buffer("cloth_skin_indices", torch.zeros((0, k), dtype=torch.int64), persistent=False)
        self.register_buffer("cloth_skin_weights", torch.zeros((0, k)), persistent=False)
        # Fixed canonical features of some Gaussians (a transferred garment keeps the features its
        # CloSim was trained on); empty for a fitted avatar. Sized by set_feature_override.
        self.register_buffer("feature_override_index", torch.zeros((0,), dtype=torch.int64))
        self.register_buffer("feature_override", torch.zeros((0, feat)))
        # The garment mesh of a loose garment (see monocloth_warp.avatar.garment), attached after the
        # cloth decomposition as extra template rows from garment_start on; none: garment_start = N.
        self.register_buffer("garment_start", torch.tensor(n, dtype=torch.int64))
        self.register_buffer("garment_pinned", torch.zeros((0,), dtype=torch.int64))
        self.register_buffer("garment_physics", torch.zeros((0,), dtype=torch.float64))
        self.register_buffer("garment_neighbour", torch.zeros((0,), dtype=torch.int64), persistent=False)
        self.register_buffer("garment_faces", torch.zeros((0, 3), dtype=torch.int64), persistent=False)
        if config.latent_dim:
            # Last, so that the draws above are those of an avatar without a latent code.
            self.latent = nn.Parameter(0.01 * torch.randn(config.latent_dim))
            self.latent_decoder = LatentDecoder(config.latent_dim, config.triplane_channels, config.latent_resolution)
            with torch.no_grad():
                self.triplane.planes.zero_()

    # ----- canonical attributes ---------------------------------------------------------------------

    @property
    def num_gaussians(self) -> int:
        return self.offset.shape[0]

    def part_mask(self, part: str) -> torch.Tensor:
        if part == "cloth":
            return self.cloth
        if part not in PARTS:
            raise ValueError(f"part: expected one of {(*PARTS, 'cloth')}, got {part!r}")
        return (self.t_parts == PARTS.index(part)) & ~self.cloth

    def canonical_positions(self) -> torch.Tensor:
        return self.t_verts + self.offset

    def canonical_features(self) -> torch.Tensor:
        """``[N, F]`` canonical features: the triplane at the template vertices (plus the latent code's
        decoded triplane, with ``latent_dim > 0``), with the overridden rows
        (:meth:`set_feature_override`) replaced by their fixed values."""
        features = self.triplane(self.t_verts)
        if self.config.latent_dim:
            tp = self.triplane
            features = features + self.latent_decoder(self.latent, self.t_verts, tp.bounds_min, tp.bounds_max)
        if self.feature_override_index.numel():
            features = features.index_put((self.feature_override_index,), self.feature_override.to(features.dtype))
        return features

    def set_feature_override(self, index: torch.Tensor, features: torch.Tensor) -> None:
        """Fix the canonical features of Gaussians ``index [M]`` (int64, distinct) to ``features [M, F]``.

        Used by clothing transfer: the garment's CloSim was trained on features sampled from the
        source avatar's triplane at the source's template, so those exact features travel with the
        garment instead of being resampled from this avatar's triplane. ``M = 0`` clears the override.
        The values are buffers (saved in the state dict, not trained).
        """
        n, width = self.num_gaussians, self.triplane.out_features
        index = torch.as_tensor(index, dtype=torch.int64, device=self.t_verts.device).reshape(-1)
        features = torch.as_tensor(features, device=self.t_verts.device)
        if tuple(features.shape) != (index.numel(), width):
            raise ValueError(
                f"features: expected shape [{index.numel()}, {width}] (one row per index), got {list(features.shape)}"
            )
        if index.numel() and (int(index.min()) < 0 or int(index.max()) >= n):
            lo, hi = int(index.min()), int(index.max())
            raise ValueError(f"index: expected Gaussian indices in [0, {n}), got values in [{lo}, {hi}]")
        if index.unique().numel() != index.numel():
            raise ValueError("index: expected distinct Gaussian indices")
        self.feature_override_index = index.clone()
        self.feature_override = features.detach().float().clone()

    def cloth_logits(self, features: torch.Tensor | None = None) -> torch.Tensor:
        """``[N]`` logits of the cloth classifier on canonical features and position."""
        features = self.canonical_features() if features is None else features
        # The first layer on [features ‖ positional encoding], as two products: the encoding's half takes no
        # gradient, and the concatenation (and its backward's slice of the input gradient) is not made.
        first, width = self.classifier[0], features.shape[1]
        encoded = nn.functional.linear(_positional_encoding(self.t_verts), first.weight[:, width:], first.bias)
        return self.classifier[1:](self._feature_product(features, first.weight[:, :width], encoded))[:, 0]

    def _feature_product(self, features: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor):
        """``features [N, F] @ weight [O, F]ᵀ + bias`` (``[O]`` or ``[N, O]``), from bfloat16 operands on the CPU when
        :meth:`AvatarConfig.low_precision` says so."""
        low = features.device.type == "cpu" and self.config.low_precision()
        return dense(features, weight.t(), bias, low)

    def scales(self) -> torch.Tensor:
        return self.log_scale.exp().expand(-1, 3)

    def opacities(self) -> torch.Tensor:
        return torch.sigmoid(self.opacity) if self.config.learn_opacity else torch.ones_like(self.opacity)

    # ----- cloth set ---------------------------------------------------------------------------------

    def set_cloth(self, mask: torch.Tensor) -> None:
        """Fix the cloth set (``[N]`` bool) and rebuild the garment's graph and triangles (indices into it)."""
        mask = mask.to(self.cloth.device, torch.bool)
        self.cloth.copy_(mask)
        index = torch.full((self.num_gaussians,), -1, dtype=torch.int64, device=mask.device)
        index[mask] = torch.arange(int(mask.sum()), device=mask.device)
        e, f = self.t_edges, self.t_faces
        self.cloth_edges = index[e[mask[e[:, 0]] & mask[e[:, 1]]]]
        self.cloth_faces = index[f[mask[f].all(dim=1)]]
        self._derive_cloth()

    def _derive_cloth(self) -> None:
        # Fixed index tensors of the garment, so per-step ops reuse their cached plans (sort orders,
        # validated ranges) instead of rebuilding them for a fresh boolean-mask copy every step.
        mask = self.cloth
        self.cloth_index = torch.nonzero(mask)[:, 0]
        self.cloth_skin_indices = self.t_skin_indices[mask]
        self.cloth_skin_weights = self.t_skin_weights[mask]

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # The override is sized by its contents, and state dicts written before it existed (avatar
        # files of version 1, older checkpoints) lack it: they load with none, like BatchNorm's
        # num_batches_tracked. (load_state_dict hands this hook its own copy of the state dict.)
        index_key, values_key = prefix + "feature_override_index", prefix + "feature_override"
        if index_key not in state_dict and values_key not in state_dict:
            state_dict[index_key] = torch.zeros((0,), dtype=torch.int64)
            state_dict[values_key] = torch.zeros((0, self.triplane.out_features))
        if index_key in state_dict and values_key in state_dict:
            self.set_feature_override(state_dict[index_key], state_dict[values_key])
        self._resize_to(state_dict, prefix)
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)
        # The garment's skinning is derived from the template's, which the state may change (a garment
        # hung from the hips, see monocloth_warp.avatar.cloth_skinning).
        self._derive_cloth()
        self._derive_garment()

    def _resize_to(self, state_dict, prefix: str) -> None:
        # A state with an attached garment has more Gaussians and template rows than a fresh avatar
        # (and a state from before garments has no garment buffers: it keeps this avatar's none).
        key = prefix + "garment_start"
        if key not in state_dict:
            state_dict[key] = torch.tensor(state_dict[prefix + "offset"].shape[0], dtype=torch.int64)
            state_dict[prefix + "garment_pinned"] = torch.zeros((0,), dtype=torch.int64)
            state_dict[prefix + "garment_physics"] = torch.zeros((0,), dtype=torch.float64)
        for name, param in list(self._parameters.items()):
            saved = state_dict.get(prefix + name)
            if param is not None and saved is not None and saved.shape != param.shape:
                setattr(self, name, nn.Parameter(param.new_zeros(saved.shape), requires_grad=param.requires_grad))
        for name, buffer in list(self._buffers.items()):
            saved = state_dict.get(prefix + name)
            if buffer is not None and saved is not None and saved.shape != buffer.shape:
                setattr(self, name, buffer.new_zeros(saved.shape))

    # ----- garment mesh --------------------------------------------------------------------------------

    @property
    def has_garment(self) -> bool:
        return int(self.garment_start) < self.num_gaussians

    @property
    def garment_index(self) -> torch.Tensor:
        """``[Vg]`` rows of the garment's Gaussians (one per garment vertex, in vertex order)."""
        return torch.arange(int(self.garment_start), self.num_gaussians, device=self.t_verts.device)

    def attach_garment(self, garment) -> None:
        """Give the cloth layer a mesh of its own (an :class:`~monocloth_warp.avatar.garment.AvatarGarment`).

        The garment's vertices become new template rows with fresh Gaussians (zero offsets, mid-grey,
        scales from its edge lengths) and they alone are the cloth set from now on; the Gaussians
        that were cloth on the body template go back to the body (offsets reset, so they lie on the
        skin under the garment). Parameters are new tensors: rebuild any optimiser over them.
        """
        if self.has_garment:
            raise ValueError("avatar: already has a garment mesh")
        n, v = self.num_gaussians, garment.verts.shape[0]
        dev = self.t_verts.device
        faces = garment.faces.to(dev)
        edges = edges_from_faces(faces)
        rows = {
            "t_verts": garment.verts, "t_skin_indices": garment.skin_indices, "t_skin_weights": garment.skin_weights,
            "t_parts": torch.full((v,), PARTS.index("body"), dtype=torch.int64),
            "t_feature_influence": garment.feature_influence,
        }  # fmt: skip
        for name, extra in rows.items():
            setattr(self, name, torch.cat([getattr(self, name), extra.to(dev, getattr(self, name).dtype)]))
        self.t_faces = torch.cat([self.t_faces, faces + n])
        self.t_edges = torch.cat([self.t_edges, edges + n])
        init = _initial_log_scale(garment.verts.cpu(), edges.cpu(), self.config.scale_factor).to(dev)
        fresh = {
            "offset": torch.zeros(v, 3, device=dev),
            "color": torch.zeros(v, 3, device=dev),
            "log_scale": init.expand(v, self.log_scale.shape[1]),
            "rotation": torch.tensor([1.0, 0.0, 0.0, 0.0], device=dev).repeat(v, 1),
            "opacity": torch.full((v,), float(self.opacity.detach()[self.cloth].mean()) if self.cloth.any() else 0.0,
                                  device=dev),
        }  # fmt: skip
        with torch.no_grad():
            self.offset[self.cloth] = 0.0
        for name, extra in fresh.items():
            old = getattr(self, name)
            setattr(self, name, nn.Parameter(torch.cat([old.detach(), extra]), requires_grad=old.requires_grad))
        self.garment_start = torch.tensor(n, dtype=torch.int64, device=dev)
        self.garment_pinned = garment.pinned.to(dev)
        self.garment_physics = garment.physics.to(dev)
        self.cloth = torch.zeros(n + v, dtype=torch.bool, device=dev)
        self.set_cloth(torch.arange(n + v, device=dev) >= n)
        self._derive_garment()

    def _derive_garment(self) -> None:
        start = int(self.garment_start)
        if start >= self.num_gaussians:
            self.garment_faces = torch.zeros((0, 3), dtype=torch.int64, device=self.t_faces.device)
            self.garment_neighbour = torch.zeros((0,), dtype=torch.int64, device=self.t_faces.device)
            return
        self.garment_faces = self.t_faces[(self.t_faces >= start).all(dim=1)] - start
        self.garment_neighbour = reference_neighbours(self.garment_faces, self.num_gaussians - start)

    def garment_rotations(self, positions: torch.Tensor) -> torch.Tensor:
        """``[..., Vg, 3, 3]`` local surface rotations of the garment from rest to ``positions [..., Vg, 3]``."""
        rest = self.t_verts[self.garment_index]
        return surface_rotations(rest, positions, self.garment_faces, self.garment_neighbour)

    # ----- per-frame offsets -------------------------------------------------------------------------

    def cloth_offsets(
        self,
        joint_6d: torch.Tensor,
        features: torch.Tensor | None = None,
        hidden: torch.Tensor | None = None,
        root: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """CloSim on a pose window: ``joint_6d [T, P, 6]`` (and, when CloSim reads it, the root's motion
        ``root [T, 9]``, :func:`~monocloth_warp.avatar.closim.root_motion_features`) → offsets
        ``[T, Nc, 7]`` and the hidden state."""
        features = self.canonical_features() if features is None else features
        index = self.cloth_index
        influence = self.t_feature_influence[index]
        return self.closim(features[index], from_rest(joint_6d), influence, self.cloth_edges, hidden, root)

    def body_offsets(self, joint_6d: torch.Tensor, features: torch.Tensor) -> torch.Tensor:
        """Pose-dependent offsets of the non-cloth Gaussians for one frame ``[P, 6]`` → ``[N, 3]``."""
        if not self.config.body_offsets:
            return features.new_zeros((self.num_gaussians, 3))
        # The first layer on [features ‖ influence ⊗ pose] (pose_features) is features W_f⊤ + influence M:
        # the pose's 126 inputs per Gaussian are contracted with their weights once ([P, 64]), not per Gaussian.
        first, width = self.body_mlp[0], features.shape[1]
        influence = self.t_feature_influence
        weight = first.weight[:, width:].reshape(first.out_features, influence.shape[1], 6)
        per_joint = torch.einsum("pk,opk->po", from_rest(joint_6d), weight)  # [P, 64]
        hidden = torch.addmm(self._feature_product(features, first.weight[:, :width], first.bias), influence, per_joint)
        delta = self.body_mlp[1:](hidden)
        return delta * (~self.cloth)[:, None]

    def canonical_frame(self, cloth_offsets: torch.Tensor | None, body_offsets: torch.Tensor | None):
        """Canonical means, colours ``[N,3]`` in [0,1] and scales of one frame, given its offsets.

        ``cloth_offsets`` is ``[Nc, 7]`` (Δx, Δc, Δs of the cloth Gaussians) or None.
        """
        means = self.canonical_positions()
        color = self.color
        log_scale = self.log_scale.expand(-1, 3)
        if body_offsets is not None:
            means = means + body_offsets
        if cloth_offsets is not None and cloth_offsets.shape[0]:
            dx, dc, ds = split_offsets(cloth_offsets)
            index = self.cloth_index
            means = means.index_add(0, index, dx)
            color = color.index_add(0, index, dc)
            log_scale = log_scale.index_add(0, index, ds.expand(-1, 3))
        return means, torch.sigmoid(color), log_scale.exp()

    # ----- posing ------------------------------------------------------------------------------------

    @property
    def template(self) -> AvatarTemplate:
        return AvatarTemplate(**{name: getattr(self, f"t_{name}") for name in AvatarTemplate.__dataclass_fields__})

    def posed(
        self,
        bone_transforms: torch.Tensor,
        cloth_offsets: torch.Tensor | None = None,
        body_offsets: torch.Tensor | None = None,
        cloth_prob: torch.Tensor | None = None,
        garment: torch.Tensor | None = None,
    ) -> PosedGaussians:
        """The avatar in one pose: ``bone_transforms [1, J, 4, 4]`` canonical → posed (world frame).

        ``cloth_prob [N]`` is composited as the cloth channel (default: the cloth set as 0/1).
        ``garment [Vg, 3]``: the simulated garment mesh in this frame (world), for an avatar with a
        garment; its Gaussians sit on it (:func:`~monocloth_warp.avatar.garment.garment_means`)
        instead of being skinned. Without it they are skinned like the rest (the rest shape posed).
        With a shading model the colours are the albedos shaded by the light in this pose (:mod:`.shading`).
        """
        means_c, colors, scales = self.canonical_frame(cloth_offsets, body_offsets)
        means, quats, _ = pose_gaussians(
            means_c, self.rotation, bone_transforms, self.t_skin_weights, self.t_skin_indices
        )
        means, quats = means[0], quats[0]
        if garment is not None and self.has_garment:
            rows = self.garment_index
            rotations = self.garment_rotations(garment)
            on_garment = garment_means(garment, rotations, means_c[rows] - self.t_verts[rows])
            means = means.index_copy(0, rows, on_garment)
            quats = quats.index_copy(0, rows, rotate_quats(rotations, self.rotation[rows]))
        normals = vertex_normals(means, self.t_faces)
        if self.shading is not None:
            colors = self.shading(colors, means, bone_transforms, self.template, self.cloth)
        prob = self.cloth.to(means.dtype) if cloth_prob is None else cloth_prob
        return PosedGaussians(means, quats, scales, self.opacities(), colors, normals, prob)

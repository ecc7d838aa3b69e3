"""A garment mesh of the avatar's own for a loose skirt or dress, simulated along the motion.

Cloth Gaussians bound to body-template vertices cannot follow a garment that slides over the body:
the thigh Gaussian that carries a piece of print in one frame sits under another piece in the next,
and its colour averages the two. After the cloth decomposition this module gives the cloth layer a
mesh of its own, and the cloth Gaussians ride on it (one per garment vertex):

1. **Built from the decomposition** (:func:`fit_hanging_garment`): a hanging tube
   (:func:`~monocloth_warp.cloth.garments.make_hanging`) from the top of the cloth set to its hem,
   around the canonical body. Its length and flare are the few numbers a video fixes: every
   candidate of a small grid is posed into some training frames and the one whose silhouette best
   matches the frames' 2D cloth masks (intersection over union) wins. The tube hangs from the
   bodice (a dress) or the waistband (a skirt), whose rings are pinned to the body by skinning.
2. **Simulated** (:func:`simulate_garment`): the project's XPBD solver drives the mesh along the
   whole sequence, training and held-out frames in order, against the fitted body (the avatar's body
   model in the fit's poses), from the build pose through a short settling pre-roll. The held-out
   frames continue the simulation of the frames before them; a new motion is simulated from its
   own start.
3. **Posed** (:func:`garment_means`): each cloth Gaussian sits at its simulated vertex plus its
   learned offset (static and CloSim's per-frame one), turned with the surface's local frame
   (:func:`surface_rotations`), so CloSim predicts the residual of the simulation, not the whole motion.

The stretch and bending terms then have the garment's own rest shape, not the skin-tight template.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from monocloth_warp.cloth import ClothSolverConfig, Garment
from monocloth_warp.cloth.garments import make_hanging
from monocloth_warp.cloth.wearing import build_pose, garment_body, simulate, torso_weights
from monocloth_warp.kernels import rasterize_gaussians, skin_points

from .rigging import LOOSE_GARMENTS, hip_skinning, leg_bones
from .transfer import vertex_frames

CLOTH_LAYERS = ("auto", "garment", "template")
# What the avatar stores to simulate its garment, in this order: ClothSolverConfig fields (the
# physical parameters, then the substeps) and the pre-roll's length in seconds.
PHYSICS = ("density", "stretch_compliance", "bend_compliance", "damping", "friction", "substeps", "settle_seconds")


@dataclass(frozen=True)
class GarmentConfig:
    """How the garment mesh of a loose garment is built and simulated.

    Attributes:
        layer: ``"garment"`` (cloth Gaussians on a simulated garment mesh), ``"template"`` (on the
            body template, skinned) or ``"auto"``: ``garment`` when the subject's metadata names a
            dress or skirt, as :func:`~monocloth_warp.avatar.rigging.resolve_cloth_skinning` decides.
        spacing: target edge length of the garment mesh, metres (one cloth Gaussian per vertex).
        ease: clearance of the bodice or waistband from the body, metres.
        hem_shifts: candidate hems, metres below (negative: above) the lowest cloth Gaussian.
        flares: candidate flares, radius growth per metre below the hips.
        search_frames: training frames the candidates' silhouettes are compared on.
        substeps: solver substeps per frame; settle_seconds: pre-roll from the build pose.
    """

    layer: str = "auto"
    spacing: float = 0.025
    ease: float = 0.015
    hem_shifts: tuple[float, ...] = (-0.1, -0.05, 0.0, 0.05, 0.1, 0.15)
    flares: tuple[float, ...] = (0.0, 0.2, 0.4, 0.6, 0.8)
    search_frames: int = 8
    substeps: int = 10
    settle_seconds: float = 1.0

    def __post_init__(self) -> None:
        if self.layer not in CLOTH_LAYERS:
            raise ValueError(f"model.garment.layer: expected one of {CLOTH_LAYERS}, got {self.layer!r}")
        for name in ("spacing", "ease"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and 0.005 <= value <= 0.2):
                raise ValueError(f"model.garment.{name}: expected metres in [0.005, 0.2], got {value!r}")
        for name in ("hem_shifts", "flares"):
            values = getattr(self, name)
            if not (isinstance(values, (tuple, list)) and values and all(isinstance(v, (int, float)) for v in values)):
                raise ValueError(f"model.garment.{name}: expected a non-empty list of numbers, got {values!r}")
            object.__setattr__(self, name, tuple(float(v) for v in values))
        if any(f < 0 for f in self.flares):
            raise ValueError(f"model.garment.flares: expected values >= 0, got {self.flares!r}")
        for name, low in (("search_frames", 1), ("substeps", 1)):
            value = getattr(self, name)
            if not (isinstance(value, int) and not isinstance(value, bool) and value >= low):
                raise ValueError(f"model.garment.{name}: expected an integer >= {low}, got {value!r}")
        if not (isinstance(self.settle_seconds, (int, float)) and 0 <= self.settle_seconds <= 10):
            raise ValueError(f"model.garment.settle_seconds: expected seconds in [0, 10], got {self.settle_seconds!r}")


def resolve_cloth_layer(choice: str, metadata) -> str:
    """``"garment"`` or ``"template"`` for a :attr:`GarmentConfig.layer` choice and a subject's metadata."""
    if choice not in CLOTH_LAYERS:
        raise ValueError(f"model.garment.layer: expected one of {CLOTH_LAYERS}, got {choice!r}")
    if choice != "auto":
        return choice
    garment = metadata.get("garment") if isinstance(metadata, dict) else None
    name = garment.get("name") if isinstance(garment, dict) else None
    return "garment" if name in LOOSE_GARMENTS else "template"


@dataclass(frozen=True, eq=False)
class AvatarGarment:
    """A garment mesh in the avatar's canonical frame, ready to attach (:meth:`GaussianAvatar.attach_garment`).

    Attributes:
        verts: ``[V, 3]`` rest positions (canonical frame). faces: ``[F, 3]`` int64.
        pinned: ``[P]`` int64 vertices that follow the body by skinning.
        skin_indices, skin_weights: ``[V, K]`` skinning (leg bones handed to the pelvis: the garment hangs).
        feature_influence: ``[V, 21]`` pose-feature influence from the unchanged (leg-following) weights,
            so CloSim's input at the hem still hears the knees.
        physics: ``[len(PHYSICS)]`` float64 values of :data:`PHYSICS` (solver settings, pre-roll).
        summary: how it was chosen, for the log.
    """

    verts: torch.Tensor
    faces: torch.Tensor
    pinned: torch.Tensor
    skin_indices: torch.Tensor
    skin_weights: torch.Tensor
    feature_influence: torch.Tensor
    physics: torch.Tensor
    summary: str = ""


def physics_tensor(config: ClothSolverConfig, settle_seconds: float) -> torch.Tensor:
    """``[len(PHYSICS)]`` float64 values of :data:`PHYSICS` (the avatar's ``garment_physics``)."""
    values = [float(getattr(config, name)) for name in PHYSICS[:-1]] + [float(settle_seconds)]
    return torch.tensor(values, dtype=torch.float64)


def solver_config(physics: torch.Tensor, fps: float) -> tuple[ClothSolverConfig, float]:
    """The solver settings at ``fps`` and the pre-roll seconds stored in ``physics`` (:data:`PHYSICS`)."""
    values = dict(zip(PHYSICS, physics.tolist(), strict=True))
    settle = values.pop("settle_seconds")
    values["substeps"] = int(round(values["substeps"]))
    return ClothSolverConfig(fps=fps, **values), settle


def _sparse(dense: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The ``k`` largest weights of each row of ``dense [V, J]``, renormalised: ``(indices, weights) [V, k]``."""
    weights, indices = dense.topk(k, dim=1)
    return indices, weights / weights.sum(1, keepdim=True).clamp_min(1e-12)


def _skinning(body, verts: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Hanging skinning ``(indices, weights) [V, k]`` of canonical garment vertices and the pose-feature
    influence ``[V, P]`` of their unchanged weights."""
    from .template import feature_influence

    dense = torso_weights(body, verts, body.template.verts)
    indices, weights = _sparse(dense, k)
    influence = feature_influence(body, indices, weights)
    legs, root = leg_bones(body)
    hanging = hip_skinning(indices, torch.ones(indices.shape[0], dtype=torch.bool), legs, root)
    return hanging, weights, influence


def _silhouette_iou(
    posed: torch.Tensor, radius: float, viewmats: torch.Tensor, Ks: torch.Tensor, masks: torch.Tensor
) -> float:
    """Mean IoU of the splatted garment vertices ``posed [C, V, 3]`` (discs of ``radius``) with ``masks [C, H, W]``."""
    height, width = masks.shape[1:]
    scores = []
    for c in range(posed.shape[0]):
        n = posed.shape[1]
        _, alpha, _, _ = rasterize_gaussians(
            posed[c], posed.new_tensor([1.0, 0.0, 0.0, 0.0]).expand(n, 4), posed.new_full((n, 3), radius),
            posed.new_ones(n), posed.new_ones((n, 1)), viewmats[c : c + 1], Ks[c : c + 1], width, height,
        )  # fmt: skip
        drawn, seen = alpha[0, ..., 0] > 0.5, masks[c] > 0.5
        union = (drawn | seen).sum()
        scores.append(float((drawn & seen).sum() / union.clamp_min(1)))
    return float(np.mean(scores))


def fit_hanging_garment(
    body,
    cloth_verts: torch.Tensor,
    frames: Sequence[tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]],
    config: GarmentConfig,
    skin_columns: int,
    log: Callable[[str], None] | None = None,
) -> AvatarGarment:
    """The hanging garment whose silhouette best matches the cloth masks of ``frames``.

    Args:
        body: the body model (its base mesh is what the tube is built around).
        cloth_verts: ``[M, 3]`` canonical positions of the cloth Gaussians' template vertices (the
            decomposition's cloth set): they give the garment's top and the hem's starting guess.
        frames: ``(pose [1, J, 3, 3], transl [1, 3], viewmat [4, 4], K [3, 3], cloth mask [H, W])`` of
            training frames, on the body's device.
        config: the candidate grid and mesh spacing.
        skin_columns: ``K`` of the avatar's sparse skinning.
    """
    # Built around the body in the build pose (the canonical star with the arms raised, so no hand is
    # inside a ring); the garment's skinning has no arm bones, so that is its canonical shape too.
    described = garment_body(body, build_pose(body))
    lm = described.landmarks
    y = cloth_verts[:, 1].detach().cpu().double().numpy()
    top, lowest = float(np.quantile(y, 0.99)), float(np.quantile(y, 0.01))
    waist = lm.waist[1]
    # A dress hangs from its bodice (pinned down to the waist); a skirt from its waistband.
    fitted = waist if top > waist + 2 * config.spacing else top
    pin_above = waist if top > waist + 2 * config.spacing else top - 1.5 * config.spacing
    pose = torch.cat([f[0] for f in frames])
    transl = torch.cat([f[1] for f in frames])
    viewmats, Ks = torch.stack([f[2] for f in frames]), torch.stack([f[3] for f in frames])
    masks = torch.stack([f[4] for f in frames])
    with torch.no_grad():
        bones, _ = body.forward(pose, transl=transl, check_values=False)
    best = None
    scores = {}
    for shift in config.hem_shifts:
        hem = lowest - shift
        if hem > top - 4 * config.spacing:
            continue
        for flare in config.flares:
            made = make_hanging(
                "garment", described, top, hem, ease=config.ease, fitted_above=fitted, flare=flare,
                spacing=config.spacing, pin_above=pin_above, attachment="fitted: hangs from the body's waist",
            )  # fmt: skip
            verts = made.verts.to(bones)
            indices, weights, _ = _skinning(body, verts.cpu(), skin_columns)
            with torch.no_grad():
                posed, _ = skin_points(verts, bones, weights.to(bones), indices.to(bones.device), check_values=False)
            score = _silhouette_iou(posed, 0.6 * config.spacing, viewmats, Ks, masks)
            scores[(shift, flare)] = score
            if best is None or score > best[0]:
                best = (score, shift, flare, made)
    if best is None:
        raise ValueError(
            f"the cloth set spans {top - lowest:.3f} m vertically: too short for a hanging garment "
            f"(model.garment.hem_shifts {config.hem_shifts} leave no hem below its top)"
        )
    score, shift, flare, made = best
    indices, weights, influence = _skinning(body, made.verts, skin_columns)
    summary = (
        f"garment mesh: {made.verts.shape[0]} vertices, {100 * (top - lowest + shift):.0f} cm long "
        f"(hem {100 * shift:+.0f} cm below the cloth set's), flare {flare:.2f}; cloth-mask IoU {score:.3f} "
        f"(worst candidate {min(scores.values()):.3f}, {len(scores)} tried on {masks.shape[0]} frames)"
    )
    if log is not None:
        log(summary)
    return AvatarGarment(
        verts=made.verts.float(),
        faces=made.faces,
        pinned=made.pinned,
        skin_indices=indices,
        skin_weights=weights.float(),
        feature_influence=influence,
        physics=physics_tensor(ClothSolverConfig(substeps=config.substeps), config.settle_seconds),
        summary=summary,
    )


def simulate_garment(
    avatar,
    body,
    pose: torch.Tensor,
    transl: torch.Tensor,
    fps: float,
    *,
    log: Callable[[str], None] | None = None,
) -> torch.Tensor:
    """The avatar's garment simulated along a motion: ``[F, Vg, 3]`` world positions (avatar's device).

    Args:
        avatar: a :class:`~monocloth_warp.avatar.GaussianAvatar` with a garment attached.
        body: its body model (the collider: the base mesh in each pose).
        pose: ``[F, J, 3, 3]``, transl: ``[F, 3]``, frame for frame at ``fps``.

    The solver's settings and the pre-roll from the build pose are the avatar's (``garment_physics``).
    """
    if not avatar.has_garment:
        raise ValueError("avatar: has no garment mesh to simulate (fitted with model.garment.layer 'template')")
    device = avatar.offset.device
    rows = avatar.garment_index
    rest = avatar.t_verts[rows].detach()
    start = build_pose(body).to(device)
    with torch.no_grad():
        bones, _ = body.forward(start, check_values=False)
        initial, _ = skin_points(
            rest, bones, avatar.t_skin_weights[rows], avatar.t_skin_indices[rows], check_values=False
        )
    dense = torch.zeros(rest.shape[0], body.num_joints, device=device)
    dense.scatter_add_(1, avatar.t_skin_indices[rows], avatar.t_skin_weights[rows])
    garment = Garment(
        name="avatar garment", verts=initial[0], faces=avatar.garment_faces, uvs=torch.zeros(0, 2),
        uv_faces=torch.zeros(0, 3, dtype=torch.int64), skin_weights=dense, pinned=avatar.garment_pinned,
    )  # fmt: skip
    solver, settle_seconds = solver_config(avatar.garment_physics.cpu(), fps)
    return simulate(
        body, garment, start, pose.detach(), transl.detach(), solver, settle_seconds=settle_seconds, rest=rest,
        device=device, log=log,
    )  # fmt: skip


def surface_rotations(rest: torch.Tensor, posed: torch.Tensor, faces: torch.Tensor, neighbours: torch.Tensor):
    """``[..., V, 3, 3]`` rotations taking each vertex's local surface frame
    (:func:`~monocloth_warp.avatar.transfer.vertex_frames`) at ``rest [V, 3]`` to ``posed [..., V, 3]``."""
    return vertex_frames(posed, faces, neighbours) @ vertex_frames(rest, faces, neighbours).transpose(-1, -2)


def garment_means(positions: torch.Tensor, rotations: torch.Tensor, deltas: torch.Tensor) -> torch.Tensor:
    """Cloth Gaussian centres on the simulated garment: ``positions + R · deltas`` (all ``[..., V, 3]``)."""
    return positions + (rotations @ deltas[..., None])[..., 0]


__all__ = [
    "CLOTH_LAYERS",
    "AvatarGarment",
    "GarmentConfig",
    "fit_hanging_garment",
    "garment_means",
    "resolve_cloth_layer",
    "simulate_garment",
    "surface_rotations",
]

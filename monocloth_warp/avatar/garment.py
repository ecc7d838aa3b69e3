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

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from monocloth_warp.cloth import ClothSolverConfig, Garment
from monocloth_warp.cloth.garments import make_hanging
from monocloth_warp.cloth.wearing import build_pose, garment_body, simulate, torso_weights
from monocloth_warp.kernels import rasterize_gaussians, skin_points

from .cloth_binding import vertex_frames
from .cloth_skinning import LegGapEvidence, hip_skinning, leg_bones

CLOTH_LAYERS = ("auto", "garment", "template")
# What the avatar stores to simulate its garment, in this order: ClothSolverConfig fields (the
# physical parameters, then the substeps) and the pre-roll's length in seconds.
PHYSICS = ("density", "stretch_compliance", "bend_compliance", "damping", "friction", "substeps", "settle_seconds")


@dataclass(frozen=True)
class GarmentConfig:
    """How the garment mesh of a loose garment is built and simulated.

    Attributes:
        layer: ``"garment"`` (cloth Gaussians on a simulated garment mesh), ``"template"`` (on the
            body template, skinned; the default, which measures better held-out PSNR on the default
            subject, see the README) or ``"auto"``: ``garment`` when the video shows a skirt or dress
            (cloth between the thighs, :func:`~monocloth_warp.avatar.cloth_skinning.leg_gap_evidence`).
        spacing: target edge length of the garment mesh, metres (one cloth Gaussian per vertex).
        ease: clearance of the bodice or waistband from the body, metres.
        hem_shifts: candidate hems, metres below (negative: above) the lowest cloth Gaussian.
        flares: candidate flares, radius growth per metre below the hips.
        search_frames: training frames the candidates' silhouettes are compared on.
        simulated: how many of the best flares (each with its best hem) are compared simulated (0: none).
        bend_scales, dampings: the physical parameters the simulated winner is tried with: factors of
            the solver's bend compliance (larger is floppier) and damping values (1/s).
        substeps: solver substeps per frame; settle_seconds: pre-roll from the build pose.
    """

    layer: str = "template"
    spacing: float = 0.025
    ease: float = 0.015
    hem_shifts: tuple[float, ...] = (-0.1, -0.05, 0.0, 0.05, 0.1, 0.15)
    flares: tuple[float, ...] = (0.0, 0.2, 0.4, 0.6, 0.8)
    search_frames: int = 8
    simulated: int = 3
    bend_scales: tuple[float, ...] = (1.0,)
    dampings: tuple[float, ...] = (0.5,)
    substeps: int = 10
    settle_seconds: float = 1.0

    def __post_init__(self) -> None:
        if self.layer not in CLOTH_LAYERS:
            raise ValueError(f"model.garment.layer: expected one of {CLOTH_LAYERS}, got {self.layer!r}")
        for name in ("spacing", "ease"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and 0.005 <= value <= 0.2):
                raise ValueError(f"model.garment.{name}: expected metres in [0.005, 0.2], got {value!r}")
        for name in ("hem_shifts", "flares", "bend_scales", "dampings"):
            values = getattr(self, name)
            if not (isinstance(values, (tuple, list)) and values and all(isinstance(v, (int, float)) for v in values)):
                raise ValueError(f"model.garment.{name}: expected a non-empty list of numbers, got {values!r}")
            object.__setattr__(self, name, tuple(float(v) for v in values))
        for name in ("flares", "dampings"):
            if any(v < 0 for v in getattr(self, name)):
                raise ValueError(f"model.garment.{name}: expected values >= 0, got {getattr(self, name)!r}")
        if any(v <= 0 for v in self.bend_scales):
            raise ValueError(f"model.garment.bend_scales: expected values > 0, got {self.bend_scales!r}")
        for name, low in (("search_frames", 1), ("simulated", 0), ("substeps", 1)):
            value = getattr(self, name)
            if not (isinstance(value, int) and not isinstance(value, bool) and value >= low):
                raise ValueError(f"model.garment.{name}: expected an integer >= {low}, got {value!r}")
        if not (isinstance(self.settle_seconds, (int, float)) and 0 <= self.settle_seconds <= 10):
            raise ValueError(f"model.garment.settle_seconds: expected seconds in [0, 10], got {self.settle_seconds!r}")


def resolve_cloth_layer(choice: str, evidence: LegGapEvidence | None = None) -> str:
    """``"garment"`` or ``"template"`` for a :attr:`GarmentConfig.layer` choice; ``"auto"`` needs the
    video's :class:`~monocloth_warp.avatar.cloth_skinning.LegGapEvidence` (a skirt or dress gets a garment)."""
    if choice not in CLOTH_LAYERS:
        raise ValueError(f"model.garment.layer: expected one of {CLOTH_LAYERS}, got {choice!r}")
    if choice != "auto":
        return choice
    if evidence is None:
        raise ValueError("model.garment.layer 'auto': needs the video's leg-gap evidence (leg_gap_evidence)")
    return "garment" if evidence.loose else "template"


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


@dataclass(frozen=True)
class SearchMotion:
    """The motion the simulated stage of :func:`fit_hanging_garment` drives candidates along:
    ``pose [F, J, 3, 3]``, ``transl [F, 3]`` from the video's first frame at ``fps``, and ``frames [K]``,
    the index in it of each frame the candidates are compared on (the ``frames`` argument's order)."""

    pose: torch.Tensor
    transl: torch.Tensor
    fps: float
    frames: torch.Tensor


def fit_hanging_garment(
    body,
    cloth_verts: torch.Tensor,
    frames: Sequence[tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]],
    config: GarmentConfig,
    skin_columns: int,
    log: Callable[[str], None] | None = None,
    motion: SearchMotion | None = None,
) -> AvatarGarment:
    """The hanging garment whose silhouette best matches the cloth masks of ``frames``.

    Two stages: every (hem, flare) of the grid is skinned rigidly into the frames and compared (a
    garment at rest, cheap); then, given ``motion``, the best hem of each of the ``config.simulated``
    best flares is simulated along it and compared again, where the fabric drapes and swings, and
    the winner is simulated with each of the physical parameters of ``config.bend_scales`` ×
    ``config.dampings`` (the fit of its physics to the video).

    Args:
        body: the body model (its base mesh is what the tube is built around).
        cloth_verts: ``[M, 3]`` canonical positions of the cloth Gaussians' template vertices (the
            decomposition's cloth set): they give the garment's top and the hem's starting guess.
        frames: ``(pose [1, J, 3, 3], transl [1, 3], viewmat [4, 4], K [3, 3], cloth mask [H, W])`` of
            training frames, on the body's device.
        config: the candidate grid and mesh spacing.
        skin_columns: ``K`` of the avatar's sparse skinning.
        motion: the video's motion for the simulated stage (None: the rigid stage only).
    """
    # Built around the body in the build pose (the canonical star with the arms raised, so no hand is
    # inside a ring); the garment's skinning has no arm bones, so that is its canonical shape too.
    described = garment_body(body, build_pose(body))
    waist = described.landmarks.waist[1]
    y = cloth_verts[:, 1].detach().cpu().double().numpy()
    top, lowest = float(np.quantile(y, 0.99)), float(np.quantile(y, 0.01))
    # A dress hangs from its bodice (pinned down to the waist); a skirt from its waistband.
    dress = top > waist + 2 * config.spacing
    pin_above = waist if dress else top - 1.5 * config.spacing
    pose = torch.cat([f[0] for f in frames])
    transl = torch.cat([f[1] for f in frames])
    viewmats, Ks = torch.stack([f[2] for f in frames]), torch.stack([f[3] for f in frames])
    masks = torch.stack([f[4] for f in frames])
    with torch.no_grad():
        bones, _ = body.forward(pose, transl=transl, check_values=False)
    radius = 0.6 * config.spacing
    physics = physics_tensor(ClothSolverConfig(substeps=config.substeps), config.settle_seconds)

    def build(shift: float, flare: float) -> AvatarGarment:
        made = make_hanging(
            "garment", described, top, lowest - shift, ease=config.ease, fitted_above=waist if dress else top,
            flare=flare, spacing=config.spacing, pin_above=pin_above, attachment="hangs from the body's waist",
        )  # fmt: skip
        indices, weights, influence = _skinning(body, made.verts, skin_columns)
        return AvatarGarment(made.verts.float(), made.faces, made.pinned, indices, weights.float(), influence, physics)

    rigid: dict[tuple[float, float], tuple[float, AvatarGarment]] = {}
    for shift in config.hem_shifts:
        if lowest - shift > top - 4 * config.spacing:
            continue
        for flare in config.flares:
            garment = build(shift, flare)
            verts, w, i = (t.to(bones.device) for t in (garment.verts, garment.skin_weights, garment.skin_indices))
            with torch.no_grad():
                posed, _ = skin_points(verts, bones, w, i, check_values=False)
            rigid[(shift, flare)] = (_silhouette_iou(posed, radius, viewmats, Ks, masks), garment)
    if not rigid:
        raise ValueError(
            f"the cloth set spans {top - lowest:.3f} m vertically: too short for a hanging garment "
            f"(model.garment.hem_shifts {config.hem_shifts} leave no hem below its top)"
        )
    (shift, flare), (score, garment) = max(rigid.items(), key=lambda item: item[1][0])
    stage = f"rigid IoU {score:.3f} (of {len(rigid)} candidates on {masks.shape[0]} frames)"
    if motion is not None and config.simulated > 0:

        def simulated(candidate: AvatarGarment) -> float:
            last = int(motion.frames.max()) + 1
            track = simulate_mesh(candidate, body, motion.pose[:last], motion.transl[:last], motion.fps)
            return _silhouette_iou(track[motion.frames.to(track.device)], radius, viewmats, Ks, masks)

        best_hem = {}
        for (s_, f_), (sc, g) in rigid.items():
            if f_ not in best_hem or sc > best_hem[f_][0]:
                best_hem[f_] = (sc, s_, g)
        flares = sorted(best_hem, key=lambda f_: -best_hem[f_][0])[: config.simulated]
        tried = {f_: simulated(best_hem[f_][2]) for f_ in flares}
        flare = max(tried, key=tried.get)
        score, (_, shift, garment) = tried[flare], best_hem[flare]
        grid = [
            (b_, d_)
            for b_ in config.bend_scales
            for d_ in config.dampings
            if (b_, d_) != (1.0, float(physics[PHYSICS.index("damping")]))
        ]
        for bend, damping in grid:
            values = physics.clone()
            values[PHYSICS.index("bend_compliance")] *= bend
            values[PHYSICS.index("damping")] = damping
            candidate = dataclasses.replace(garment, physics=values)
            value = simulated(candidate)
            if value > score:
                score, garment = value, candidate
        stage = (
            f"simulated IoU {score:.3f} (flares {', '.join(f'{f_:.2f}: {v:.3f}' for f_, v in tried.items())}; "
            f"{len(grid)} physics variants)"
        )
    settings = dict(zip(PHYSICS, garment.physics.tolist(), strict=True))
    where = f"{abs(100 * shift):.0f} cm {'below' if shift >= 0 else 'above'} the cloth set's lowest"
    summary = (
        f"garment mesh: {garment.verts.shape[0]} vertices, {100 * (top - lowest + shift):.0f} cm long "
        f"(hem {where}), flare {flare:.2f}, bend compliance {settings['bend_compliance']:g}, "
        f"damping {settings['damping']:g}; {stage}"
    )
    if log is not None:
        log(summary)
    return dataclasses.replace(garment, summary=summary)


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
    rows = avatar.garment_index
    garment = AvatarGarment(
        verts=avatar.t_verts[rows].detach(), faces=avatar.garment_faces, pinned=avatar.garment_pinned,
        skin_indices=avatar.t_skin_indices[rows], skin_weights=avatar.t_skin_weights[rows],
        feature_influence=avatar.t_feature_influence[rows], physics=avatar.garment_physics,
    )  # fmt: skip
    return simulate_mesh(garment, body, pose, transl, fps, log=log)


def simulate_mesh(
    garment: AvatarGarment,
    body,
    pose: torch.Tensor,
    transl: torch.Tensor,
    fps: float,
    *,
    log: Callable[[str], None] | None = None,
) -> torch.Tensor:
    """:func:`simulate_garment` for a garment not (yet) attached: ``[F, V, 3]`` on ``garment.verts``' device."""
    device = garment.verts.device
    rest = garment.verts.detach()
    start = build_pose(body).to(device)
    indices, weights = garment.skin_indices.to(device), garment.skin_weights.to(device)
    with torch.no_grad():
        bones, _ = body.forward(start, check_values=False)
        initial, _ = skin_points(rest, bones, weights, indices, check_values=False)
    dense = torch.zeros(rest.shape[0], body.num_joints, device=device)
    dense.scatter_add_(1, indices, weights)
    worn = Garment(
        name="avatar garment", verts=initial[0], faces=garment.faces.to(device), uvs=torch.zeros(0, 2),
        uv_faces=torch.zeros(0, 3, dtype=torch.int64), skin_weights=dense, pinned=garment.pinned.to(device),
    )  # fmt: skip
    solver, settle_seconds = solver_config(garment.physics.cpu(), fps)
    return simulate(
        body, worn, start, pose.detach(), transl.detach(), solver, settle_seconds=settle_seconds, rest=rest,
        device=device, log=log,
    )  # fmt: skip


def surface_rotations(rest: torch.Tensor, posed: torch.Tensor, faces: torch.Tensor, neighbours: torch.Tensor):
    """``[..., V, 3, 3]`` rotations taking each vertex's local surface frame
    (:func:`~monocloth_warp.avatar.cloth_binding.vertex_frames`) at ``rest [V, 3]`` to ``posed [..., V, 3]``."""
    return vertex_frames(posed, faces, neighbours) @ vertex_frames(rest, faces, neighbours).transpose(-1, -2)


def garment_means(positions: torch.Tensor, rotations: torch.Tensor, deltas: torch.Tensor) -> torch.Tensor:
    """Cloth Gaussian centres on the simulated garment: ``positions + R · deltas`` (all ``[..., V, 3]``)."""
    return positions + (rotations @ deltas[..., None])[..., 0]


__all__ = [
    "CLOTH_LAYERS",
    "AvatarGarment",
    "GarmentConfig",
    "SearchMotion",
    "fit_hanging_garment",
    "garment_means",
    "resolve_cloth_layer",
    "simulate_garment",
    "simulate_mesh",
    "surface_rotations",
]

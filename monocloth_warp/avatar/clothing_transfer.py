"""Clothing transfer between two fitted avatars: avatar A's garment on avatar B's body, as a new avatar.

:func:`transfer_avatar` builds avatar C from A (``cloth_from``) and B (``body_from``), which must
share a template (same body model and mesh: Gaussian ``n`` of A ↔ Gaussian ``n`` of B):

* **Template and body**: B's — its canonical mesh, skinning and graph; C is posed with B's body model.
* **Gaussians**: on A's cloth set, A's Gaussians moved onto B's body by
  :func:`~.cloth_binding.transfer_cloth` (offsets carried in local vertex frames, then B's body pushed out
  of the garment), their orientations turned by the same frame change (``F_B F_Aᵀ`` per vertex),
  colours, scales and opacities copied; everywhere else, B's Gaussians.
* **Cloth set**: the union of A's and B's. Where B's own garment reaches beyond A's (B's long
  sleeves under A's dress) its Gaussians stay: C has one Gaussian per template vertex and there is
  no skin under B's garment to show instead, so they remain cloth and move with it.
* **Light** (with a shading model, which A and B must share): B's, so A's garment (its albedo) is lit
  as B's video was.
* **Networks**: B's triplane, body-offset MLP and classifier; A's CloSim. CloSim consumes canonical
  features sampled from A's triplane at A's template; those exact features travel with A's cloth
  Gaussians as C's per-Gaussian feature override (:meth:`GaussianAvatar.set_feature_override`),
  so A's CloSim sees the inputs it was trained on. (B's remaining garment Gaussians keep B's own
  features, from B's triplane.)

:func:`refit_attachment` then refits the garment–body attachment briefly where it needs it: the
canonical cloth positions are nudged, over a few poses of a built-in motion driven through the
shared forward pass (:func:`~.drive.drive_frame`, CloSim included), so the posed garment clears B's
posed body — a short descent on the body-collision penalty plus the StVK stretch energy against
the transferred garment (so it moves as a piece), with no images. It runs only if some posed cloth
point comes within the margin.
"""

from __future__ import annotations

import dataclasses

import torch

from monocloth_warp.errors import UserError
from monocloth_warp.kernels import body_collision_energy, body_signed_distance

from .cloth_binding import (
    PointAdam,
    TransferConfig,
    TransferResult,
    bind_points,
    reference_neighbours,
    resolve_penetrations,
    transfer_cloth,
    vertex_frames,
)
from .drive import drive_frame, window_half_width, window_indices, window_position
from .garment import AvatarGarment, simulate_garment
from .model import GaussianAvatar
from .physics import GarmentPhysics
from .posing import rotate_quats
from .template import AvatarTemplate

# Settings that change what a Gaussian's parameters mean: A's and B's must agree.
_SHARED_SETTINGS = ("isotropic", "learn_opacity", "triplane_channels")


@dataclasses.dataclass(frozen=True)
class RefitConfig:
    """The posed refit of the garment–body attachment (:func:`refit_attachment`).

    Attributes:
        steps: descent steps (0: no refit); each visits every sampled pose.
        motion: the built-in motion the poses come from; poses: how many, evenly spaced over it.
        margin: clearance (metres) the posed garment should keep from the posed body.
        lr: the largest move of a point per step (metres), decayed linearly to 0, so no point moves
            more than about ``lr · steps / 2``.
        collision_weight / stretch_weight: weights of the two energies, made dimensionless by the
            garment's mean edge length like :func:`~.cloth_binding.resolve_penetrations`'.
    """

    steps: int = 20
    motion: str = "turn_and_swing"
    poses: int = 4
    margin: float = 0.003
    lr: float = 5e-4
    collision_weight: float = 300.0
    stretch_weight: float = 1.0

    def __post_init__(self) -> None:
        if self.steps < 0:
            raise ValueError(f"steps: expected a non-negative count, got {self.steps}")
        if self.poses < 1:
            raise ValueError(f"poses: expected at least one pose, got {self.poses}")
        if not self.margin > 0:
            raise ValueError(f"margin: expected a positive distance in metres, got {self.margin}")
        if not self.lr > 0:
            raise ValueError(f"lr: expected a positive step in metres, got {self.lr}")
        for name in ("collision_weight", "stretch_weight"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name}: expected a non-negative weight, got {getattr(self, name)}")


@dataclasses.dataclass(frozen=True)
class RefitReport:
    """Posed cloth against the posed body over the refit's poses, before and after (plain numbers).

    ``within_margin_*``: share of (pose, cloth point) pairs closer than the margin; ``inside_*``: share
    inside the body; ``max_depth_*``: deepest penetration (metres); ``max_displacement``: largest
    move of a canonical cloth point; ``steps``: steps run (0 when nothing was within the margin).
    """

    within_margin_before: float
    within_margin_after: float
    inside_before: float
    inside_after: float
    max_depth_before: float
    max_depth_after: float
    max_displacement: float
    steps: int


def check_compatible(cloth_from: GaussianAvatar, body_from: GaussianAvatar) -> None:
    """Raise :class:`UserError` (one line) unless A's garment can be moved onto B: the same body
    template (vertex count and triangles, garment meshes aside; the shapes may differ), the same
    parameterisation settings and shading model, and a cloth set in A."""
    a, b = cloth_from, body_from
    rows_a, rows_b = int(a.garment_start), int(b.garment_start)
    if rows_a != rows_b:
        raise UserError(
            f"incompatible avatars: the garment's avatar has {rows_a} body Gaussians, the body's "
            f"{rows_b}; clothing transfer needs avatars fitted on the same template "
            "(same body model and template resolution)"
        )
    faces_a, faces_b = body_faces(a), body_faces(b)
    if faces_a.shape != faces_b.shape or not torch.equal(faces_a.cpu(), faces_b.cpu()):
        raise UserError(
            "incompatible avatars: their templates have different triangles; clothing transfer needs avatars "
            "fitted on the same template (same body model and template resolution)"
        )
    for name in _SHARED_SETTINGS:
        if getattr(a.config, name) != getattr(b.config, name):
            raise UserError(
                f"incompatible avatars: {name} is {getattr(a.config, name)} for the garment's avatar and "
                f"{getattr(b.config, name)} for the body's; fit both with the same setting"
            )
    if a.config.shading.model != b.config.shading.model:
        # With a shading model the colours are albedos, without one they hold the video's light.
        raise UserError(
            f"incompatible avatars: shading.model is {a.config.shading.model!r} for the garment's avatar and "
            f"{b.config.shading.model!r} for the body's; fit both with the same setting"
        )
    if not bool(a.cloth.any()):
        raise UserError("the garment's avatar has no cloth Gaussians (was its fit stopped before decomposition?)")


def body_faces(avatar: GaussianAvatar) -> torch.Tensor:
    """``[F, 3]`` the template triangles of the body (those of a garment mesh left out)."""
    return avatar.t_faces[(avatar.t_faces < int(avatar.garment_start)).all(dim=1)]


def without_garment(avatar: GaussianAvatar) -> GaussianAvatar:
    """A copy of ``avatar`` without its garment mesh: its body template rows, their Gaussians and all its
    networks (the avatar itself when it has no garment mesh)."""
    if not avatar.has_garment:
        return avatar
    rows = int(avatar.garment_start)
    t = avatar.template
    template = AvatarTemplate(
        verts=t.verts[:rows], faces=body_faces(avatar), skin_indices=t.skin_indices[:rows],
        skin_weights=t.skin_weights[:rows], parts=t.parts[:rows], edges=t.edges[(t.edges < rows).all(dim=1)],
        feature_influence=t.feature_influence[:rows],
    ).to("cpu")  # fmt: skip
    body = GaussianAvatar(template, avatar.config).to(avatar.t_verts.device)
    per_row = {"offset", "color", "log_scale", "rotation", "opacity"}
    state = {k: v[:rows] if k in per_row else v for k, v in avatar.state_dict().items() if not k.startswith("t_")}
    state.update({f"t_{name}": value for name, value in template.state().items()})
    state.update(cloth=torch.zeros(rows, dtype=torch.bool), garment_start=torch.tensor(rows))
    state.update(garment_pinned=state["garment_pinned"][:0], garment_physics=state["garment_physics"][:0])
    state.update(cloth_edges=state["cloth_edges"][:0], cloth_faces=state["cloth_faces"][:0])
    keep = avatar.feature_override_index < rows
    state.update(
        feature_override_index=avatar.feature_override_index[keep], feature_override=avatar.feature_override[keep]
    )
    body.load_state_dict(state)
    return body


def transfer_avatar(
    cloth_from: GaussianAvatar, body_from: GaussianAvatar, config: TransferConfig | None = None
) -> tuple[GaussianAvatar, TransferResult]:
    """Avatar C: B's body wearing A's garment (module docstring). Neither input is modified.

    Args:
        cloth_from: avatar A, whose cloth Gaussians and CloSim move. body_from: avatar B (C's body,
            template and body model). Same device.
        config: binding and canonical penetration resolution (:class:`~.cloth_binding.TransferConfig`;
            default: its defaults).

    Returns:
        C (on B's device, B's config with A's CloSim sizes) and the :class:`~.cloth_binding.TransferResult`
        of A's cloth Gaussians (positions on B, penetration report).
    """
    check_compatible(cloth_from, body_from)
    a, b = cloth_from, without_garment(body_from)
    config = TransferConfig() if config is None else config
    if a.has_garment:
        return _transfer_garment(a, b, config)
    verts_a, verts_b, faces = a.t_verts, b.t_verts, b.t_faces
    with torch.no_grad():
        positions_a, features_a = a.canonical_positions(), a.canonical_features()
    result = transfer_cloth(verts_a, verts_b, faces, positions_a, a.cloth, verts_b, faces, config)
    idx = result.indices

    c = _copy_of(b, a)
    neighbours = reference_neighbours(faces, b.num_gaussians)
    turn = vertex_frames(verts_b, faces, neighbours)[idx] @ vertex_frames(verts_a, faces, neighbours)[idx].mT
    with torch.no_grad():
        c.offset[idx] = result.offsets.to(c.offset.dtype)
        c.rotation[idx] = rotate_quats(turn, a.rotation[idx])
        for name in ("color", "log_scale", "opacity"):
            getattr(c, name)[idx] = getattr(a, name)[idx]
        # The garment keeps the rig its CloSim was trained with (a skirt hung from the hips stays so,
        # see rigging.py); the weights are the template's, the same on A and B.
        c.t_skin_indices[idx] = a.t_skin_indices[idx].to(c.t_skin_indices.device)
    # B's own override (B may itself be a transfer) stays where A's garment does not replace it.
    keep = ~a.cloth[b.feature_override_index]
    c.set_feature_override(
        torch.cat([b.feature_override_index[keep], idx]),
        torch.cat([b.feature_override[keep], features_a[idx].float()]),
    )
    c.set_cloth(a.cloth | b.cloth)
    return c, result


def _copy_of(b: GaussianAvatar, closim: GaussianAvatar) -> GaussianAvatar:
    """A new avatar with ``b``'s template and state and ``closim``'s CloSim (built on the CPU, as
    load_avatar does, then moved: the module's initialisers allocate there)."""
    c = GaussianAvatar(b.template.to("cpu"), dataclasses.replace(b.config, closim=closim.config.closim))
    c = c.to(b.t_verts.device)
    replaced = ("closim.", "feature_override", "cloth_edges", "cloth_faces")  # set by the callers
    missing, unexpected = c.load_state_dict(
        {k: v for k, v in b.state_dict().items() if not k.startswith(replaced)}, strict=False
    )
    if unexpected or any(not k.startswith(replaced) for k in missing):
        raise RuntimeError(f"avatar state does not match its own layout: missing {missing}, unexpected {unexpected}")
    c.closim.load_state_dict(closim.closim.state_dict())
    return c


def _transfer_garment(a: GaussianAvatar, b: GaussianAvatar, config: TransferConfig):
    """C = B's body wearing A's garment mesh: its rest shape moved from A's body onto B's (each vertex
    keeps its offset in the frame of its nearest body vertex, then B's body is pushed out of it),
    A's garment Gaussians, skinning, physics and CloSim; B's body Gaussians (a garment of B's on its
    template becomes part of its body)."""
    rows_a = a.garment_index
    body_a = a.t_verts[: int(a.garment_start)]
    with torch.no_grad():
        rest_a = a.t_verts[rows_a]
        features_a = a.canonical_features()[rows_a]
        anchors = torch.cdist(rest_a, body_a).argmin(dim=1)
        bound = bind_points(body_a, b.t_verts, b.t_faces, rest_a, anchors, config.offset_scaling).detach()
    positions, report = resolve_penetrations(bound, a.garment_faces, b.t_verts, b.t_faces, config)
    garment = AvatarGarment(
        verts=positions, faces=a.garment_faces, pinned=a.garment_pinned, skin_indices=a.t_skin_indices[rows_a],
        skin_weights=a.t_skin_weights[rows_a], feature_influence=a.t_feature_influence[rows_a],
        physics=a.garment_physics,
    )  # fmt: skip
    c = _copy_of(b, a)
    c.attach_garment(garment)
    rows_c = c.garment_index
    with torch.no_grad():
        for name in ("offset", "color", "log_scale", "rotation", "opacity"):
            getattr(c, name)[rows_c] = getattr(a, name)[rows_a]
    c.set_feature_override(
        torch.cat([b.feature_override_index, rows_c]), torch.cat([b.feature_override, features_a.float()])
    )
    return c, TransferResult(rows_c, positions, positions - b.t_verts[anchors], bound, report)


def refit_attachment(
    avatar: GaussianAvatar,
    body,
    window_seconds: float,
    config: RefitConfig = RefitConfig(),
    *,
    use_closim: bool = True,
) -> RefitReport:
    """Nudge the avatar's canonical cloth positions so the posed garment clears the posed body (in place).

    Args:
        avatar: the transferred avatar (its ``offset`` rows of the cloth set are updated).
        body: its body model (B's), same device.
        window_seconds: CloSim's window half-width Δt in seconds (the avatar file's).
        use_closim: pose the garment with CloSim's offsets (False for a garment fitted without it).
        config: :class:`RefitConfig`.
    """
    from monocloth_warp.body import builtin_motion

    motion = builtin_motion(config.motion, body)
    half_width = window_half_width(window_seconds, motion.fps)
    centres = torch.linspace(0, motion.num_frames - 1, config.poses).round().long().tolist()
    windows = [window_indices(t, half_width, motion.num_frames) for t in centres]
    cloth, faces = avatar.cloth, avatar.cloth_faces
    skin_faces = body.template.faces
    # A garment mesh is simulated against the body, which keeps it clear: measured, never nudged.
    track = simulate_garment(avatar, body, motion.poses, motion.transl, motion.fps) if avatar.has_garment else None
    trainable = [p for p in avatar.parameters() if p.requires_grad]
    for p in trainable:
        p.requires_grad_(False)
    offset = avatar.offset
    start = offset.detach().clone()
    try:
        with torch.no_grad():
            features = avatar.canonical_features()
            rest = avatar.canonical_positions()[cloth].detach()

        def posed(t: int, window: list[int]):
            frame = drive_frame(
                avatar,
                body,
                motion.poses[window],
                motion.poses[t : t + 1],
                motion.transl[t : t + 1],
                window_position(window, t),
                use_closim=use_closim,
                features=features,
                garment=None if track is None else track[t],
                window_transl=motion.transl[window],
            )
            return frame.gaussians.means[cloth], frame.body_verts[0]

        poses = list(zip(centres, windows, strict=True))

        def measure() -> torch.Tensor:
            with torch.no_grad():
                return torch.cat([body_signed_distance(*posed(t, w), skin_faces, check_values=False) for t, w in poses])

        before = measure()
        steps = config.steps if bool((before < config.margin).any()) and track is None else 0
        if steps:
            offset.requires_grad_(True)
            physics = GarmentPhysics(faces, rest)
            inv_sq = physics.inverse_square_edge if faces.numel() else 1.0
            optimizer = PointAdam(offset, config.lr)
            mask = cloth[:, None].to(offset.dtype)
            for step in range(steps):
                total = offset.new_zeros(())
                for t, w in poses:
                    points, body_verts = posed(t, w)
                    energy = body_collision_energy(
                        points, body_verts, skin_faces, margin=config.margin, check_values=False
                    )
                    total = total + config.collision_weight * inv_sq * energy.sum()
                    if faces.numel() and config.stretch_weight > 0:
                        total = total + config.stretch_weight * inv_sq * physics.stretch(points)
                (grad,) = torch.autograd.grad(total, offset)
                offset.grad = grad * mask
                optimizer.step(1.0 - step / steps)
            offset.grad = None
        after = measure() if steps else before
    finally:
        offset.requires_grad_(False)
        for p in trainable:
            p.requires_grad_(True)
    return RefitReport(
        within_margin_before=float((before < config.margin).double().mean()),
        within_margin_after=float((after < config.margin).double().mean()),
        inside_before=float((before < 0).double().mean()),
        inside_after=float((after < 0).double().mean()),
        max_depth_before=float((-before.min()).clamp_min(0)),
        max_depth_after=float((-after.min()).clamp_min(0)),
        max_displacement=float((offset.detach() - start).norm(dim=-1).max()),
        steps=steps,
    )

"""The fitting loop: two stages over one monocular video.

1. Decomposition (``optim.decomposition_steps``): canonical Gaussians, triplane, pose-dependent body
   offsets and the cloth classifier are trained together; the classifier's probability is rendered
   as a splatting channel against the 2D cloth masks. At the end the cloth set is fixed
   (:func:`~monocloth_warp.training.decompose.refine_cloth_set`).
2. Full model: CloSim predicts offsets of the cloth Gaussians over the pose window
   ``{T−Δt, T, T+Δt}``; supervision is at a random time ``t`` of the window with linearly
   interpolated offsets (the paper's sampling strategy), with all loss terms of :mod:`.losses`
   and the physics-informed cloth terms.

Per-frame pose corrections are learned throughout (monocular pose estimates are noisy).

With ``optim.validation_frames`` a few training frames are held back and the fit ends with the state
that rendered them best (:mod:`.validation`).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from pathlib import Path

import roma
import torch
from tqdm.auto import tqdm

from monocloth_warp.avatar import GaussianAvatar, render, template_from_body
from monocloth_warp.avatar.closim import interpolate_offsets, native_bfloat16
from monocloth_warp.avatar.cloth_skinning import hip_skinning, leg_bones, resolve_cloth_skinning, resolve_upsampled
from monocloth_warp.avatar.drive import drive_frame, window_half_width, window_indices, window_position
from monocloth_warp.avatar.garment import (
    SearchMotion,
    fit_hanging_garment,
    garment_means,
    resolve_cloth_layer,
    simulate_garment,
)
from monocloth_warp.avatar.io import avatar_file, save_avatar
from monocloth_warp.avatar.physics import GarmentPhysics, collision_penalty
from monocloth_warp.avatar.shading import LIGHT_FRAMES, estimate_light
from monocloth_warp.body.refine import PoseCorrections, PoseFitConfig
from monocloth_warp.data import Subject
from monocloth_warp.data.files import atomic_write_bytes
from monocloth_warp.data.flow import video_flow
from monocloth_warp.data.poses import body_poses
from monocloth_warp.errors import UserError
from monocloth_warp.evaluation.protocol import EvalConfig, evaluation_poses, fit_frame_poses, validation_psnr
from monocloth_warp.kernels import body_signed_distance, skin_points
from monocloth_warp.metrics import load_lpips, psnr, rgb_loss, silhouette_loss

from . import losses
from .checkpoint import (
    load_latest,
    refuse_earlier_run,
    remove_temporaries,
    rng_state,
    save_checkpoint,
    set_rng_state,
    write_json_atomic,
)
from .config import FitConfig, OptimConfig, from_json, to_json
from .data import FitData, build_geometry_priors, video_leg_gap
from .decompose import refine_cloth_set
from .densify import Densifier
from .validation import SELECTION_FILE, Selection, hold_back

BACKGROUNDS = {"white": (1.0, 1.0, 1.0), "black": (0.0, 0.0, 0.0)}
REST_REFRESH = 100


def adam_with_schedule(groups: dict[str, list[torch.nn.Parameter]], cfg: OptimConfig):
    """Adam over the non-empty ``groups`` at ``cfg.lr`` × each group's ``cfg.lr_scale`` (1 unless given),
    and its exponential decay to ``cfg.final_lr_fraction`` at ``cfg.steps``: ``(optimizer, scheduler)``."""
    params = [
        {"params": p, "lr": cfg.lr * cfg.lr_scale.get(name, 1.0), "name": name} for name, p in groups.items() if p
    ]
    # Fused: one kernel per parameter; on the CPU, where torch's default is its for-loop, a third of the time.
    optimizer = torch.optim.Adam(params, lr=cfg.lr, eps=1e-15, fused=True)
    decay = math.log(cfg.final_lr_fraction) / max(1, cfg.steps)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda s: math.exp(decay * min(s, cfg.steps)))
    return optimizer, scheduler


def _parsed(text: str) -> FitConfig | None:
    """A checkpoint's configuration; one written before ``loss.collision_reference`` existed meant
    ``body`` (so such a run resumes only with that objective), not today's default."""
    try:
        doc = json.loads(text)
        if isinstance(doc, dict) and isinstance(doc.get("loss"), dict):
            doc["loss"].setdefault("collision_reference", "body")
        return from_json(json.dumps(doc))
    except (ValueError, TypeError):
        return None


def tensorboard_writer(folder: Path):
    """A TensorBoard ``SummaryWriter`` for ``folder``, or a :class:`UserError` saying how to get one."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError as error:  # torch's module needs the separate tensorboard package
        raise UserError(
            f"--tensorboard: needs the tensorboard package ({error}); "
            "pip install 'monocloth_warp[tensorboard]' or leave the flag off"
        ) from None
    return SummaryWriter(log_dir=str(folder))


class Trainer:
    """Fits a :class:`~monocloth_warp.avatar.GaussianAvatar` to one subject.

    Args:
        config: the resolved configuration (saved as ``config.json`` in ``run_dir``).
        subject: the video (any loader's :class:`~monocloth_warp.data.Subject`).
        body: the body model the subject's poses are for.
        body_options: the ``load_body_model`` arguments that rebuild ``body`` (stored in the avatar file).
        run_dir: where checkpoints, logs and results go.
        log: a line printer (progress bars go to stderr through tqdm).
        external: parameter groups that take gradients but that another optimiser steps (a
            pretraining's shared networks, :mod:`.pretrain`); this trainer's optimiser leaves them out.
    """

    def __init__(
        self,
        config: FitConfig,
        subject: Subject,
        body,
        body_options: dict,
        run_dir: Path,
        log: Callable[[str], None] = print,
        external: frozenset[str] = frozenset(),
    ):
        self.config, self.run_dir, self.log = config, Path(run_dir), log
        self.external = frozenset(external)
        self.body_options = body_options
        self.device = torch.device(config.device)
        torch.manual_seed(config.seed)
        self.generator = torch.Generator().manual_seed(config.seed)
        self.body = body.to(self.device)
        self.subject = subject
        self.smoothing = self._pose_smoothing(subject)  # seconds; the stored poses as every stage reads them
        self.data = FitData.from_subject(subject, self.body, self.device, pose_smoothing=self.smoothing)
        # Held-back frames stay in the sequence (windows and the garment's simulation pass through
        # them) but leave the training split: their images are never sampled, flowed or searched.
        held = hold_back(self.data.train, config.optim.validation_frames)
        self.selection = Selection(held, config.optim.early_stopping_patience)
        self._opened = False  # whether open_run accepted the run directory
        self.data.train = self.data.train[~torch.isin(self.data.train, held)]
        if self.data.normals is None and config.data.geometry_priors == "auto":
            kept_depth = self.data.depths is not None
            count = build_geometry_priors(self.data, self.body)
            self.log(
                f"geometry priors: the subject has no normals; normals{'' if kept_depth else ' and skin depth'} "
                f"of {count} training frames from the posed body and the inflated silhouettes"
            )
        self.leg_gap = None  # what the video shows between the legs, read when a choice is "auto"
        if "auto" in (config.model.upsampled, config.model.cloth_skinning, config.model.garment.layer):
            self.leg_gap = video_leg_gap(self.data, self.body)
        self.upsampled = resolve_upsampled(config.model.upsampled, self.leg_gap)
        if config.model.upsampled == "auto":
            kind = "upsampled" if self.upsampled else "base"
            self.log(f"template: {kind} (model.upsampled auto: {self.leg_gap.describe()})")
        template = template_from_body(body, upsampled=self.upsampled)
        self.avatar = GaussianAvatar(template, config.model.avatar).to(self.device)
        avatar_config = config.model.avatar
        if self.device.type == "cpu" and {avatar_config.closim.matmul, avatar_config.matmul} != {"float32"}:
            kind = {True: "bfloat16", False: "float32"}
            self.log(f"products on the CPU: CloSim's {kind[avatar_config.closim.low_precision()]} operands "
                     f"(closim.matmul {avatar_config.closim.matmul}), the classifier's and body MLP's "
                     f"{kind[avatar_config.low_precision()]} (matmul {avatar_config.matmul}); native bfloat16 on "
                     f"this CPU: {'yes' if native_bfloat16() else 'no'}")  # fmt: skip
        self.cloth_skinning = resolve_cloth_skinning(config.model.cloth_skinning, self.leg_gap)
        self.cloth_layer = resolve_cloth_layer(config.model.garment.layer, self.leg_gap)
        self.densifier = None
        if config.optim.densify.enabled:
            if self.cloth_layer == "garment":
                raise UserError(
                    "optim.densify: works on the template layer only; set model.garment.layer=template "
                    "or optim.densify.every=0"
                )
            self.densifier = Densifier(config.optim.densify, self.avatar.num_gaussians, config.optim.steps, self.device)
        self.track: torch.Tensor | None = None  # [F, Vg, 3] the garment simulated over every frame
        if config.optim.pose_refit and config.ablation.no_pose_refinement:
            raise UserError("optim.pose_refit: refits the pose corrections, which --no-pose-refinement turns off")
        self.corrections = PoseCorrections.for_body(
            self.body, self.data.pose, self.data.transl, knot_spacing=config.optim.pose_knots
        )
        for name in config.optim.frozen:
            for p in self.parameter_groups()[name]:
                p.requires_grad_(False)
        self.window = window_half_width(config.data.window_seconds, self.data.fps)
        self.optimizer, self.scheduler = self._optimizer()
        self.lpips = None
        if config.loss.lpips > 0:
            self.lpips, reason = load_lpips(device=self.device)
            if self.lpips is None:
                log(f"LPIPS loss skipped: {reason}")
        self.step = 0
        self.history: list[dict[str, float]] = []
        self.fit_seconds = 0.0
        self._running: dict[str, tuple[torch.Tensor, int]] = {}  # log sums since the last row
        self.body_faces = self.body.template.faces
        self._rest: tuple[int, torch.Tensor] | None = None
        self._clearance: tuple[torch.Tensor, torch.Tensor] | None = None
        self.flow = self._video_flow() if config.loss.flow > 0 else None

    # ----- set-up -----------------------------------------------------------------------------------

    def parameter_groups(self) -> dict[str, list[torch.nn.Parameter]]:
        """The avatar's (and the pose corrections') parameters by optimiser group
        (:data:`~.config.PARAMETER_GROUPS`; empty lists for what this avatar does not have)."""
        av = self.avatar
        latent = av.config.latent_dim > 0
        return {
            "offset": [av.offset],
            "color": [av.color],
            "log_scale": [av.log_scale],
            "rotation": [av.rotation],
            "opacity": [av.opacity] if av.opacity.requires_grad else [],
            "triplane": list(av.triplane.parameters()),
            "classifier": list(av.classifier.parameters()),
            "closim": list(av.closim.parameters()),
            "body_mlp": list(av.body_mlp.parameters()),
            "shading": [] if av.shading is None else list(av.shading.parameters()),
            "pose": [] if self.config.ablation.no_pose_refinement else list(self.corrections.parameters()),
            "latent": [av.latent] if latent else [],
            "latent_decoder": list(av.latent_decoder.parameters()) if latent else [],
        }

    def _optimizer(self):
        # Frozen groups are left out; so are external ones, which another optimiser steps (the shared
        # networks of a pretraining, training.pretrain).
        left_out = {*self.config.optim.frozen, *self.external}
        groups = {name: p for name, p in self.parameter_groups().items() if name not in left_out}
        return adam_with_schedule(groups, self.config.optim)

    def _video_flow(self) -> dict[int, tuple[torch.Tensor, torch.Tensor]]:
        """``{a: (flow [H, W, 2], valid [H, W])}`` from training frame ``a`` to ``a + 1`` where both are
        training frames (held-out images never enter the fit), on the device."""
        train = set(self.data.train.tolist())
        pairs = torch.tensor([(a, a + 1) for a in sorted(train) if a + 1 in train], dtype=torch.int64).reshape(-1, 2)
        views = self.subject.frames
        flows, valid = video_flow(views.images, views.masks, pairs)
        return {int(a): (flows[p].to(self.device), valid[p].to(self.device)) for p, a in enumerate(pairs[:, 0])}

    def _pixels(self, points: torch.Tensor, frame: int) -> torch.Tensor:
        """``points [N, 3]`` (world) → ``[N, 2]`` pixel positions in frame ``frame``'s camera."""
        view, K = self.data.viewmats[frame], self.data.Ks[frame]
        cam = points @ view[:3, :3].T + view[:3, 3]
        uv = cam @ K.T
        return uv[:, :2] / uv[:, 2:].clamp_min(1e-6)

    def screen_motion(self, frame, window: list[int], t: int) -> torch.Tensor:
        """``[N, 2]`` pixels each Gaussian moves on screen from frame ``t`` to ``t + 1`` (each in its own
        camera, as the video's flow sees it): the avatar posed at ``t + 1`` with the same window's
        CloSim offsets at that time, the same body offsets and the garment simulated to ``t + 1``."""
        av = self.avatar
        pose, transl = self.frame_poses([t + 1])
        bones, _ = self.body.forward(pose, transl=transl, check_values=False)
        offsets = None
        if frame.offsets is not None:
            offsets = interpolate_offsets(frame.offsets, window_position(window, min(t + 1, window[-1])))
        garment = None if self.track is None else self.track[t + 1]
        moved = av.posed(bones, offsets, frame.body_offsets, garment=garment).means
        return self._pixels(moved, t + 1) - self._pixels(frame.gaussians.means, t)

    def flow_term(self, rendered: torch.Tensor, t: int) -> torch.Tensor:
        """Mean |rendered − video flow| over the frame's reliable flow pixels, in image sizes."""
        flow, valid = self.flow[t]
        error = (rendered[0] - flow).abs().sum(-1)
        weight = valid.to(error.dtype)
        return (error * weight).sum() / weight.sum().clamp_min(1.0) / max(self.data.width, self.data.height)

    def background(self) -> torch.Tensor:
        name = self.config.data.background
        if name == "random":
            return torch.rand(3, generator=self.generator).to(self.device)
        return torch.tensor(BACKGROUNDS[name], device=self.device)

    @torch.no_grad()
    def initialise_colours(self, frames: int = 8, rows: torch.Tensor | None = None, region: str = "person") -> None:
        """Start Gaussians (``rows``, default all) at the mean colour they project onto in a few frames
        where they face the camera, counting only pixels of ``region``: ``person`` (the mask), ``cloth``
        (the cloth mask) or ``skin`` (the person outside the cloth mask). Given ``rows``, those that
        see no such pixel keep their colour.

        With a shading model (over at least ``LIGHT_FRAMES`` frames) the colour is each Gaussian's
        albedo under the light (the least-squares fit of albedo × shading, shadows included); the first
        call, for every Gaussian, estimates that light first
        (:func:`~monocloth_warp.avatar.shading.estimate_light`).
        """
        data, av = self.data, self.avatar
        frames = frames if av.shading is None else max(frames, LIGHT_FRAMES)
        pick = data.train[torch.linspace(0, len(data.train) - 1, min(frames, len(data.train))).long()]
        every = rows is None
        rows = torch.arange(av.num_gaussians, device=self.device) if every else rows
        seen = []
        for i in pick.tolist():
            bt, _ = self.body.forward(data.pose[i : i + 1], transl=data.transl[i : i + 1], check_values=False)
            g = av.posed(bt, garment=None if self.track is None else self.track[i])
            part = g.subset(rows)
            cam = part.means @ data.viewmats[i, :3, :3].T + data.viewmats[i, :3, 3]
            uv = cam @ data.Ks[i].T
            px = (uv[:, :2] / uv[:, 2:].clamp_min(1e-6)).long()
            inside = (px[:, 0] >= 0) & (px[:, 0] < data.width) & (px[:, 1] >= 0) & (px[:, 1] < data.height)
            px = px.clamp(
                min=torch.zeros(2, dtype=torch.long, device=self.device),
                max=torch.tensor([data.width - 1, data.height - 1], device=self.device),
            )
            facing = -(part.normals @ data.viewmats[i, :3, :3].T * torch.nn.functional.normalize(cam, dim=1)).sum(1)
            person = data.masks[i, px[:, 1], px[:, 0], 0] > 0.5
            cloth = data.cloth_masks[i, px[:, 1], px[:, 0], 0] > 0.5
            counted = {"person": person, "cloth": person & cloth, "skin": person & ~cloth}[region]
            seen.append((g, bt, data.images[i, px[:, 1], px[:, 0]], (facing.clamp_min(0) * inside * counted)[:, None]))
        if av.shading is None:
            factors = [1.0] * len(seen)
        elif every:
            factors = self._initial_light(seen)
        else:
            factors = [self._shading_factors(g, bt)[rows] for g, bt, _, _ in seen]
        total = sum(w * s * c for (_, _, c, w), s in zip(seen, factors, strict=True))
        weight = sum(w * s * s for (_, _, _, w), s in zip(seen, factors, strict=True))
        lit = weight[:, 0] > 1e-3
        colour = torch.where(lit[:, None], total / weight.clamp_min(1e-6), torch.full_like(total, 0.5))
        if not every:
            rows, colour = rows[lit], colour[lit]
        av.color[rows] = torch.logit(colour.clamp(0.02, 0.98))

    def _initial_light(self, seen: list) -> list[torch.Tensor]:
        """Set the avatar's light from ``seen`` (per frame: posed Gaussians, bone transforms, colours
        ``[N, 3]`` at the Gaussians, weights ``[N, 1]``); returns each frame's shading factors
        ``S^(1/γ)`` ``[N, 1]`` under it."""
        av, shading = self.avatar, self.avatar.shading
        surfaces = [shading.surface(g.means, bt, av.template, av.cloth) for g, bt, _, _ in seen]
        colours, weights = torch.stack([c for *_, c, _ in seen]), torch.stack([w[:, 0] for *_, w in seen])
        direction, ambient = estimate_light(
            colours, weights, torch.stack([n for _, n in surfaces]), shading.config.gamma
        )
        shading.set_light(direction, ambient)
        light = ", ".join(f"{v:.2f}" for v in shading.direction().tolist())
        self.log(f"light estimated from {len(seen)} frames: direction ({light}), ambient share {ambient:.2f}")
        return [self._shading_factors(g, bt, surface) for (g, bt, _, _), surface in zip(seen, surfaces, strict=True)]

    def _shading_factors(self, g, bt, surface=None) -> torch.Tensor:
        """``[N, 1]`` shading factors ``S^(1/γ)`` of the posed Gaussians ``g`` (bone transforms ``bt``)
        under the avatar's light; ``surface``: their lit surface, if already computed."""
        av, shading = self.avatar, self.avatar.shading
        p, n = shading.surface(g.means, bt, av.template, av.cloth) if surface is None else surface
        return shading.irradiance(p, n, av.t_faces, av.cloth).pow(1.0 / shading.config.gamma)[:, None]

    # ----- one step ---------------------------------------------------------------------------------

    @property
    def decomposed(self) -> bool:
        return self.step >= self.config.optim.decomposition_steps

    def sample_window(self) -> tuple[list[int], int, float]:
        """``(window frames [T−Δ, T, T+Δ], supervised frame t, α of t in the window)``."""
        train = self.data.train
        centre = int(train[torch.randint(len(train), (1,), generator=self.generator)])
        if self.config.ablation.no_temporal:
            return [centre, centre, centre], centre, 0.5
        window = window_indices(centre, self.window, len(self.subject))
        lo, hi = window[0], window[2]
        candidates = train[(train >= lo) & (train <= hi)]
        t = int(candidates[torch.randint(len(candidates), (1,), generator=self.generator)])
        return window, t, window_position(window, t)

    def frame_poses(self, frames: list[int]) -> tuple[torch.Tensor, torch.Tensor]:
        """Corrected poses of frames (CPU indices keep the range check off the device).

        Held-back frames keep their stored poses, as held-out frames do in evaluation: their
        corrections take no gradient, so they stay zero and no image of theirs reaches the fit.
        """
        index = torch.tensor(frames)
        if self.config.ablation.no_pose_refinement:
            index = index.to(self.device)
            return self.data.pose[index], self.data.transl[index]
        pose, transl = self.corrections(index)
        held = torch.isin(index, self.selection.frames)
        if bool(held.any()):
            held, index = held.to(self.device), index.to(self.device)
            pose = torch.where(held[:, None, None, None], self.data.pose[index], pose)
            transl = torch.where(held[:, None], self.data.transl[index], transl)
        return pose, transl

    def losses(self) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """The weighted objective of one sampled frame, and every term (and PSNR) detached for the log.

        The logged values stay tensors on the device: they are summed over a log interval and read
        (one host synchronisation) only when a row is written.
        """
        terms, psnr_value = self.terms()
        total = sum(terms.values())
        logged = {k: v.detach() for k, v in terms.items()}
        logged["total"], logged["psnr"] = total.detach(), psnr_value
        return total, logged

    def terms(self) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
        """Every weighted loss term of one sampled frame (tensors), and the frame's masked PSNR."""
        cfg, ab, data, av = self.config.loss, self.config.ablation, self.data, self.avatar
        window, t, alpha = self.sample_window()
        pose_w, transl_w = self.frame_poses([*window, t])
        features = av.canonical_features()
        prob = torch.sigmoid(av.cloth_logits(features)) if not self.decomposed else None
        # Until the cloth set is fixed the avatar is static (canonical Gaussians + LBS): pose-dependent
        # offsets learned for Gaussians that then turn out to be cloth would vanish at the hand-over.
        frame = drive_frame(
            av,
            self.body,
            pose_w[:3],
            pose_w[3:],
            transl_w[3:],
            alpha,
            use_closim=self.decomposed and not ab.no_closim,
            use_body_offsets=self.decomposed,
            cloth_prob=prob,
            features=features,
            garment=None if self.track is None else self.track[t],
            window_transl=transl_w[:3],
        )
        g, offsets, body_offsets = frame.gaussians, frame.offsets, frame.body_offsets
        bg = self.background()
        motion = self.screen_motion(frame, window, t) if self.flow is not None and t in self.flow else None
        out = render(g, data.viewmats[t : t + 1], data.Ks[t : t + 1], data.width, data.height, bg, extra=motion)
        if self.densifier is not None:
            self.densifier.watch(out.meta, self.step, data.width, data.height)
        target = data.target(t, bg)
        mask, cloth_mask = data.masks[t : t + 1], data.cloth_masks[t : t + 1]

        terms: dict[str, torch.Tensor] = {}
        l1, dssim = rgb_loss(out.rgb, target, cfg.ssim)
        terms["l1"], terms["ssim"] = cfg.l1 * l1, cfg.ssim * dssim
        if cfg.l2 > 0:
            terms["l2"] = cfg.l2 * (out.rgb - target).square().mean()
        if self.lpips is not None:
            terms["lpips"] = cfg.lpips * self.lpips(out.rgb, target).mean()
        if not ab.no_geometry:
            terms["silhouette"] = cfg.silhouette * silhouette_loss(out.alpha, mask)
            if data.normals is not None and cfg.normal > 0:
                weight = cfg.normal * self.normal_decay()
                if weight > 0:
                    inner = losses.erode(mask, cfg.normal_rim)  # the mask itself at normal_rim 0
                    terms["normal"] = weight * losses.normal_loss(out.normal, data.normals[t : t + 1], inner)
                else:  # off until the hand-over (normal_initial 0): the same zero, no graph to run back through
                    terms["normal"] = torch.zeros((), device=self.device)
            if data.depths is not None and cfg.depth > 0:
                terms["depth"] = cfg.depth * losses.depth_loss(out.depth, data.depths[t : t + 1], mask)
        if motion is not None:
            terms["flow"] = cfg.flow * self.flow_term(out.extra, t)
        if not self.decomposed:
            terms["classifier"] = cfg.classifier * losses.classifier_loss(out.cloth, cloth_mask, mask)
        elif cfg.cloth > 0 and bool(av.cloth.any()):
            cloth_only = render(
                g.subset(av.cloth_index),
                data.viewmats[t : t + 1],
                data.Ks[t : t + 1],
                data.width,
                data.height,
                torch.zeros(3, device=self.device),
                channels="rgb",
            )
            terms["cloth"] = cfg.cloth * losses.cloth_loss(cloth_only.rgb, data.images[t : t + 1], cloth_mask)
        terms["canonical_offset"] = cfg.canonical_offset * av.offset.square().sum(1).mean()
        tied = av.part_mask("face") | av.part_mask("left_hand") | av.part_mask("right_hand")
        if bool(tied.any()):
            terms["face_hands"] = cfg.face_hands * (av.offset[tied] + body_offsets[tied]).square().sum(1).mean()
        terms["offset"] = cfg.offset * body_offsets.square().sum(1).mean()
        if offsets is not None:
            terms["offset"] = terms["offset"] + cfg.offset * offsets.square().sum(-1).mean()
            if not ab.no_temporal:
                terms["temporal"] = cfg.temporal * losses.temporal_loss(offsets)
            if not ab.no_physics:
                terms.update(
                    self.physics(
                        offsets,
                        window,
                        pose_w[:3],
                        transl_w[:3],
                        g.means[av.cloth_index],
                        frame.body_verts[0],
                        lambda: self.cloth_without_offsets(frame.bone_transforms, t),
                    )
                )
        if not ab.no_pose_refinement:
            terms["pose"] = cfg.pose * self.corrections.regularizer(torch.tensor(window))
        with torch.no_grad():
            frame_psnr = psnr(out.rgb, target, mask[..., 0]).mean()
        return terms, frame_psnr

    def physics(self, offsets, window, pose_w, transl_w, posed_cloth, body_verts, unoffset) -> dict[str, torch.Tensor]:
        """Stretch, bending, collision and inertia of the cloth Gaussians' mesh (see the cloth kernels).

        With a garment mesh the window's cloth positions for the inertia term are the simulated garment
        plus the offsets (as the frame is posed); otherwise the skinned rest shape plus the offsets.
        ``unoffset()`` gives the frame's posed cloth without CloSim's offsets, the reference of the
        collision term's clearance (``loss.collision_reference``).
        """
        cfg, av = self.config.loss, self.avatar
        rest = self.cloth_rest()
        physics = GarmentPhysics(av.cloth_faces, rest)
        terms = {}
        if physics.faces.shape[0] == 0:
            return terms
        dx = offsets[..., :3]
        if cfg.stretch > 0:
            terms["stretch"] = cfg.stretch * physics.stretch(posed_cloth)
        if cfg.bending > 0:
            terms["bending"] = cfg.bending * physics.bending(rest + dx[1])
        if cfg.collision > 0:
            # body_collision_energy's k/2 · max(0, margin − d)² (k = 1), with each Gaussian's margin
            # lowered to the clearance it already had where the reference says so.
            allowed: torch.Tensor | float = cfg.collision_margin
            if cfg.collision_reference == "skinned":
                with torch.no_grad():
                    before = body_signed_distance(unoffset(), body_verts, self.body_faces, check_values=False)
                allowed = before.clamp(max=cfg.collision_margin)
            elif cfg.collision_reference == "canonical":
                allowed = self.cloth_clearance().clamp(max=cfg.collision_margin)
            distance = body_signed_distance(posed_cloth, body_verts, self.body_faces, check_values=False)
            terms["collision"] = cfg.collision * collision_penalty(distance, allowed)
        if cfg.inertia > 0:
            if self.track is not None:
                positions = self.track[window]
                deltas = av.offset[av.cloth_index] + dx
                moving = garment_means(positions, av.garment_rotations(positions), deltas)
            else:
                bt, _ = self.body.forward(pose_w, transl=transl_w, check_values=False)
                moving, _ = skin_points(
                    rest[None] + dx, bt, av.cloth_skin_weights, av.cloth_skin_indices, check_values=False
                )
            dt = self.window / self.data.fps
            terms["inertia"] = cfg.inertia * physics.inertia(moving, dt)
        return terms

    def normal_decay(self) -> float:
        """The normal term's weight factor at this step: ``loss.normal_initial`` until the cloth set is
        fixed, then ``loss.normal_final`` raised to the share of the remaining steps done."""
        final, optim = self.config.loss.normal_final, self.config.optim
        if not self.decomposed:
            return self.config.loss.normal_initial
        if final == 1.0 or optim.steps <= optim.decomposition_steps:
            return 1.0
        done = (self.step - optim.decomposition_steps) / (optim.steps - optim.decomposition_steps)
        return final ** min(1.0, done)

    @torch.no_grad()
    def cloth_without_offsets(self, bone_transforms: torch.Tensor, t: int) -> torch.Tensor:
        """Frame ``t``'s posed cloth Gaussians ``[Nc, 3]`` as they would be without CloSim's offsets: the
        rest shape skinned by ``bone_transforms``, or on the garment simulated to the frame."""
        av = self.avatar
        if self.track is not None:
            positions = self.track[t]
            return garment_means(positions, av.garment_rotations(positions), av.offset[av.cloth_index])
        rest = av.canonical_positions()[av.cloth]
        moving, _ = skin_points(
            rest[None], bone_transforms, av.cloth_skin_weights, av.cloth_skin_indices, check_values=False
        )
        return moving[0]

    @torch.no_grad()
    def cloth_clearance(self) -> torch.Tensor:
        """``[Nc]`` each cloth Gaussian's signed distance from the body in the canonical pose (the rest
        shape against the body's canonical template), refreshed with :meth:`cloth_rest`."""
        rest = self.cloth_rest()
        if self._clearance is None or self._clearance[0] is not rest:
            body = self.body.canonical_verts()[0].to(rest)
            self._clearance = (rest, body_signed_distance(rest, body, self.body_faces, check_values=False))
        return self._clearance[1]

    def cloth_rest(self) -> torch.Tensor:
        """The garment's rest shape for the physics terms: the canonical cloth Gaussians, refreshed every
        ``REST_REFRESH`` steps so the energies' rest-state precomputations are reused in between."""
        if self._rest is None or self.step - self._rest[0] >= REST_REFRESH:
            self._rest = (self.step, self.avatar.canonical_positions()[self.avatar.cloth].detach().clone())
        return self._rest[1]

    def decompose(self) -> None:
        av = self.avatar
        with torch.no_grad():
            prob = torch.sigmoid(av.cloth_logits())
        protected = av.t_parts != 0  # face and hands
        cloth = refine_cloth_set(
            prob, av.t_edges, av.t_faces, protected, threshold=self.config.model.avatar.cloth_threshold
        )
        if self.cloth_layer == "garment" and bool(cloth.any()) and self.attach_garment(cloth):
            self.log(
                f"cloth set fixed at step {self.step}: a garment mesh of {int(av.cloth.sum())} Gaussians"
                + (f"; auto: {self.leg_gap.describe()}" if self.config.model.garment.layer == "auto" else "")
            )
            return
        if self.cloth_skinning == "hips":
            legs, root = leg_bones(self.body)
            av.t_skin_indices = hip_skinning(av.t_skin_indices, cloth, legs, root)
        av.set_cloth(cloth)
        self._rest = None
        self.log(
            f"cloth set fixed at step {self.step}: {int(cloth.sum())} of {av.num_gaussians} Gaussians"
            + (", hanging from the hips (cloth_skinning 'hips')" if self.cloth_skinning == "hips" else "")
            + (f"; auto: {self.leg_gap.describe()}" if self.config.model.cloth_skinning == "auto" else "")
        )

    def attach_garment(self, cloth: torch.Tensor) -> bool:
        """Give the cloth set a garment mesh of its own (:mod:`monocloth_warp.avatar.garment`), fitted to
        the cloth masks, simulate it over the sequence and start its Gaussians at the colours they see;
        False (and a log line) when no hanging garment fits the cloth set."""
        av, data, cfg = self.avatar, self.data, self.config.model.garment
        picks = data.train[torch.linspace(0, len(data.train) - 1, min(cfg.search_frames, len(data.train))).long()]
        with torch.no_grad():
            pose, transl = self.frame_poses(picks.tolist())
        frames = [
            (pose[j : j + 1], transl[j : j + 1], data.viewmats[i], data.Ks[i], data.cloth_masks[i, ..., 0])
            for j, i in enumerate(picks.tolist())
        ]
        with torch.no_grad():
            all_pose, all_transl = evaluation_poses(
                self.subject, self.body, self.device, self.corrections, self.data.train, smoothing=self.smoothing
            )
        motion = SearchMotion(all_pose, all_transl, data.fps, picks)
        try:
            garment = fit_hanging_garment(
                self.body, av.canonical_positions()[cloth].detach(), frames, cfg, av.t_skin_indices.shape[1],
                self.log, motion,
            )  # fmt: skip
        except ValueError as error:  # a cloth set no hanging garment fits: it stays on the template
            self.log(f"no garment mesh: {error}; the cloth stays on the body template")
            return False
        av.set_cloth(cloth)
        old = av.cloth.clone()
        groups = {group["name"]: group["lr"] for group in self.optimizer.param_groups}
        states = {name: self.optimizer.state.get(p) for name, p in self._named_parameters()}
        av.attach_garment(garment)
        self.optimizer, self.scheduler = self._regrown_optimizer(groups, states)
        self._rest = None
        self.simulate()
        self.initialise_colours(rows=av.garment_index, region="cloth")
        # The Gaussians that were cloth on the body template are the body under the garment now.
        self.initialise_colours(rows=torch.nonzero(old)[:, 0], region="skin")
        return True

    def simulate(self) -> None:
        """Simulate the garment over every frame with the current poses (corrections on training frames)."""
        pose, transl = evaluation_poses(
            self.subject, self.body, self.device, self.corrections, self.data.train, smoothing=self.smoothing
        )
        self.track = simulate_garment(self.avatar, self.body, pose, transl, self.data.fps, log=self.log)

    def _named_parameters(self) -> list[tuple[str, torch.nn.Parameter]]:
        return [(name, p) for name, p in self.avatar.named_parameters() if p.requires_grad]

    def _regrown_optimizer(self, lrs: dict[str, float], states: dict[str, dict | None]):
        """A new optimiser over the avatar's (partly regrown) parameters that keeps every group's current
        rate and every parameter's Adam moments (zeros for the new rows), and the schedule's position."""
        optimizer, scheduler = self._optimizer()
        scheduler.load_state_dict(self.scheduler.state_dict())
        for group in optimizer.param_groups:
            group["lr"] = lrs[group["name"]]
        for name, p in self._named_parameters():
            state = states.get(name)
            if not state:
                continue
            grown = {}
            for key, value in state.items():
                if torch.is_tensor(value) and value.dim() and value.shape != p.shape:
                    pad = value.new_zeros((p.shape[0] - value.shape[0], *value.shape[1:]))
                    value = torch.cat([value, pad])
                grown[key] = value
            optimizer.state[p] = grown
        return optimizer, scheduler

    # ----- loop -------------------------------------------------------------------------------------

    def fit(
        self,
        resume: bool = False,
        progress: bool = True,
        tensorboard: bool = False,
        on_step: Callable[[Trainer], None] | None = None,
    ) -> None:
        """Train to ``optim.steps`` (or an early stop), checkpointing on the way; ``progress`` shows a bar
        on stderr. With held-back validation frames the trainer ends with the best-validation state.

        ``tensorboard`` also writes every logged row as scalars under ``run_dir/tensorboard`` (needs
        the ``tensorboard`` package: ``pip install 'monocloth_warp[tensorboard]'``). ``on_step(trainer)``
        runs after every step (a live viewer's snapshot, :class:`monocloth_warp.viewer.live.LiveFit`);
        its time is left out of ``fit_seconds``.
        """
        cfg = self.config.optim
        self.open_run(resume)
        checkpoints = self.run_dir / "checkpoints"
        board = tensorboard_writer(self.run_dir / "tensorboard") if tensorboard else None
        bar = tqdm(total=cfg.steps, initial=self.step, desc="fit", dynamic_ncols=True, disable=not progress)
        start = time.perf_counter() - self.fit_seconds
        # The log holds exactly the history: a resumed run drops the rows logged after its checkpoint.
        log_path = self.run_dir / "log.jsonl"
        atomic_write_bytes(log_path, "".join(json.dumps(row) + "\n" for row in self.history).encode())
        while self.step < cfg.steps and self.selection.stopped is None:
            total, values = self.step_loss()
            self.optimizer.zero_grad(set_to_none=True)
            total.backward()
            self.finish_step(values)
            if on_step is not None:
                paused = time.perf_counter()
                on_step(self)
                start += time.perf_counter() - paused
            self.fit_seconds = time.perf_counter() - start
            validated = self.validate_if_due()
            if validated or self.step % cfg.log_every == 0 or self.step == cfg.steps:
                self._write_row(log_path, board, bar, validated)
            bar.update(1)
            if self.step % cfg.checkpoint_every == 0 or self.step == cfg.steps or self.selection.stopped is not None:
                save_checkpoint(checkpoints, self.step, self.state())
        bar.close()
        if board is not None:
            board.close()
        if not bool(self.avatar.cloth.any()) and cfg.decomposition_steps >= cfg.steps:
            self.decompose()
        self._keep_best()

    def _pose_smoothing(self, subject) -> float:
        """``data.pose_smoothing`` in seconds (``auto`` resolved from the stored poses' jitter, logged)."""
        value = self.config.data.pose_smoothing
        if value != "auto":
            return float(value)
        from monocloth_warp.body.motion import auto_smoothing, pose_jitter

        pose, transl = body_poses(subject, self.body)
        jitter = pose_jitter(pose, transl)
        sigma = auto_smoothing(pose, transl, jitter=jitter) / float(subject.fps)
        self.log(
            f"pose smoothing auto: stored poses jitter {jitter['rotation_noise']:.4f} rad, "
            f"{100 * jitter['transl_noise']:.2f} cm per frame → σ = {sigma:.3f} s"
        )
        return sigma

    def open_run(self, resume: bool = False) -> None:
        """Accept the run directory (once; :meth:`fit` calls it): with ``resume`` load its newest
        checkpoint that loads, else refuse a directory that holds checkpoints; only then create it,
        remove temporaries an interrupted write left there and write ``config.json``. A refused run
        (another configuration, checkpoints without ``resume``) changes nothing in the directory."""
        if self._opened:
            return
        checkpoints = self.run_dir / "checkpoints"
        if resume and (found := load_latest(checkpoints, self.log)) is not None:
            path, state = found
            self.load_state(state)
            self.log(f"resumed from {path} at step {self.step}")
        elif self.step == 0:
            refuse_earlier_run(self.run_dir)
            self.initialise_colours()
        self.run_dir.mkdir(parents=True, exist_ok=True)
        for folder in (self.run_dir, checkpoints):
            remove_temporaries(folder, self.log)
        write_json_atomic(self.run_dir / "config.json", json.loads(to_json(self.config)))
        self._opened = True

    def step_loss(self) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """The first half of one training step (as :meth:`fit` and a pretraining run it): the cloth set is
        fixed when the decomposition ends, then the objective of one sampled frame (:meth:`losses`)."""
        if self.step in self.config.optim.pose_refit:
            self.refit_poses()
        if self.step == self.config.optim.decomposition_steps and not bool(self.avatar.cloth.any()):
            self.decompose()
        return self.losses()

    def refit_poses(self) -> None:
        """Fit every training frame's pose to its image with the avatar frozen (``optim.pose_refit``) and
        make the result the frames' corrections; their Adam moments start again.

        The fit's corrections are learned a few steps at a time while the Gaussians move under them,
        so estimated poses that are centimetres off are hardly corrected (docs/benchmarks/prepare.md);
        this is block-coordinate descent instead: the poses alone, to convergence, against the avatar
        as it is, then the avatar again. The held-out frames are never read; held-back frames keep
        their stored poses.
        """
        frames = self.data.train.tolist()
        corrections = self.corrections
        with torch.no_grad():
            pose, transl = corrections()
        config = EvalConfig(
            closim=self.decomposed and not self.config.ablation.no_closim,
            pose_fit=PoseFitConfig(steps=self.config.optim.pose_refit_steps),
        )
        fitted, fitted_transl, _ = fit_frame_poses(
            self.avatar, self.body, self.subject, frames, pose, transl, config=config, body_offsets=self.decomposed,
            window=0 if self.config.ablation.no_temporal else self.window,  # as the evaluation drives it
            track=self.track, what=f"training (step {self.step})", log=self.log,
        )  # fmt: skip
        index = torch.tensor(frames, device=self.device)
        joints = corrections.joint_indices
        with torch.no_grad():
            base = corrections.base_pose[index][:, joints]
            relative = fitted[:, joints] @ base.transpose(-1, -2)
            corrections.rotations[index] = roma.rotmat_to_rotvec(relative).to(corrections.rotations.dtype)
            if corrections.translations.requires_grad:
                corrections.translations[index] = fitted_transl - corrections.base_transl[index]
        for p in corrections.parameters():
            self.optimizer.state.pop(p, None)
        if self.track is not None:
            self.simulate()

    def finish_step(self, values: dict[str, torch.Tensor]) -> None:
        """The second half, once the gradients are in: the optimiser's and the schedule's step, the step
        count, a due densification, and the logged ``values`` added to the running sums."""
        self.optimizer.step()
        self.scheduler.step()
        self.step += 1
        if self.densifier is not None and self.densifier.due(self.step):
            self.densifier.densify(self)
        for key, value in values.items():  # each term's sum over the steps since the last row
            total_so_far, count = self._running.get(key, (0.0, 0))
            self._running[key] = (total_so_far + value, count + 1)

    def _write_row(self, log_path: Path, board, bar, validated: bool) -> None:
        """Append a row to the history, ``log.jsonl`` (and TensorBoard): each term's mean over the steps
        since the previous row (terms that start or stop inside the interval, at the decomposition,
        over the steps they were there), and this step's validation PSNR when it validated."""
        logged: dict[str, float | None] = {key: float(sum_ / count) for key, (sum_, count) in self._running.items()}
        self._running = {}
        logged["step"], logged["seconds"] = self.step, self.fit_seconds
        if validated:
            logged["val_psnr"] = self.selection.history[-1]["val_psnr"]
        self.history.append(logged)
        with log_path.open("a") as f:
            f.write(json.dumps(logged) + "\n")
        if board is not None:
            for key, value in logged.items():
                if key != "step" and value is not None:
                    board.add_scalar(f"{'val' if key == 'val_psnr' else 'train'}/{key}", value, self.step)
        postfix = {"loss": f"{logged['total']:.4f}", "psnr": f"{logged['psnr']:.2f}"}
        if validated and logged["val_psnr"] is not None:
            postfix["val"] = f"{logged['val_psnr']:.2f}"
        bar.set_postfix(**postfix)

    # ----- model selection --------------------------------------------------------------------------

    def validate_if_due(self) -> bool:
        """Validate on the held-back frames (:mod:`.validation`) every ``optim.validate_every`` steps and
        at the last, once the cloth set is fixed (the model changes its structure there); True if it did."""
        cfg = self.config.optim
        due = self.step % cfg.validate_every == 0 or self.step == cfg.steps
        if not (self.selection.enabled and self.step > cfg.decomposition_steps and due):
            return False
        self.selection.record(self.step, self.validate(), self.avatar, self.corrections)
        return True

    def validate(self) -> float | None:
        """Mean PSNR on the person of the held-back frames, rendered as evaluation renders held-out frames
        (stored poses for them, learned corrections for the training frames of their windows)."""
        ab = self.config.ablation
        with torch.no_grad():
            pose, transl = evaluation_poses(
                self.subject, self.body, self.device, self.corrections, self.data.train, smoothing=self.smoothing
            )
        frames = self.selection.frames.tolist()
        window = 0 if ab.no_temporal else self.window
        return validation_psnr(
            self.avatar, self.body, self.subject, frames, pose, transl, window=window, closim=not ab.no_closim
        )

    def _keep_best(self) -> None:
        """End with the best-validation state and say which step it is (``selection.json``)."""
        selection = self.selection
        if not selection.enabled:
            return
        best = selection.best
        if selection.stopped is not None:
            self.log(
                f"stopped early at step {selection.stopped}: validation PSNR on the person best at step "
                f"{best['step']} ({best['val_psnr']:.2f} dB)"
                if best is not None
                else f"stopped early at step {selection.stopped}: no validation gave a finite PSNR on the person"
            )
        if selection.restore(self.avatar, self.corrections):
            self.log(
                f"model selection: kept the state of step {best['step']} (validation PSNR on the person "
                f"{best['val_psnr']:.2f} dB on {selection.frames.numel()} held-back frames)"
            )
        else:
            self.log("model selection: no validation ran (none after the decomposition); kept the last state")
        write_json_atomic(self.run_dir / SELECTION_FILE, selection.summary(self.subject.frames.names))

    # ----- state ------------------------------------------------------------------------------------

    def state(self) -> dict:
        return {
            "config": to_json(self.config),
            "avatar": self.avatar.state_dict(),
            "cloth": self.avatar.cloth.cpu(),
            "corrections": self.corrections.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "rng": rng_state(self.generator),
            "history": self.history,
            "fit_seconds": self.fit_seconds,
            "log_running": {k: (v.detach().cpu(), n) for k, (v, n) in self._running.items()},
            "cloth_rest": self._rest,
            "garment_track": None if self.track is None else self.track.cpu(),
            "selection": self.selection.state(),
            "densify": None if self.densifier is None else self.densifier.state(),
            "triplane_moments": "texels",  # the triplane's Adam moments are [3, R, R, C] (load_state)
        }

    def load_state(self, state: dict) -> None:
        # Compared as configurations, not as text: a checkpoint written before a field existed (its
        # JSON lacks it) resumes when the field is at its default.
        if state["config"] != to_json(self.config) and _parsed(state["config"]) != self.config:
            raise UserError(
                f"{self.run_dir}: the checkpoint was written with another configuration; "
                "resume with the same config (see config.json) or start a new run directory"
            )
        if state["cloth"].numel() == self.avatar.num_gaussians:
            self.avatar.set_cloth(state["cloth"])
        self.avatar.load_state_dict(state["avatar"])
        # A garment or densification makes the parameters new, larger tensors: a new optimiser over them.
        self.optimizer, self.scheduler = self._optimizer()
        if self.densifier is not None:
            self.densifier.load_state(state["densify"])
        track = state.get("garment_track")
        self.track = None if track is None else track.to(self.device)
        self.corrections.load_state_dict(state["corrections"])
        self.optimizer.load_state_dict(state["optimizer"])
        if state.get("triplane_moments") != "texels":  # written while the learned tensor was the planes [3, C, R, R]
            moments = self.optimizer.state.get(self.avatar.triplane.texels, {})
            for key, value in moments.items():
                if torch.is_tensor(value) and value.dim() == 4:
                    moments[key] = value.permute(0, 2, 3, 1).contiguous()
        self.scheduler.load_state_dict(state["scheduler"])
        set_rng_state(state["rng"], self.generator)
        self.step, self.history, self.fit_seconds = state["step"], state["history"], state["fit_seconds"]
        # Checkpoints written before rows were interval means hold no sums (their rows were single steps).
        self._running = {k: (v.to(self.device), n) for k, (v, n) in state.get("log_running", {}).items()}
        rest = state["cloth_rest"]
        self._rest = None if rest is None else (rest[0], rest[1].to(self.device))
        self.selection.load(state.get("selection"))

    def avatar_data(self) -> dict:
        """The avatar file's dictionary of the avatar as it stands (:func:`avatar_file`; its tensors are
        the avatar's own on the CPU, not copies)."""
        ab = self.config.ablation
        window_seconds = 0.0 if ab.no_temporal else self.config.data.window_seconds
        subject = {"name": self.subject.name, "fps": self.data.fps}
        return avatar_file(self.avatar, self.body.name, self.body_options, subject,
                           window_seconds=window_seconds, closim=not ab.no_closim,
                           pose_smoothing=self.smoothing)  # fmt: skip

    def save_avatar(self, path: Path) -> None:
        save_avatar(path, self.avatar_data())

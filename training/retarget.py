"""SMPL / SMPL-X subjects on Anny: retarget the motion, then place the body by its silhouettes.

Users of NeuMan or PeopleSnapshot rarely have SMPL's model file, so :func:`retarget_subject` turns
such a subject into an ordinary Anny subject (``body.model == "anny"``, ``pose [N, J, 3, 3]`` +
``transl``, the fitted phenotype in ``body.shape["phenotype"]``) that the trainer, evaluation,
animation and export read unchanged:

1. **Metric world.** NeuMan's ``body_to_world`` is a similarity ``x ↦ s R x + t`` from SMPL's
   metric frame into a COLMAP scene of arbitrary scale. The subject is moved into a metric world by
   ``x ↦ x / s`` (``s`` the median of the per-frame scales, which must agree within 5 %): camera
   translations and depth priors are divided by ``s``, rotations and intrinsics are unchanged, so
   every image stays the same. Subjects without ``body_to_world`` (PeopleSnapshot) are metric already.
2. **Retarget.** :class:`~monocloth_warp.body.retarget.SmplRetarget` maps the axis-angle poses to
   Anny (root rotation ``R · G_pelvis`` with ``R`` the body-to-world rotation).
3. **Pelvis.** SMPL puts its pelvis at ``s R (J₀ + transl) + t``; ``J₀`` (SMPL's rest pelvis, from
   the model file) is unknown, so it is written ``J₀ = J₀(Anny) + δ`` with a per-sequence ``δ`` (in
   SMPL's body frame) found from the masks: first their centroids (across the view only: SMPL's
   translation is metric, and a silhouette tells depth poorly), then the silhouettes.
4. **Silhouette fit** (:func:`fit_retarget`) on up to ``key_frames`` training frames at low
   resolution: a few Anny phenotypes (bounded by a sigmoid), ``δ``, and per-frame pose and
   translation corrections (:class:`~monocloth_warp.body.refine.PoseCorrections` on the semantic
   joints), with magnitude and temporal-smoothness penalties, against the person masks; the body's
   vertices are splatted as small isotropic Gaussians by the project's rasteriser. Where SMPL's
   joints can be computed (the user's SMPL-X file; a marked hook for SMPL), they are an extra term.
   The corrections of other frames are interpolated linearly between key frames (held-out frames
   never contribute a mask).

The result is cached as ``retarget.npz`` in the run folder (:func:`retarget_subject`), so resuming a
fit and ``monocloth eval`` use the same poses without refitting.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import numpy as np
import roma
import torch

from monocloth_warp.avatar.posing import vertex_normals
from monocloth_warp.body.anny_model import PHENOTYPES
from monocloth_warp.body.base import BodyModel
from monocloth_warp.body.refine import PoseCorrections
from monocloth_warp.body.retarget import SmplRetarget, check_rotvec, smpl_rotvecs
from monocloth_warp.body.rig import SEMANTIC_JOINTS
from monocloth_warp.data import Body, Subject, Views
from monocloth_warp.data.files import write_npz
from monocloth_warp.errors import UserError
from monocloth_warp.kernels import rasterize_gaussians

SMPL_MODELS = ("smpl", "smplx")
CACHE_FILE = "retarget.npz"
_FORMAT = 1
_KEYS = ("pose", "transl", "phenotype", "world_scale", "pelvis_offset", "key_frames", "silhouette", "frame_names",
         "source_model", "config")  # fmt: skip


@dataclasses.dataclass(frozen=True)
class RetargetConfig:
    """How :func:`fit_retarget` places the retargeted body (Adam on the key frames' silhouettes).

    Attributes:
        phenotypes: the Anny phenotypes fitted (others stay 0.5); empty: none.
        key_frames: training frames fitted (evenly spaced); the others are interpolated.
        resolution: long side of the masks the fit compares with, pixels.
        centre_steps: Adam steps of the centroid / spread stage (``δ`` only).
        steps: Adam steps of the silhouette stage; batch_frames: frames rendered per step.
        splat_radius: metres, the Gaussian of each splatted body vertex; vertex_stride: every k-th vertex.
        rotation_lr, translation_lr, phenotype_lr: Adam rates (radians, metres, logits per step).
        depth_rate: the translations' rate along the view direction, relative to translation_lr.
        regularization: weight of the corrections' magnitude term; smoothness: of their temporal term.
        phenotype_prior: weight of ``|φ − 0.5|²``; joints: weight of the SMPL joint term (m²).
        seed: frame sampling.
    """

    phenotypes: tuple[str, ...] = ("gender", "weight", "height", "proportions")
    key_frames: int = 24
    resolution: int = 128
    centre_steps: int = 40
    steps: int = 100
    batch_frames: int = 4
    splat_radius: float = 0.01
    vertex_stride: int = 2
    rotation_lr: float = 0.01
    translation_lr: float = 0.005
    depth_rate: float = 0.1
    phenotype_lr: float = 0.05
    regularization: float = 1.0
    smoothness: float = 1.0
    phenotype_prior: float = 1e-3
    joints: float = 1.0
    seed: int = 0

    def __post_init__(self) -> None:
        unknown = set(self.phenotypes) - set(PHENOTYPES)
        if unknown:
            raise ValueError(f"retarget.phenotypes: unknown {sorted(unknown)}; Anny's are {PHENOTYPES}")
        for name in ("key_frames", "resolution", "batch_frames", "vertex_stride"):
            if getattr(self, name) < 1:
                raise ValueError(f"retarget.{name}: expected at least 1, got {getattr(self, name)}")
        for name in ("centre_steps", "steps"):
            if getattr(self, name) < 0:
                raise ValueError(f"retarget.{name}: expected a non-negative count, got {getattr(self, name)}")
        for name in ("splat_radius", "rotation_lr", "translation_lr", "phenotype_lr", "depth_rate"):
            if not getattr(self, name) > 0:
                raise ValueError(f"retarget.{name}: expected a positive number, got {getattr(self, name)}")

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), sort_keys=True)


class SmplMotion(NamedTuple):
    """A subject's SMPL motion in the metric world (:func:`smpl_motion`), float64 CPU tensors.

    ``rotvec [N, K, 3]``, ``root [N, 3, 3]`` body-to-world rotations, ``offset [N, 3]`` their
    translations (metres), ``transl [N, 3]`` SMPL's own translation, ``world_scale`` the ``s`` the
    subject's world is divided by.
    """

    rotvec: torch.Tensor
    root: torch.Tensor
    offset: torch.Tensor
    transl: torch.Tensor
    world_scale: float


class RetargetResult(NamedTuple):
    """What :func:`fit_retarget` found: Anny ``pose [N, J, 3, 3]`` and ``transl [N, 3]`` (float32) of
    every frame, ``phenotype [6]`` (float64, Anny's order), ``world_scale``, ``pelvis_offset [3]`` (δ),
    ``key_frames [K]`` and the key frames' mean silhouette error (squared, per pixel) ``before`` and
    ``after`` the silhouette stage."""

    pose: torch.Tensor
    transl: torch.Tensor
    phenotype: torch.Tensor
    world_scale: float
    pelvis_offset: torch.Tensor
    key_frames: torch.Tensor
    before: float
    after: float


def smpl_motion(subject: Subject) -> SmplMotion:
    """The SMPL motion of a subject (``global_orient``, ``body_pose``, optional ``transl`` and
    ``body_to_world``), with NeuMan's similarity split into rotation, metric offset and scale."""
    poses = subject.poses
    missing = [k for k in ("global_orient", "body_pose") if k not in poses]
    if missing:
        raise UserError(f"subject {subject.name!r}: {subject.body.model} poses need {missing}; found {sorted(poses)}")
    n = len(subject)
    try:
        rotvec = smpl_rotvecs(poses["global_orient"].double(), poses["body_pose"].double())
        check_rotvec(rotvec)
    except ValueError as err:
        raise UserError(f"subject {subject.name!r}: {err}") from None
    transl = poses["transl"].double().reshape(n, 3) if "transl" in poses else torch.zeros(n, 3, dtype=torch.float64)
    root, offset, scale = torch.eye(3, dtype=torch.float64).expand(n, 3, 3), torch.zeros(n, 3, dtype=torch.float64), 1.0
    if "body_to_world" in poses:
        matrix = poses["body_to_world"].double()
        linear = matrix[:, :3, :3]
        det = torch.linalg.det(linear)
        if bool((det <= 0).any()):
            f = int(torch.nonzero(det <= 0)[0])
            raise UserError(f"subject {subject.name!r}: poses.body_to_world[{f}] is a reflection or singular "
                            f"(det {float(det[f]):.3g}); expected a similarity s·R + t")  # fmt: skip
        scales = det.pow(1.0 / 3.0)
        rot = linear / scales[:, None, None]
        error = (rot.transpose(-1, -2) @ rot - torch.eye(3, dtype=rot.dtype)).abs().amax((-1, -2))
        if bool((error > 1e-3).any()):
            f = int(error.argmax())
            raise UserError(f"subject {subject.name!r}: poses.body_to_world[{f}] is not a similarity s·R + t "
                            f"(|RᵀR − I| = {float(error[f]):.3g} after removing the scale)")  # fmt: skip
        scale = float(scales.median())
        if float(scales.max() / scales.min()) > 1.05:
            low, high = float(scales.min()), float(scales.max())
            raise UserError(f"subject {subject.name!r}: poses.body_to_world scales range from {low:.4g} to "
                            f"{high:.4g}; expected one scene scale (within 5 %)")  # fmt: skip
        root, offset = rot, matrix[:, :3, 3] / scale
    return SmplMotion(rotvec, root.contiguous(), offset, transl, scale)


def _metric_views(views: Views | None, scale: float) -> Views | None:
    if views is None or scale == 1.0:
        return views
    viewmats = views.viewmats.clone()
    viewmats[:, :3, 3] /= scale
    depths = None if views.depths is None else views.depths / scale
    return dataclasses.replace(views, viewmats=viewmats, depths=depths)


def metric_subject(subject: Subject) -> Subject:
    """A SMPL / SMPL-X subject whose ``poses.body_to_world`` carries a scene scale (NeuMan's COLMAP
    scenes), moved into metres for a fit on the SMPL body itself: the world is divided by the scale
    (:func:`smpl_motion`: one scale within 5 % over the frames), so camera translations and depth
    priors are divided by it and ``body_to_world`` becomes each frame's rotation and metric
    translation. Images and intrinsics are unchanged, and so is a subject without a scaled alignment.
    """
    if subject.body.model not in SMPL_MODELS or "body_to_world" not in subject.poses:
        return subject
    motion = smpl_motion(subject)
    if motion.world_scale == 1.0:
        return subject
    rigid = torch.eye(4, dtype=torch.float64).repeat(len(subject), 1, 1)
    rigid[:, :3, :3], rigid[:, :3, 3] = motion.root, motion.offset
    return dataclasses.replace(
        subject,
        frames=_metric_views(subject.frames, motion.world_scale),
        novel_views=_metric_views(subject.novel_views, motion.world_scale),
        poses={**subject.poses, "body_to_world": rigid.to(subject.poses["body_to_world"].dtype)},
        metadata={**subject.metadata, "world_scale": motion.world_scale},
    )


def initial_poses(retarget: SmplRetarget, body: BodyModel, motion: SmplMotion) -> tuple[torch.Tensor, torch.Tensor]:
    """Retargeted ``pose [N, J, 3, 3]`` and ``base [N, 3]`` (float64, every frame): Anny's translation
    ``transl(δ) = root · δ + base`` puts its pelvis where SMPL's is if ``J₀ = J₀(Anny) + δ``."""
    pose = retarget.to_body(motion.rotvec, root=motion.root)
    pelvis = body.rest_joints[0].double()
    base = (motion.root @ (pelvis + motion.transl)[..., None])[..., 0] + motion.offset - pelvis
    return pose, base


def _low_res(subject: Subject, frames: torch.Tensor, resolution: int) -> tuple[torch.Tensor, torch.Tensor, int, int]:
    """``masks [K, h, w]`` (area-averaged, float32) and intrinsics ``[K, 3, 3]`` scaled to them."""
    views = subject.frames
    factor = min(1.0, resolution / max(views.width, views.height))
    h, w = max(1, round(views.height * factor)), max(1, round(views.width * factor))
    masks = views.masks[frames].float()[:, None]
    masks = torch.nn.functional.interpolate(masks, size=(h, w), mode="area")[:, 0]
    Ks = views.Ks[frames].clone()
    Ks[:, 0] *= w / views.width
    Ks[:, 1] *= h / views.height
    return masks, Ks.float(), w, h


def _splat(
    points: torch.Tensor, viewmat: torch.Tensor, K: torch.Tensor, w: int, h: int, radius: float, opacity: float
) -> torch.Tensor:
    """``[h, w]`` alpha of ``points [V, 3]`` splatted as isotropic Gaussians of ``radius`` metres."""
    n = points.shape[0]
    quats = points.new_tensor([1.0, 0.0, 0.0, 0.0]).expand(n, 4)
    _, alpha, _, _ = rasterize_gaussians(
        points, quats, points.new_full((n, 3), radius), points.new_full((n,), opacity), points.new_ones((n, 1)),
        viewmat[None], K[None], w, h,
    )  # fmt: skip
    return alpha[0, ..., 0]


class _Splatting(NamedTuple):
    """How one key frame's body is splatted: every ``stride``-th vertex, pulled ``inset`` metres along
    its inward normal, as Gaussians of ``radius`` metres and ``opacity``."""

    stride: int
    radius: float
    opacity: float
    inset: float


def _splatting(body: BodyModel, pixels_per_metre: float, stride: int, radius: float) -> _Splatting:
    """Splat settings that keep a key frame's silhouette edge where the mesh's is.

    Vertices overlap on screen (front and back surfaces, several per pixel at low resolution), so
    their Gaussians' tails add up and swell the silhouette. With ``ρ`` splats per pixel² and an
    on-screen standard deviation ``σ`` (the radius and the rasteriser's 0.3 px² blur), opacity
    ``α = 3 / (2π ρ σ²)`` makes the interior opaque (``1 − e⁻³``), and moving the points one ``σ``
    inward puts the alpha's fall-off onto the mesh's outline (measured on the synthetic subjects:
    the silhouette error is then smallest at the true depth, at 48² and at 128²).
    """
    edges = body.template.edges
    spacing = float((body.template.verts[edges[:, 0]] - body.template.verts[edges[:, 1]]).norm(dim=-1).mean())
    per_px2 = 2.3 / (spacing**2 * stride) / pixels_per_metre**2  # two layers of a triangle mesh's vertices
    sigma_px = ((radius * pixels_per_metre) ** 2 + 0.3) ** 0.5
    opacity = min(0.99, max(0.01, 3.0 / (2 * np.pi * per_px2 * sigma_px**2)))
    return _Splatting(stride, radius, opacity, sigma_px / pixels_per_metre)


def _mask_moments(masks: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Centroids ``[K, 2]`` and spreads ``[K, 2]`` (pixels, x and y) of masks ``[K, h, w]``."""
    h, w = masks.shape[1:]
    ys, xs = torch.meshgrid(torch.arange(h) + 0.5, torch.arange(w) + 0.5, indexing="ij")
    grid = torch.stack([xs, ys], -1).to(masks)
    weight = masks / masks.sum((1, 2), keepdim=True).clamp_min(1e-6)
    mean = torch.einsum("khw,hwc->kc", weight, grid)
    var = torch.einsum("khw,khwc->kc", weight, (grid[None] - mean[:, None, None]).square())
    return mean, var.clamp_min(0).sqrt()


def _key_frames(subject: Subject, count: int) -> torch.Tensor:
    train = subject.splits.get("train", torch.arange(len(subject)))
    train = train[subject.frames.masks[train].flatten(1).any(1)]
    if train.numel() == 0:
        raise UserError(f"subject {subject.name!r}: no training frame has a person pixel in its mask")
    pick = np.unique(np.round(np.linspace(0, train.numel() - 1, min(count, train.numel()))).astype(np.int64))
    return train[torch.from_numpy(pick)].sort().values


def _interpolation(frames: int, keys: torch.Tensor) -> torch.Tensor:
    """``[N, K]`` weights interpolating key-frame values linearly to every frame (held at the ends)."""
    eye = np.eye(keys.numel())
    columns = [np.interp(np.arange(frames), keys.numpy(), eye[k]) for k in range(keys.numel())]
    return torch.from_numpy(np.stack(columns, 1))


class _SilhouetteFit:
    """The state of :func:`fit_retarget` on its ``K`` key frames (float32 or the body's dtype)."""

    def __init__(self, subject: Subject, body: BodyModel, config: RetargetConfig, joint_targets) -> None:
        self.motion = motion = smpl_motion(subject)
        self.body, self.config, self.subject = body, config, subject
        self.pose_all, self.base_all = initial_poses(SmplRetarget(body), body.to(dtype=torch.float64), motion)
        dtype = body.dtype
        self.keys = keys = _key_frames(subject, config.key_frames)
        self.masks, self.Ks, self.w, self.h = _low_res(subject, keys, config.resolution)
        self.viewmats = _metric_views(subject.frames, motion.world_scale).viewmats[keys].to(dtype)
        self.root, self.base = motion.root[keys].to(dtype), self.base_all[keys].to(dtype)
        self.corrections = PoseCorrections.for_body(body, self.pose_all[keys].to(dtype), torch.zeros_like(self.base))
        # δ and the per-frame translations are learnt in camera axes (the first key frame's for δ), their
        # depth slowed by ``depth_rate``: Adam steps every coordinate alike, and a silhouette barely sees depth.
        self.offset = torch.zeros(3, dtype=dtype, requires_grad=True)
        self.depth_rate = torch.tensor([1.0, 1.0, config.depth_rate], dtype=dtype)
        self.cameras = self.viewmats[:, :3, :3]
        self.delta_axes = self.cameras[0] @ self.root[0]
        self.fitted = [PHENOTYPES.index(p) for p in config.phenotypes]
        self.logits = torch.zeros(len(self.fitted), dtype=dtype, requires_grad=bool(self.fitted))
        self.drive = torch.tensor([body.data.bone(name) for name in SEMANTIC_JOINTS])
        self.targets = None if joint_targets is None else joint_targets[keys].to(dtype)
        self.faces = body.template.faces
        with torch.no_grad():
            pelvis = body.rest_joints[0] + self.base
            depth = (torch.einsum("kij,kj->ki", self.viewmats[:, :3, :3], pelvis) + self.viewmats[:, :3, 3])[:, 2]
        ppm = (self.Ks[:, 0, 0] / depth.clamp_min(0.1)).tolist()
        r, s = config.splat_radius, config.vertex_stride
        self.coarse = [_splatting(body, p, 2 * s, 1.5 * r) for p in ppm]
        self.fine = [_splatting(body, p, s, r) for p in ppm]
        self.generator = torch.Generator().manual_seed(config.seed)

    def shape(self) -> torch.Tensor:
        values = self.body.default_shape.clone()
        if self.fitted:
            values = values.index_put((torch.tensor(self.fitted),), torch.sigmoid(self.logits))
        return values[None]

    @property
    def delta(self) -> torch.Tensor:
        """``[3]`` δ, SMPL's rest pelvis minus Anny's, in SMPL's body frame (metres)."""
        return self.delta_axes.T @ (self.offset * self.depth_rate)

    def posed(self, index: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(verts [B, V, 3], pose, transl)`` of key frames ``index``."""
        pose, t = self.corrections(index)
        t = (self.cameras[index].transpose(-1, -2) @ (t * self.depth_rate)[..., None])[..., 0]
        transl = self.root[index] @ self.delta + self.base[index] + t
        return self.body.forward(pose, self.shape(), transl, check_values=False).verts, pose, transl

    def render(self, index: torch.Tensor, coarse: bool = False) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(alpha [B, h, w], pose, transl)`` of key frames ``index``."""
        verts, pose, transl = self.posed(index)
        inward = -vertex_normals(verts, self.faces)
        alphas = []
        for k, f in enumerate(index.tolist()):
            s = (self.coarse if coarse else self.fine)[f]
            points = (verts[k] + s.inset * inward[k])[:: s.stride]
            alphas.append(_splat(points, self.viewmats[f], self.Ks[f], self.w, self.h, s.radius, s.opacity))
        return torch.stack(alphas), pose, transl

    def batch(self) -> torch.Tensor:
        perm = torch.randperm(self.keys.numel(), generator=self.generator)
        return perm[: self.config.batch_frames].sort().values

    def place(self) -> None:
        """Stage 1: δ across the view alone (depth kept: SMPL's translation is metric), from the centroids
        of the rendered and observed silhouettes, which compare even where the two do not overlap yet."""
        centre, _ = _mask_moments(self.masks)
        optimizer = torch.optim.Adam([self.offset], lr=0.02)
        for _ in range(self.config.centre_steps):
            optimizer.zero_grad(set_to_none=True)
            batch = self.batch()
            c, _ = _mask_moments(self.render(batch, coarse=True)[0])
            ((c - centre[batch]).square().sum(-1).mean() / (self.w * self.h)).backward()
            self.offset.grad[2] = 0
            optimizer.step()

    def silhouette_error(self) -> float:
        with torch.no_grad():
            index = torch.arange(self.keys.numel())
            return float(
                torch.cat([(self.render(i)[0] - self.masks[i]).square().mean((1, 2)) for i in index.split(8)]).mean()
            )

    def refine(self) -> None:
        """Stage 2: phenotype, δ and the per-frame corrections against the silhouettes."""
        cfg, corrections = self.config, self.corrections
        groups = [
            {"params": [corrections.rotations], "lr": cfg.rotation_lr},
            {"params": [corrections.translations, self.offset], "lr": cfg.translation_lr},
        ]
        if self.fitted:
            groups.append({"params": [self.logits], "lr": cfg.phenotype_lr})
        optimizer = torch.optim.Adam(groups)
        for _ in range(cfg.steps):
            optimizer.zero_grad(set_to_none=True)
            batch = self.batch()
            alpha, pose, transl = self.render(batch)
            loss = (alpha - self.masks[batch]).square().mean()
            loss = loss + cfg.regularization * corrections.regularizer(batch, smoothness=cfg.smoothness)
            if self.fitted:
                loss = loss + cfg.phenotype_prior * (torch.sigmoid(self.logits) - 0.5).square().sum()
            if self.targets is not None and cfg.joints > 0:
                joints = self.body.joints(pose, self.shape(), transl)[:, self.drive]
                loss = loss + cfg.joints * (joints - self.targets[batch]).square().sum(-1).mean()
            loss.backward()
            optimizer.step()

    @torch.no_grad()
    def every_frame(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``(pose [N, J, 3, 3], transl [N, 3])`` of every frame, key-frame corrections interpolated."""
        dtype, corrections = self.body.dtype, self.corrections
        weights = _interpolation(self.pose_all.shape[0], self.keys).to(dtype)
        rot = torch.einsum("nk,kjc->njc", weights, corrections.rotations)
        pose, index = self.pose_all.to(dtype), corrections.joint_indices
        pose = pose.index_copy(1, index, roma.rotvec_to_rotmat(rot) @ pose[:, index])
        cameras = _metric_views(self.subject.frames, self.motion.world_scale).viewmats[:, :3, :3].to(dtype)
        t = (weights @ corrections.translations) * self.depth_rate
        t = (cameras.transpose(-1, -2) @ t[..., None])[..., 0]
        transl = self.motion.root.to(dtype) @ self.delta + self.base_all.to(dtype) + t
        return pose, transl


def fit_retarget(
    subject: Subject,
    body: BodyModel,
    config: RetargetConfig = RetargetConfig(),
    *,
    joint_targets: torch.Tensor | None = None,
    log: Callable[[str], None] = lambda _: None,
) -> RetargetResult:
    """Retarget a SMPL / SMPL-X subject onto ``body`` (Anny) and fit it to the masks (module docstring).

    Args:
        subject: with SMPL poses (:func:`smpl_motion`), masks and cameras.
        body: the Anny body model at its default phenotype, base mesh (its dtype is the fit's).
        config: :class:`RetargetConfig`.
        joint_targets: ``[N, 22, 3]`` SMPL's semantic joint positions in the metric world, or None.
        log: receives one summary line.
    """
    fit = _SilhouetteFit(subject, body, config, joint_targets)
    fit.place()
    before = fit.silhouette_error()
    fit.refine()
    after = fit.silhouette_error()
    pose, transl = fit.every_frame()
    phenotype = fit.shape()[0].detach().double()
    log(
        f"retarget: silhouette error {before:.4f} → {after:.4f} on {fit.keys.numel()} key frames; pelvis offset "
        f"{[round(v, 3) for v in fit.delta.tolist()]} m; phenotype "
        + (", ".join(f"{PHENOTYPES[i]} {float(phenotype[i]):.2f}" for i in fit.fitted) or "default")
    )
    delta = fit.delta.detach().double()
    return RetargetResult(
        pose.float(), transl.float(), phenotype, fit.motion.world_scale, delta, fit.keys, before, after
    )


def joint_targets(subject: Subject, motion: SmplMotion, model_path: str | None = None) -> torch.Tensor | None:
    """SMPL's semantic joint positions ``[N, 22, 3]`` in the metric world, where the user's model file
    allows computing them; None otherwise.

    SMPL-X: through :func:`monocloth_warp.body.smplx_model.find_model_file` (``model_path`` or
    ``$MONOCLOTH_SMPLX_DIR``). SMPL: not yet (see the hook below).
    """
    from monocloth_warp.body import load_body_model
    from monocloth_warp.body.smplx_model import SmplxFileError, find_model_file

    if subject.body.model == "smpl":
        # HOOK(smpl): once load_body_model("smpl", model_path=..., betas=...) exists, pose it here
        # exactly as the SMPL-X branch below does (same joint order for the first 22 joints).
        return None
    try:
        path = find_model_file(model_path, subject.body.gender)
    except SmplxFileError:
        return None
    betas = subject.body.shape.get("betas")
    num_betas = 10 if betas is None else int(betas.numel())
    smplx = load_body_model(
        "smplx", model_path=path, gender=subject.body.gender, num_betas=num_betas, upsample_vertices=0,
        dtype=torch.float64,
    )  # fmt: skip
    pose = smplx.identity_pose(len(subject))
    k = min(motion.rotvec.shape[1], smplx.num_joints)
    pose[:, :k] = roma.rotvec_to_rotmat(motion.rotvec[:, :k])
    shape = None if betas is None else betas.double().reshape(1, -1)
    joints = smplx.joints(pose, shape, motion.transl)[:, : len(SEMANTIC_JOINTS)]
    return (motion.root[:, None] @ joints[..., None])[..., 0] + motion.offset[:, None]


def apply_retarget(subject: Subject, result: RetargetResult) -> Subject:
    """The Anny subject of a retarget: metric cameras, Anny poses and phenotype, everything else kept."""
    return dataclasses.replace(
        subject,
        frames=_metric_views(subject.frames, result.world_scale),
        novel_views=_metric_views(subject.novel_views, result.world_scale),
        poses={"pose": result.pose, "transl": result.transl},
        body=Body("anny", {"phenotype": result.phenotype}, gender=subject.body.gender),
        metadata={**subject.metadata, "retargeted_from": subject.body.model, "world_scale": result.world_scale},
    )


def save_retarget(path: Path, subject: Subject, result: RetargetResult, config: RetargetConfig) -> None:
    """Write a retarget result atomically (``.npz``), with what it was made from."""
    write_npz(path, {
        "format": np.array(_FORMAT), "pose": result.pose.numpy(), "transl": result.transl.numpy(),
        "phenotype": result.phenotype.numpy(), "world_scale": np.array(result.world_scale),
        "pelvis_offset": result.pelvis_offset.numpy(), "key_frames": result.key_frames.numpy(),
        "silhouette": np.array([result.before, result.after]), "frame_names": np.array(subject.frames.names),
        "source_model": np.array(subject.body.model), "config": np.array(config.to_json()),
    })  # fmt: skip


def load_retarget(path: Path, subject: Subject) -> tuple[RetargetResult, str]:
    """A saved retarget result and the config JSON it was made with; UserError if it is not for ``subject``."""
    try:
        with np.load(path, allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
    except (OSError, ValueError) as err:
        raise UserError(f"{path}: not a readable retarget file ({err})") from None
    if int(arrays.get("format", -1)) != _FORMAT:
        raise UserError(f"{path}: unknown retarget file format {arrays.get('format')!r}; expected {_FORMAT}")
    missing = sorted(set(_KEYS) - set(arrays))
    if missing:
        raise UserError(f"{path}: retarget file without {missing}; delete it to retarget again")
    names = tuple(str(s) for s in arrays["frame_names"])
    if names != subject.frames.names or str(arrays["source_model"]) != subject.body.model:
        raise UserError(
            f"{path}: made for {len(names)} frames of a {arrays['source_model']} subject, not for subject "
            f"{subject.name!r} ({len(subject)} frames, {subject.body.model}); delete it to retarget again"
        )
    before, after = (float(v) for v in arrays["silhouette"])
    result = RetargetResult(
        torch.from_numpy(arrays["pose"]), torch.from_numpy(arrays["transl"]), torch.from_numpy(arrays["phenotype"]),
        float(arrays["world_scale"]), torch.from_numpy(arrays["pelvis_offset"]), torch.from_numpy(arrays["key_frames"]),
        before, after,
    )  # fmt: skip
    return result, str(arrays["config"])


def retarget_subject(
    subject: Subject,
    run_dir: str | Path | None = None,
    config: RetargetConfig = RetargetConfig(),
    *,
    body: BodyModel | None = None,
    log: Callable[[str], None] = print,
) -> Subject:
    """The Anny subject of a SMPL / SMPL-X subject, from ``run_dir/retarget.npz`` when it holds this
    subject's result for this config, else fitted (:func:`fit_retarget`) and written there."""
    from monocloth_warp.body import load_body_model

    if subject.body.model not in SMPL_MODELS:
        raise ValueError(f"subject {subject.name!r}: expected SMPL or SMPL-X poses, got {subject.body.model!r}")
    path = None if run_dir is None else Path(run_dir) / CACHE_FILE
    if path is not None and path.is_file():
        result, made_with = load_retarget(path, subject)
        if made_with == config.to_json():
            log(f"retarget: read {path}")
            return apply_retarget(subject, result)
        log(f"retarget: {path} was made with other settings; fitting again")
    body = body or load_body_model("anny", upsample_vertices=0)
    motion = smpl_motion(subject)
    result = fit_retarget(subject, body, config, joint_targets=joint_targets(subject, motion), log=log)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        save_retarget(path, subject, result, config)
    return apply_retarget(subject, result)


def subject_for_avatar(subject: Subject, body_model: str, avatar_dir: str | Path) -> Subject:
    """The subject an avatar was fitted to: a SMPL / SMPL-X subject whose avatar is on Anny is
    retargeted with the fit's ``retarget.npz`` beside the avatar file; one fitted on its own body model is
    moved into metres as the fit did (:func:`metric_subject`); other subjects are returned as they are."""
    if subject.body.model not in SMPL_MODELS:
        return subject
    if body_model != "anny":
        return metric_subject(subject)
    path = Path(avatar_dir) / CACHE_FILE
    if not path.is_file():
        raise UserError(
            f"subject {subject.name!r} has {subject.body.model} poses but the avatar is on Anny, and there is no "
            f"{CACHE_FILE} beside the avatar file ({path}): evaluate the avatar of the run that retargeted it"
        )
    return apply_retarget(subject, load_retarget(path, subject)[0])

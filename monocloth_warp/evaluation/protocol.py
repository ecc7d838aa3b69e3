"""Evaluation of a fitted avatar: held-out frames, novel views, temporal stability and cloth geometry.

The protocol (the paper's Experiments section, and that of the avatar papers it compares with):

* **Images.** Every held-out frame (the subject's ``test`` split) and every novel view (same time
  frames, other cameras) is rendered through :func:`~monocloth_warp.avatar.drive.drive_frame` — the
  forward pass training and animation use — with the pose window ``{T−Δ, T, T+Δ}`` around the frame
  (``Δ`` frames from :func:`~monocloth_warp.avatar.drive.window_half_width`, clamped to the
  sequence) and the frame's position in it as α (0.5 at the centre of a full window). The render
  is on white; ground truth and prediction are both composited on a white canvas with the
  ground-truth mask (:func:`~monocloth_warp.metrics.on_background`),
  then compared over the whole image: PSNR, SSIM and LPIPS (when its weights are found locally;
  otherwise null, with the reason); ``psnr_masked`` is the PSNR over the mask's pixels only. Since the
  prediction is composited with the ground-truth mask, what the avatar draws outside the person
  never counts there: ``silhouette_iou`` (:func:`~monocloth_warp.metrics.silhouette_iou`, rendered
  opacity above 0.5 against the mask) does, and the contact sheet shows the render before the
  compositing too. Values are means over frames (views) of the per-image values.
* **Poses.** Held-out frames use the subject's stored poses, possibly noisy estimates: corrections
  learned for training frames never apply to them (they do apply to training frames inside a window).
  With ``fit_test_poses`` the held-out frames' poses (root translation and the body joints) are also
  fitted to their images with everything else frozen (:func:`~monocloth_warp.body.refine.fit_poses`),
  and every metric is reported again under ``*_fitted_poses`` — both, as peers' protocols do (GART,
  3DGS-Avatar). The fit's loss is L1 + SSIM between render and image as the metric compares them
  (both mask-composited); the other frames of a window enter as constants at their current values.
* **Temporal stability.** :func:`~monocloth_warp.metrics.flicker` over pairs of consecutive held-out
  frames, on the person (union of the two masks), pixel-weighted over all pairs.
* **Cloth geometry** (synthetic subjects with ground-truth meshes). Symmetric Chamfer distance in cm
  between the posed cloth Gaussians' centres and points sampled uniformly (by area) on the ground-truth
  garment's faces; the share of cloth Gaussians inside the posed body model's mesh (the body that drives
  the avatar) and, when the subject has one, inside the ground-truth body mesh.

Outputs in ``out_dir``: ``metrics.json`` (written atomically), ``comparison.png`` (GT | ours | error of
a few held-out frames and novel views) and ``curves.png`` (loss and PSNR against step, from the history).

It sits below the training code: the fit calls :func:`evaluate` at its end, and its model selection
scores held-back frames with :func:`validation_psnr`; ``monocloth eval`` calls :func:`evaluate` on an
avatar file.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import trimesh

from monocloth_warp.avatar import GaussianAvatar, render
from monocloth_warp.avatar.drive import DrivenFrame, drive_frame, window_half_width, window_indices, window_position
from monocloth_warp.avatar.garment import simulate_garment
from monocloth_warp.body.refine import PoseCorrections, PoseFitConfig, fit_poses
from monocloth_warp.data import Subject, Views
from monocloth_warp.data.files import write_json
from monocloth_warp.data.poses import body_poses
from monocloth_warp.metrics import (
    chamfer_distance,
    flicker,
    inside_fraction,
    load_lpips,
    on_background,
    psnr,
    rgb_loss,
    silhouette_iou,
    silhouette_loss,
    ssim,
)
from monocloth_warp.metrics.lpips import MIN_SIZE as LPIPS_MIN_SIZE

from .report import sheet_keys, write_figures

__all__ = ["METRICS_FILE", "EvalConfig", "evaluate", "evaluation_poses", "validation_psnr"]

METRICS_FILE = "metrics.json"
# Per image: PSNR, SSIM, LPIPS of the whole white-composited image (the protocol), and PSNR over the
# ground-truth mask's pixels only (independent of how much of the frame the person fills; what the
# trainer logs); the IoU of the rendered silhouette (opacity > 0.5) with the mask.
IMAGE_METRICS = ("psnr", "psnr_masked", "ssim", "lpips", "silhouette_iou")


@dataclass(frozen=True)
class EvalConfig:
    """How a fitted avatar is evaluated (see the module docstring for the protocol).

    Attributes:
        window_seconds: Δt of the pose window (the paper's 0.2 s); ``evaluate(window=…)`` overrides it.
        pose_smoothing: σ in seconds of the temporal low-pass of the stored poses (the fit's
            ``data.pose_smoothing``: the held-out frames are driven by poses read as the fit read them).
        closim: drive the cloth with CloSim's offsets (False for an avatar fitted without them).
        mask_prediction: composite the prediction with the ground-truth mask too (the protocol); False
            compares the render on white as it is, so spill outside the person costs.
        fit_test_poses: also fit the held-out frames' poses and report every metric with them.
        pose_fit: steps, learning rates and regularisation of that fit.
        fit_l1, fit_ssim, fit_silhouette: weights of its loss per frame: the training loss's image
            terms and, optionally, its silhouette term. The silhouette is off by default: splats cover
            at least about a pixel, so a small render's silhouette is fatter than the person's, and
            fitting it pulls the body away from the camera (on the 48-pixel test subject a perturbed
            pose fitted with weight 2 ends further from the truth; without it, it is recovered).
        cloth_samples: points sampled on the ground-truth garment per frame for the Chamfer distance.
        sheet_frames, sheet_novel_views: rows of the contact sheet.
        lpips_backbone, lpips_linear: LPIPS weight files (default: where torch hub and the lpips package
            keep them; see :func:`~monocloth_warp.metrics.load_lpips`).
        seed: of the garment surface samples.
    """

    window_seconds: float = 0.2
    pose_smoothing: float = 0.0
    closim: bool = True
    mask_prediction: bool = True
    fit_test_poses: bool = False
    pose_fit: PoseFitConfig = field(default_factory=PoseFitConfig)
    fit_l1: float = 0.8
    fit_ssim: float = 0.2
    fit_silhouette: float = 0.0
    cloth_samples: int = 20_000
    sheet_frames: int = 3
    sheet_novel_views: int = 1
    lpips_backbone: str | None = None
    lpips_linear: str | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("window_seconds", "pose_smoothing"):
            if not 0 <= getattr(self, name) < float("inf"):
                raise ValueError(f"EvalConfig.{name}: expected ≥ 0 seconds, got {getattr(self, name)}")
        for name in ("fit_l1", "fit_ssim", "fit_silhouette"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"EvalConfig.{name}: expected a non-negative weight, got {getattr(self, name)}")
        for name in ("cloth_samples", "sheet_frames", "sheet_novel_views"):
            if getattr(self, name) < 0:
                raise ValueError(f"EvalConfig.{name}: expected ≥ 0, got {getattr(self, name)}")


def evaluation_poses(
    subject: Subject,
    body,
    device: torch.device | str = "cpu",
    corrections: PoseCorrections | None = None,
    corrected: torch.Tensor | None = None,
    *,
    smoothing: float = 0.0,
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(pose [F, J, 3, 3], transl [F, 3])`` of every frame as evaluation drives them, on ``device``.

    The subject's stored poses (:func:`~monocloth_warp.data.poses.body_poses`, low-passed by
    ``smoothing`` seconds as the fit's ``data.pose_smoothing`` did), with ``corrections``
    (learned in training, one row per frame of the subject) applied to the frames ``corrected``
    (int64 ``[K]``; default the subject's training split) only.
    Raises ``ValueError`` when the poses do not fit ``body`` or the corrections do not fit the subject.
    """
    # A copy: body_poses may hand out the subject's own tensors, which the corrections must not touch.
    pose, transl = (t.to(device, copy=True) for t in body_poses(subject, body, smoothing=smoothing))
    if corrections is not None:
        if corrections.num_frames != len(subject):
            raise ValueError(
                f"corrections: expected one row per frame of subject {subject.name!r} ({len(subject)}), "
                f"got {corrections.num_frames}"
            )
        train = subject.splits.get("train", torch.arange(len(subject))) if corrected is None else corrected.cpu()
        if train.numel():
            with torch.no_grad():
                fixed_pose, fixed_transl = corrections(train)
            pose[train.to(device)], transl[train.to(device)] = fixed_pose.to(pose), fixed_transl.to(transl)
    return pose, transl


@torch.no_grad()
def validation_psnr(
    avatar: GaussianAvatar,
    body,
    subject: Subject,
    frames: list[int],
    pose: torch.Tensor,
    transl: torch.Tensor,
    *,
    window: int,
    closim: bool = True,
) -> float | None:
    """Mean PSNR on the person (``psnr_masked``) of the subject's ``frames``, each driven, rendered and
    compared exactly as :func:`evaluate` does its held-out frames, with the poses ``pose [F, J, 3, 3]``,
    ``transl [F, 3]`` of every frame (:func:`evaluation_poses`) and pose-window half-width ``window``.

    The fit's model selection (:mod:`~monocloth_warp.training.validation`) scores its held-back
    training frames with it. None when no frame has a finite PSNR.
    """
    config = EvalConfig(closim=closim)
    ev = _Evaluator(avatar, body, subject, config, window, lambda line: None, lpips=False)
    return _mean([ev.heldout(frame, driven)[3]["psnr_masked"] for frame, driven in ev.driven(frames, pose, transl)])


def fit_frame_poses(
    avatar: GaussianAvatar,
    body,
    subject: Subject,
    frames: list[int],
    pose: torch.Tensor,
    transl: torch.Tensor,
    *,
    window: int,
    config: EvalConfig = EvalConfig(),
    body_offsets: bool = True,
    track: torch.Tensor | None = None,
    what: str = "training",
    log: Callable[[str], None] = print,
) -> tuple[torch.Tensor, torch.Tensor, dict]:
    """Fit the poses of the subject's ``frames`` to their images with the avatar frozen, as the held-out
    frames' are with ``fit_test_poses`` (the same loss, :attr:`EvalConfig.pose_fit`'s steps and rates):
    the avatar driven as :func:`evaluate` drives it (``config.closim``; ``body_offsets`` False leaves
    the pose-dependent body offsets out, as a fit does before its hand-over), rendered on white and
    compared with the white-composited image, both masked.

    ``pose [F, J, 3, 3]``, ``transl [F, 3]`` hold every frame: where the fit starts, and the pose
    window's other frames (constants). ``track [F, Vg, 3]``: the simulated garment of an avatar with
    one. Returns the fitted ``pose [B, J, 3, 3]``, ``transl [B, 3]`` of ``frames`` in the order given,
    and a summary (``frames``, ``steps``, ``seconds``, ``loss_first``, ``loss_last``). A fit's
    ``optim.pose_refit`` calls it on its training frames.
    """
    if not frames:
        raise ValueError("frames: expected at least one frame to fit")
    ev = _Evaluator(avatar, body, subject, config, window, log, lpips=False, body_offsets=body_offsets)
    return ev.fit_frame_poses(list(frames), pose, transl, what, track)


def _num(value: float | torch.Tensor | None) -> float | None:
    """A JSON number: finite floats as they are, anything else (NaN, missing) as null."""
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def _mean(values: Sequence[float | None]) -> float | None:
    finite = [v for v in values if v is not None]
    return _num(np.mean(finite)) if finite else None


@contextlib.contextmanager
def _frozen(module: torch.nn.Module) -> Iterator[None]:
    """No parameter of ``module`` takes a gradient inside (restored on exit)."""
    flags = [(p, p.requires_grad) for p in module.parameters()]
    for p, _ in flags:
        p.requires_grad_(False)
    try:
        yield
    finally:
        for p, flag in flags:
            p.requires_grad_(flag)


class _Evaluator:
    """The avatar, body and subject of one evaluation, and the passes over its frames."""

    def __init__(
        self,
        avatar: GaussianAvatar,
        body,
        subject: Subject,
        config: EvalConfig,
        half_width: int,
        log,
        lpips=True,
        body_offsets: bool = True,
    ):
        self.avatar, self.subject, self.config, self.half_width, self.log = avatar, subject, config, half_width, log
        self.body_offsets = body_offsets  # False: a fit's static phase, before its body offsets learn
        self.device = avatar.offset.device
        self.body = body.to(self.device)
        self.body_faces = self.body.template.faces
        with torch.no_grad():
            self.features = avatar.canonical_features()
        self.white = torch.ones(3, device=self.device)
        self.test = subject.splits.get("test", torch.zeros(0, dtype=torch.int64)).tolist()
        self.novel = subject.novel_views
        self.novel_by_frame: dict[int, list[int]] = {}
        if self.novel is not None:
            for i, f in enumerate(self.novel.frame_index.tolist()):
                self.novel_by_frame.setdefault(f, []).append(i)
        self.lpips, self.lpips_note = None, "LPIPS not computed"
        if lpips:
            self.lpips, self.lpips_note = load_lpips(config.lpips_backbone, config.lpips_linear, self.device)
        sizes = [subject.frames] + ([self.novel] if self.novel is not None else [])
        if self.lpips is not None and min(min(v.width, v.height) for v in sizes) < LPIPS_MIN_SIZE:
            self.lpips, self.lpips_note = None, f"LPIPS unavailable: images smaller than {LPIPS_MIN_SIZE} pixels"
        cloth_labels = set(subject.cloth_classes)
        self.gt_garments = [m for m in subject.meshes.values() if m.label in cloth_labels]
        self.gt_bodies = [m for m in subject.meshes.values() if m.label == "body"]

    # ----- one frame ---------------------------------------------------------------------------------

    def window(self, frame: int) -> list[int]:
        return window_indices(frame, self.half_width, len(self.subject))

    def drive(
        self,
        frame: int,
        window_pose: torch.Tensor,
        window_transl: torch.Tensor,
        pose: torch.Tensor,
        transl: torch.Tensor,
        garment=None,
    ) -> DrivenFrame:
        """``window_pose [3, J, 3, 3]``, ``window_transl [3, 3]`` around ``frame``; ``pose [1, J, 3, 3]``,
        ``transl [1, 3]`` its own; ``garment [Vg, 3]`` the simulated garment at ``frame`` (an avatar with
        a garment mesh)."""
        alpha = window_position(self.window(frame), frame)
        return drive_frame(
            self.avatar, self.body, window_pose, pose, transl, alpha, use_closim=self.config.closim,
            use_body_offsets=self.body_offsets, features=self.features, garment=garment, window_transl=window_transl,
        )  # fmt: skip

    def ground_truth(self, views: Views, index: list[int]) -> tuple[torch.Tensor, torch.Tensor]:
        """White-composited images ``[C, H, W, 3]`` and masks ``[C, H, W]`` (bool) of views, on the device."""
        images = views.images[index].to(self.device).float() / 255.0
        masks = views.masks[index].to(self.device)
        return on_background(images, masks), masks

    def render(self, driven: DrivenFrame, views: Views, index: list[int]):
        vm = views.viewmats[index].to(self.device, torch.float32)
        Ks = views.Ks[index].to(self.device, torch.float32)
        return render(driven.gaussians, vm, Ks, views.width, views.height, self.white, channels="rgb")

    def score(self, out, gt: torch.Tensor, masks: torch.Tensor) -> tuple[torch.Tensor, list[dict]]:
        """The compared prediction ``[C, H, W, 3]`` of a render ``out`` and ``C`` records of
        :data:`IMAGE_METRICS`."""
        pred = on_background(out.rgb, masks) if self.config.mask_prediction else out.rgb
        pred = pred.clamp(0.0, 1.0)
        values = {"psnr": psnr(pred, gt), "psnr_masked": psnr(pred, gt, masks), "ssim": ssim(pred, gt),
                  "silhouette_iou": silhouette_iou(out.alpha, masks)}  # fmt: skip
        if self.lpips is not None:
            values["lpips"] = self.lpips(pred, gt)
        records = [
            {k: _num(values[k][i]) if k in values else None for k in IMAGE_METRICS} for i in range(pred.shape[0])
        ]
        return pred, records

    def cloth(self, frame: int, driven: DrivenFrame) -> dict[str, float | None]:
        means = driven.gaussians.means[self.avatar.cloth]
        out = {"inside_body": inside_fraction(means, driven.body_verts[0], self.body_faces)}
        if self.gt_garments:
            surface = np.concatenate([self.surface_points(m, frame) for m in self.gt_garments])
            out["chamfer_cm"] = 100.0 * chamfer_distance(means, surface)
        if self.gt_bodies:
            gt = self.gt_bodies[0]
            out["inside_gt_body"] = inside_fraction(means, gt.verts[frame].to(means), gt.faces.to(self.device))
        return out

    def surface_points(self, mesh, frame: int) -> np.ndarray:
        tri = trimesh.Trimesh(mesh.verts[frame].numpy(), mesh.faces.numpy(), process=False)
        points, _ = trimesh.sample.sample_surface(tri, self.config.cloth_samples, seed=self.config.seed + frame)
        return np.asarray(points)

    # ----- a pass over the held-out frames and novel views -------------------------------------------

    def driven(self, frames: list[int], pose: torch.Tensor, transl: torch.Tensor) -> Iterator[tuple[int, DrivenFrame]]:
        """Each of ``frames`` (in time order) driven with the poses ``pose [F, J, 3, 3]``, ``transl [F, 3]``."""
        # The garment is simulated along the whole sequence, so a held-out frame continues the motion
        # of the frames before it.
        track = (
            simulate_garment(self.avatar, self.body, pose, transl, self.subject.fps)
            if self.avatar.has_garment
            else None
        )
        for frame in sorted(frames):
            window = self.window(frame)
            garment = None if track is None else track[frame]
            yield (
                frame,
                self.drive(
                    frame, pose[window], transl[window], pose[frame : frame + 1], transl[frame : frame + 1], garment
                ),
            )

    def heldout(
        self, frame: int, driven: DrivenFrame
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, dict, torch.Tensor]:
        """Ground truth ``[1, H, W, 3]``, mask ``[1, H, W]``, compared prediction, the record of a frame and
        the render as it is (on white, before the compositing with the mask)."""
        gt, masks = self.ground_truth(self.subject.frames, [frame])
        out = self.render(driven, self.subject.frames, [frame])
        pred, (record,) = self.score(out, gt, masks)
        record = {"frame": frame, "name": self.subject.frames.names[frame], **record}
        return gt, masks, pred, record, out.rgb.clamp(0.0, 1.0)

    @torch.no_grad()
    def run(self, pose: torch.Tensor, transl: torch.Tensor, keep: set[tuple[str, int]] | None = None):
        """Every metric with the poses ``pose [F, J, 3, 3]``, ``transl [F, 3]``, and the images ``keep``
        names (``("frame", f)`` / ``("novel", i)`` → compared ground truth, prediction and the render before
        the mask's compositing, on the CPU)."""
        heldout, novel, kept = [], [], {}
        cloth: list[dict] = []
        pairs = _PairFlicker()
        test = set(self.test)
        for frame, driven in self.driven(list(test | set(self.novel_by_frame)), pose, transl):
            if frame in test:
                gt, masks, pred, record, raw = self.heldout(frame, driven)
                heldout.append(record)
                pairs.add(frame, pred, gt, masks)
                if keep and ("frame", frame) in keep:
                    kept[("frame", frame)] = (gt[0].cpu(), pred[0].cpu(), raw[0].cpu())
                if bool(self.avatar.cloth.any()):
                    cloth.append(self.cloth(frame, driven))
            index = self.novel_by_frame.get(frame, [])
            if index:
                gt, masks = self.ground_truth(self.novel, index)
                out = self.render(driven, self.novel, index)
                pred, records = self.score(out, gt, masks)
                for j, (i, record) in enumerate(zip(index, records, strict=True)):
                    novel.append({"view": self.novel.names[i], "frame": frame, **record})
                    if keep and ("novel", i) in keep:
                        kept[("novel", i)] = (gt[j].cpu(), pred[j].cpu(), out.rgb[j].clamp(0.0, 1.0).cpu())
        result = {
            "heldout": _section(heldout, "frames"),
            "novel_view": _section(novel, "views"),
            "flicker": pairs.value,
            "flicker_pairs": pairs.count,
            "cloth": _cloth_section(cloth, int(self.avatar.cloth.sum()), self.config.cloth_samples),
        }
        return result, kept

    # ----- test-time pose fitting ---------------------------------------------------------------------

    def fit_test_poses(self, pose: torch.Tensor, transl: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, dict]:
        """Fit the held-out frames' poses (everything else frozen); returns the updated tables and a summary."""
        fitted, fitted_transl, summary = self.fit_frame_poses(self.test, pose, transl, "held-out")
        index = torch.tensor(self.test, device=pose.device)
        return pose.index_copy(0, index, fitted), transl.index_copy(0, index, fitted_transl), summary

    def fit_frame_poses(
        self, frames: list[int], pose: torch.Tensor, transl: torch.Tensor, what: str, track: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, dict]:
        """Fit the poses of ``frames`` to their images with the avatar frozen, each frame against its own
        image; ``pose [F, J, 3, 3]`` and ``transl [F, 3]`` of every frame are where the fit starts and the
        window's other frames. Returns the frames' fitted ``pose [B, J, 3, 3]``, ``transl [B, 3]`` (in the
        order given) and a summary; ``what`` names the frames in the log line; ``track [F, Vg, 3]`` the
        simulated garment of an avatar with one (None: its rest shape, skinned)."""
        cfg = self.config
        fresh = PoseCorrections.for_body(self.body, pose, transl)
        gt, masks = self.ground_truth(self.subject.frames, frames)
        row = {f: i for i, f in enumerate(frames)}
        views = self.subject.frames

        def loss_fn(p: torch.Tensor, t: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
            chunk = index.tolist()
            slot = {f: b for b, f in enumerate(chunk)}
            total = p.new_zeros(())
            for b, f in enumerate(chunk):
                # The window's other frames at their current values, as constants: each frame's pose is
                # fitted to its own image only.
                around = self.window(f)
                window = [p[b] if i == f else p[slot[i]].detach() if i in slot else pose[i] for i in around]
                moved = [t[b] if i == f else t[slot[i]].detach() if i in slot else transl[i] for i in around]
                garment = None if track is None else track[f]
                driven = self.drive(f, torch.stack(window), torch.stack(moved), p[b : b + 1], t[b : b + 1], garment)
                out = self.render(driven, views, [f])
                target, mask = gt[row[f] : row[f] + 1], masks[row[f] : row[f] + 1, ..., None].float()
                pred = on_background(out.rgb, mask[..., 0]) if cfg.mask_prediction else out.rgb
                l1, dssim = rgb_loss(pred, target, cfg.fit_ssim)
                sil = silhouette_loss(out.alpha, mask)
                total = total + cfg.fit_l1 * l1 + cfg.fit_ssim * dssim + cfg.fit_silhouette * sil
            return total / len(chunk)

        start = time.perf_counter()
        with _frozen(self.avatar):
            fitted = fit_poses(fresh, loss_fn, torch.tensor(frames), cfg.pose_fit)
        seconds = time.perf_counter() - start
        first, last = float(fitted.losses[:, 0].mean()), float(fitted.losses[:, -1].mean())
        self.log(f"pose fitting of {len(frames)} {what} frame(s), {cfg.pose_fit.steps} steps: "
                 f"loss {first:.4f} → {last:.4f} ({seconds:.1f} s)")  # fmt: skip
        summary = {"frames": len(frames), "steps": cfg.pose_fit.steps, "seconds": seconds,
                   "loss_first": _num(first), "loss_last": _num(last)}  # fmt: skip
        return fitted.pose.detach(), fitted.transl.detach(), summary


class _PairFlicker:
    """:func:`~monocloth_warp.metrics.flicker` over the pairs of consecutive frames of a sequence given
    frame by frame (gaps allowed), pixel-weighted as flicker's own mean over one sequence; only the
    previous frame is held."""

    def __init__(self) -> None:
        self.total, self.weight, self.count = 0.0, 0.0, 0
        self.previous: tuple[int, torch.Tensor, torch.Tensor, torch.Tensor] | None = None

    def add(self, frame: int, pred: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor) -> None:
        """``pred``, ``gt`` ``[1, H, W, 3]`` and ``mask [1, H, W]`` bool of time frame ``frame``."""
        if self.previous is not None and self.previous[0] == frame - 1:
            _, p0, g0, m0 = self.previous
            weight = float((m0 | mask).sum())
            if weight > 0:
                value = flicker(torch.cat([p0, pred]), torch.cat([g0, gt]), torch.cat([m0, mask]), reduction="none")
                self.total, self.weight, self.count = (
                    self.total + float(value[0]) * weight,
                    self.weight + weight,
                    self.count + 1,
                )
        self.previous = (frame, pred, gt, mask)

    @property
    def value(self) -> float | None:
        return self.total / self.weight if self.weight > 0 else None


def _section(records: list[dict], count: str) -> dict:
    per = "per_frame" if count == "frames" else "per_view"
    return {count: len(records), **{k: _mean([r[k] for r in records]) for k in IMAGE_METRICS}, per: records}


def _cloth_section(frames: list[dict], gaussians: int, samples: int) -> dict:
    keys = ("chamfer_cm", "inside_body", "inside_gt_body")
    out = {"frames": len(frames), "gaussians": gaussians}
    out.update({k: _mean([f.get(k) for f in frames]) for k in keys})
    out["chamfer_reference"] = f"{samples} points sampled by area on the ground-truth garment's faces per frame"
    return out


def evaluate(
    avatar: GaussianAvatar,
    body,
    subject: Subject,
    out_dir: str | Path,
    config: EvalConfig = EvalConfig(),
    *,
    window: int | None = None,
    corrections: PoseCorrections | None = None,
    history: Sequence[dict[str, float]] | None = None,
    fit_seconds: float | None = None,
    selection: dict[str, Any] | None = None,
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Evaluate a fitted avatar on a subject's held-out frames and novel views (module docstring).

    Args:
        avatar: the fitted avatar (any device; evaluation runs there).
        body: the body model it was fitted with (moved to the avatar's device).
        subject: the video; its ``test`` split and ``novel_views`` are evaluated.
        out_dir: where ``metrics.json``, ``comparison.png`` and ``curves.png`` go (created).
        config: the protocol's options.
        window: half-width ``Δ`` of the pose window in frames (0: single-frame input); default
            ``max(1, round(config.window_seconds · subject.fps))``, as the trainer computes it.
        corrections: the pose corrections learned for the subject's frames in training (applied to
            training frames only, e.g. the neighbours inside a held-out frame's window).
        history: the training log (rows with ``step``, ``total``, ``psnr``, …) for the curves figure;
            ``fit_seconds`` defaults to its last ``seconds``.
        selection: the fit's model selection on held-back training frames (which step's state this
            avatar is; :meth:`~monocloth_warp.training.validation.Selection.summary`), recorded as
            ``metrics["selection"]``.
        log: a line printer.

    Returns:
        The metrics as written to ``metrics.json`` (floats, ints, strings, lists and None only).
    """
    start = time.perf_counter()
    out_dir = Path(out_dir)
    if window is None:
        window = window_half_width(config.window_seconds, subject.fps)
    if window < 0:
        raise ValueError(f"window: expected a half-width of ≥ 0 frames, got {window}")
    device = avatar.offset.device
    pose, transl = evaluation_poses(subject, body, device, corrections, smoothing=config.pose_smoothing)
    ev = _Evaluator(avatar, body, subject, config, window, log)
    notes = []
    if not ev.test:
        notes.append(f"subject {subject.name!r} has no held-out (test) frames")
    if not ev.novel_by_frame:
        notes.append(f"subject {subject.name!r} has no novel views")
    if not bool(avatar.cloth.any()):
        notes.append("the avatar has no cloth Gaussians: no cloth metrics")
    elif not ev.gt_garments:
        notes.append("no ground-truth garment mesh: no Chamfer distance")
    keys = sheet_keys(ev.test, ev.novel, config.sheet_frames, config.sheet_novel_views)
    m, kept = ev.run(pose, transl, set(keys))
    masks = "on ground truth and prediction" if config.mask_prediction else "on ground truth only"
    metrics: dict[str, Any] = {
        "subject": subject.name,
        "device": str(device),
        "protocol": {
            "background": "white",
            "masks": f"ground-truth mask {masks}",
            "window_half_width": window,
            "fps": float(subject.fps),
            "closim": config.closim,
            "poses": "stored (training-frame corrections applied to training frames only)",
            "pose_smoothing_seconds": config.pose_smoothing,
        },
        "fit_seconds": _num(fit_seconds if fit_seconds is not None else _last(history, "seconds")),
        "heldout": m["heldout"],
        "novel_view": m["novel_view"],
        "temporal": {"flicker": _num(m["flicker"]), "pairs": m["flicker_pairs"]},
        "cloth": m["cloth"],
        "lpips_note": ev.lpips_note or "LPIPS v0.1 (AlexNet)",
    }
    if selection is not None:
        metrics["selection"] = selection
    if not m["flicker_pairs"] and ev.test:
        notes.append("no two consecutive held-out frames: no flicker")
    if config.fit_test_poses and not ev.test:
        notes.append("no held-out frames: no test-time pose fitting")
    elif config.fit_test_poses:
        fit_pose, fit_transl, summary = ev.fit_test_poses(pose, transl)
        fitted, _ = ev.run(fit_pose, fit_transl)
        metrics["pose_fit"] = {**summary, "config": dataclasses.asdict(config.pose_fit)}
        metrics["heldout_fitted_poses"] = fitted["heldout"]
        metrics["novel_view_fitted_poses"] = fitted["novel_view"]
        metrics["temporal"]["flicker_fitted_poses"] = _num(fitted["flicker"])
        metrics["cloth_fitted_poses"] = fitted["cloth"]
    metrics["notes"] = notes
    metrics["eval_seconds"] = time.perf_counter() - start
    out_dir.mkdir(parents=True, exist_ok=True)
    write_figures(out_dir, kept, keys, subject, history, metrics, log)
    write_json(out_dir / METRICS_FILE, metrics)
    log(f"metrics: {out_dir / METRICS_FILE}")
    return metrics


def _last(history: Sequence[dict[str, float]] | None, key: str) -> float | None:
    rows = [row for row in history or () if key in row]
    return rows[-1][key] if rows else None

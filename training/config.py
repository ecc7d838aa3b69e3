"""Configuration of a fit: one frozen dataclass per concern, composed into :class:`FitConfig`.

Presets (:func:`preset`): ``fast`` (a smoke run in seconds, CI), ``default`` (``FitConfig()`` itself;
the CPU target: the default subject in ≤ 10 minutes on a 2-core machine; no stretch or bending terms, CloSim's
learning rate, the offset L2 and the normal weight tuned for its short schedule of 400 steps, which
generalises better than a longer one, and a shading model, see :func:`preset`)
and ``paper`` (the paper's settings: upsampled template, isotropic Gaussians of opacity 1, full
schedule; meant for a GPU). The resolved config is saved as JSON with every run (:func:`to_json` /
:func:`from_json`).
"""

from __future__ import annotations

import dataclasses
import json
import re
import types
import typing
from dataclasses import dataclass, field

from monocloth_warp.avatar.closim import CloSimConfig
from monocloth_warp.avatar.cloth_skinning import CLOTH_SKINNING
from monocloth_warp.avatar.garment import GarmentConfig
from monocloth_warp.avatar.model import AvatarConfig
from monocloth_warp.avatar.shading import ShadingConfig


def _require(ok: bool, message: str) -> None:
    if not ok:
        raise ValueError(message)


def _count(name: str, value: object, minimum: int) -> None:
    _require(
        isinstance(value, int) and not isinstance(value, bool) and value >= minimum,
        f"{name}: expected an integer ≥ {minimum}, got {value!r}",
    )


# The devices a fit runs on: the CPU or a CUDA device (checked for existence by the CLI before a run).
DEVICE_NAME = re.compile(r"cpu|cuda(:\d+)?")


def _positive(name: str, value: object, *, allow_zero: bool = False) -> None:
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and (value >= 0 if allow_zero else value > 0)
    _require(ok, f"{name}: expected a number {'≥' if allow_zero else '>'} 0, got {value!r}")


@dataclass(frozen=True)
class DataConfig:
    """How the frames are loaded and sampled."""

    format: str = "auto"
    downscale: int = 1  # integer factor applied on load (intrinsics scaled)
    # The camera of a folder of frames without cameras.npz (one of the two; None for every other subject):
    # vertical field of view in degrees, or focal length in pixels of the full-size images.
    fov_deg: float | None = None
    focal_px: float | None = None
    background: str = "white"  # white | black | random: colour the avatar and the targets are composited on
    window_seconds: float = 0.2  # Δt of CloSim's pose window {T−Δt, T, T+Δt} (the paper's 0.2 s)
    # σ in seconds of the temporal low-pass applied to the subject's stored poses, for training and
    # evaluation alike (monocloth_warp.body.motion.smooth_poses; 0: the poses as stored), or "auto":
    # σ from the poses' own frame-to-frame jitter (monocloth_warp.body.motion.auto_smoothing; 0 for
    # poses that do not jitter). Per-frame monocular pose estimates jitter; exact poses do not.
    pose_smoothing: float | str = 0.0
    # Normal (and skin depth) priors for a subject that has no normals (NeuMan, PeopleSnapshot, a
    # frames folder): "auto" builds them on the training frames from the stored poses' body and the
    # masks (monocloth_warp.data.geometry_priors), "off" fits such a subject without the normal term.
    geometry_priors: str = "auto"

    def __post_init__(self) -> None:
        from monocloth_warp.data.load import FORMATS

        _require(
            self.format == "auto" or self.format in FORMATS,
            f"data.format: expected auto or one of {', '.join(FORMATS)}, got {self.format!r}",
        )
        _count("data.downscale", self.downscale, 1)
        _require(
            self.background in ("white", "black", "random"),
            f"data.background: expected white, black or random, got {self.background!r}",
        )
        _positive("data.window_seconds", self.window_seconds)
        _require(
            self.geometry_priors in ("auto", "off"),
            f"data.geometry_priors: expected auto or off, got {self.geometry_priors!r}",
        )
        if self.pose_smoothing != "auto":
            _positive("data.pose_smoothing", self.pose_smoothing, allow_zero=True)
            _require(
                self.pose_smoothing < float("inf"),
                f"data.pose_smoothing: expected auto or a finite σ in seconds, got {self.pose_smoothing}",
            )
        if self.fov_deg is not None:
            _positive("data.fov_deg", self.fov_deg)
            _require(self.fov_deg < 180, f"data.fov_deg: expected a field of view below 180°, got {self.fov_deg}")
        if self.focal_px is not None:
            _positive("data.focal_px", self.focal_px)
        _require(
            self.fov_deg is None or self.focal_px is None,
            "data.fov_deg, data.focal_px: give one of them (a field of view or a focal length), not both",
        )


@dataclass(frozen=True)
class ModelConfig:
    # One Gaussian per vertex of the upsampled template (else the base mesh), or "auto": the upsampled
    # template where the video's cloth labels leave the gap between the thighs open (clothing that
    # follows the body), the base mesh under a skirt or dress (monocloth_warp.avatar.cloth_skinning).
    upsampled: bool | str = True
    avatar: AvatarConfig = field(default_factory=AvatarConfig)
    # How the cloth Gaussians are skinned once the cloth set is fixed: "body" (the body's weights),
    # "hips" (leg bones handed to the pelvis: skirts, dresses) or "auto" (hips when the video's cloth
    # labels span the gap between the thighs, as a skirt or dress does); see monocloth_warp.avatar.cloth_skinning.
    cloth_skinning: str = "auto"
    # Where the cloth Gaussians live once the cloth set is fixed: on a garment mesh of their own,
    # simulated along the motion (loose garments), or on the body template (see avatar.garment).
    garment: GarmentConfig = field(default_factory=GarmentConfig)

    def __post_init__(self) -> None:
        _require(
            isinstance(self.upsampled, bool) or self.upsampled == "auto",
            f"model.upsampled: expected true, false or 'auto', got {self.upsampled!r}",
        )
        _require(
            self.cloth_skinning in CLOTH_SKINNING,
            f"model.cloth_skinning: expected one of {CLOTH_SKINNING}, got {self.cloth_skinning!r}",
        )


@dataclass(frozen=True)
class LossConfig:
    """Weights of every term (0 disables a term and skips its computation)."""

    l1: float = 0.8
    ssim: float = 0.2
    # Mean squared error of the image (off in the presets). PSNR is squared error: where the garment's
    # print cannot be registered, its minimiser is the mean colour, while L1 (the median) and SSIM's
    # contrast term reward a sharp print in the wrong place.
    l2: float = 0.0
    lpips: float = 0.0  # needs local LPIPS weights (see monocloth_warp.metrics); skipped with a notice
    cloth: float = 0.5  # L_cloth: cloth Gaussians rendered alone vs the masked garment pixels
    classifier: float = 1.0  # BCE of the rendered cloth probability vs the cloth mask (decomposition)
    normal: float = 5.0  # λ_N, λ_D, λ_S of L_geo
    depth: float = 1.0
    silhouette: float = 2.0
    # The normal weight's fraction at the last step: it decays geometrically from λ_N when the cloth
    # set is fixed (where the normals hold the geometry through CloSim's start) to normal_final · λ_N.
    normal_final: float = 1.0
    # The normal weight's factor until the cloth set is fixed (the static phase that shapes the
    # canonical Gaussians and trains the cloth classifier).
    normal_initial: float = 1.0
    # Pixels at the mask's edge the normal term skips (the mask eroded by this many pixels): there the
    # rendered normal blends Gaussians of both sides of the silhouette and an estimator's normals are
    # least reliable; the silhouette term owns the edge.
    normal_rim: int = 0
    temporal: float = 0.1  # λ_temp
    offset: float = 1.0  # L2 of CloSim offsets and pose-dependent body offsets
    canonical_offset: float = 0.1  # L2 of the static canonical offsets
    face_hands: float = 10.0  # vertex-level supervision: face and hand Gaussians stay on the body surface
    stretch: float = 1.0  # physics terms on the cloth Gaussians' mesh
    bending: float = 0.1
    collision: float = 100.0
    collision_margin: float = 0.003  # metres
    # What the collision term measures each cloth Gaussian's clearance against: "canonical" charges
    # only what it loses below its own clearance from the body in the canonical pose (clamped to the
    # margin), so cloth Gaussians that fitted the silhouette a little inside the body are not blown out
    # when the cloth set is fixed, while cloth the posed legs run into is pushed out; "skinned": below
    # where the skinned cloth is in that frame (only what CloSim's offsets take away); "body": the
    # margin from the body itself.
    collision_reference: str = "canonical"
    inertia: float = 0.01
    pose: float = 1.0  # regulariser of the per-frame pose corrections
    # Screen-space motion of the Gaussians vs the video's own optical flow (monocloth_warp.data.flow),
    # between consecutive training frames; the error is in image sizes (pixels / longer side).
    flow: float = 0.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            if f.name != "collision_reference":
                _positive(f"loss.{f.name}", getattr(self, f.name), allow_zero=True)
        _require(
            self.collision_reference in COLLISION_REFERENCES,
            f"loss.collision_reference: expected one of {', '.join(COLLISION_REFERENCES)}, "
            f"got {self.collision_reference!r}",
        )


COLLISION_REFERENCES = ("canonical", "skinned", "body")


@dataclass(frozen=True)
class DensifyConfig:
    """Densification and pruning of the template's Gaussians (:mod:`monocloth_warp.training.densify`):
    every ``every`` steps from ``start`` to ``stop``, mesh edges whose ends' mean screen-space positional
    gradient exceeds ``grad_threshold`` are split, and Gaussians made by a split whose opacity fell below
    ``prune_opacity`` are merged back. Off when ``every`` or ``max_added`` is 0."""

    every: int = 0  # steps between densifications (0: off)
    start: int = 0  # first step one may happen at
    stop: int = 0  # last step one may happen at (0: optim.steps)
    # Mean over the steps a Gaussian was drawn of |dL/d(projected centre)| in normalised device units
    # (pixels × half the image size, as 3D Gaussian Splatting measures it; its default is 0.0002).
    # With this project's loss mix (the normal and silhouette terms dominate) the median is ~4e-3 at
    # 192², so 0.0002 lets nearly every drawn Gaussian qualify and the cap decides, highest first.
    grad_threshold: float = 0.0002
    max_added: float = 0.25  # at most this fraction of the initial Gaussians added over the fit
    prune_opacity: float = 0.005  # 0: never prune

    def __post_init__(self) -> None:
        _count("optim.densify.every", self.every, 0)
        _count("optim.densify.start", self.start, 0)
        _count("optim.densify.stop", self.stop, 0)
        _require(
            self.stop == 0 or self.stop >= self.start,
            f"optim.densify.stop: expected 0 or ≥ optim.densify.start ({self.start}), got {self.stop!r}",
        )
        _positive("optim.densify.grad_threshold", self.grad_threshold)
        _positive("optim.densify.max_added", self.max_added, allow_zero=True)
        _require(
            isinstance(self.prune_opacity, (int, float)) and 0 <= self.prune_opacity < 1,
            f"optim.densify.prune_opacity: expected a number in [0, 1), got {self.prune_opacity!r}",
        )

    @property
    def enabled(self) -> bool:
        return self.every > 0 and self.max_added > 0


# The optimiser's parameter groups (training.trainer.Trainer), the names optim.lr_scale and optim.frozen use.
PARAMETER_GROUPS = (
    "offset", "color", "log_scale", "rotation", "opacity", "triplane", "classifier", "closim", "body_mlp",
    "shading", "pose", "latent", "latent_decoder",
)  # fmt: skip


@dataclass(frozen=True)
class OptimConfig:
    steps: int = 2000
    decomposition_steps: int = 400  # steps before the cloth set is fixed and CloSim starts
    lr: float = 1e-3  # the paper's base rate; groups scale it
    lr_scale: dict[str, float] = field(
        default_factory=lambda: {
            "offset": 0.5,
            "color": 10.0,
            "log_scale": 5.0,
            "rotation": 1.0,
            "opacity": 10.0,
            "triplane": 10.0,
            "classifier": 1.0,
            "closim": 1.0,
            "body_mlp": 1.0,
            "shading": 5.0,  # the light's direction and ambient share (with a shading model)
            "pose": 0.5,
        }
    )
    final_lr_fraction: float = 0.1  # exponential decay to this fraction of each rate at the last step
    checkpoint_every: int = 500
    log_every: int = 25
    # Model selection (training.validation): hold back this many training frames (spread over the
    # training split, never its first or last; 0: off), render them every `validate_every` steps once
    # the cloth set is fixed as evaluation renders held-out frames, and end the fit with the state of
    # the best PSNR on the person; stop after `early_stopping_patience` validations without a gain
    # (0: never stop early, only keep the best).
    validation_frames: int = 0
    validate_every: int = 50
    early_stopping_patience: int = 0
    # Frames between the knots of the per-frame pose corrections (monocloth_warp.body.refine, its
    # knot_spacing): 1 learns one correction per frame; s > 1 learns corrections every s frames,
    # interpolated between, so that each is informed by every frame around it.
    pose_knots: int = 1
    # Steps at which the training frames' poses are fitted to their images with the avatar frozen
    # (monocloth_warp.evaluation.protocol.fit_frame_poses, the held-out frames' test-time fit), from
    # the current corrections, `pose_refit_steps` Adam steps per frame; the result becomes the
    # frames' corrections and the fit goes on from there. Empty: off. A step at the decomposition
    # runs before the cloth set is fixed, on the static avatar.
    pose_refit: tuple[int, ...] = ()
    pose_refit_steps: int = 100
    densify: DensifyConfig = field(default_factory=DensifyConfig)
    # Parameter groups (PARAMETER_GROUPS) that take no gradient and stay as they start: a fit from a
    # pretrained prior with its shared networks frozen (monocloth fit --prior --freeze-prior).
    frozen: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "frozen", tuple(self.frozen))
        object.__setattr__(self, "pose_refit", tuple(self.pose_refit))
        for step in self.pose_refit:
            _require(
                isinstance(step, int) and not isinstance(step, bool) and 0 < step < self.steps,
                f"optim.pose_refit: expected steps between 1 and optim.steps - 1 = {self.steps - 1}, got {step!r}",
            )
        _require(
            len(set(self.pose_refit)) == len(self.pose_refit),
            f"optim.pose_refit: expected each step once, got {list(self.pose_refit)}",
        )
        _require(
            not self.pose_refit or self.pose_knots == 1,
            f"optim.pose_refit: fits one correction per frame; set optim.pose_knots=1 (got {self.pose_knots})",
        )
        _count("optim.pose_refit_steps", self.pose_refit_steps, 1)
        unknown = sorted(set(self.frozen) - set(PARAMETER_GROUPS))
        _require(not unknown, f"optim.frozen: unknown groups {unknown}; expected some of {list(PARAMETER_GROUPS)}")
        _count("optim.steps", self.steps, 1)
        _count("optim.validation_frames", self.validation_frames, 0)
        _count("optim.validate_every", self.validate_every, 1)
        _count("optim.early_stopping_patience", self.early_stopping_patience, 0)
        _count("optim.decomposition_steps", self.decomposition_steps, 0)
        _count("optim.checkpoint_every", self.checkpoint_every, 1)
        _count("optim.log_every", self.log_every, 1)
        _count("optim.pose_knots", self.pose_knots, 1)
        _positive("optim.lr", self.lr)
        _require(
            0 < self.final_lr_fraction <= 1,
            f"optim.final_lr_fraction: expected in (0, 1], got {self.final_lr_fraction!r}",
        )
        unknown = sorted(set(self.lr_scale) - set(PARAMETER_GROUPS))
        _require(not unknown, f"optim.lr_scale: unknown groups {unknown}; expected some of {list(PARAMETER_GROUPS)}")
        for name, scale in self.lr_scale.items():
            _positive(f"optim.lr_scale.{name}", scale, allow_zero=True)


@dataclass(frozen=True)
class AblationConfig:
    """The paper's Table 3 ablations, plus ours."""

    no_closim: bool = False  # w/o Δ*: LBS only, no CloSim offsets
    no_temporal: bool = False  # single-frame input and supervision at T (no window, no L_temp)
    no_geometry: bool = False  # w/o L_geo
    no_physics: bool = False  # without the physics-informed cloth terms
    no_pose_refinement: bool = False


# The `default` preset is FitConfig()'s own value: the sections below depart from their classes'
# defaults (the paper's settings) as follows (measurements in docs/fidelity.md and
# docs/benchmarks/quality.md):
# * data.pose_smoothing "auto": σ from the stored poses' own jitter, so estimated poses are
#   low-passed (noisy-poses +0.76 dB on the person at σ = 0.05 s) and exact ones are left alone.
# * model.upsampled "auto": the upsampled template (4× the Gaussians) for clothing that follows the body
#   (on the person +0.64 dB on `tight`, +0.27 on another t-shirt and trousers, 2.5-3× the fit's time), one
#   Gaussian per base-mesh vertex under a skirt or dress, where more Gaussians are no gain (−1.36, +0.05,
#   +0.28, −0.23 on four loose-garment subjects; docs/fidelity.md); shading "lambert": a base
#   colour times a learned light on the posed normal (+0.6 dB held-out on the default subject, better
#   SSIM, novel views and flicker, about 5 % more time per step); CloSim's products from bfloat16
#   operands on a CPU that has them natively (closim.matmul "auto": its forward + backward 1.8× faster,
#   the suite's held-out PSNR on the person −0.10 … +0.12 dB, inside rounding; docs/performance.md), and
#   the cloth classifier's and body MLP's products of the canonical features likewise (matmul "auto").
# * loss: no stretch or bending terms (their rest shape is the body template's skin-tight surface, so
#   for a loose garment they penalise exactly the deformation CloSim has to produce; collision and
#   inertia stay); λ_N = 10 (the paper's 5) and the offset L2 at 0.1, so that in a short schedule
#   CloSim's offsets reach the garment's silhouette; the normal term only from the hand-over on
#   (normal_initial = 0: normals in the static phase cost the body-hugging `tight` subject 2.8 dB).
# * optim: 400 steps with the cloth set fixed at 170 (longer fits generalise worse: 400 beat 800 on all
#   four suite subjects, in half the time) and CloSim at 5× the base learning rate. Model selection on
#   held-back frames stays off (it cost 0.45 dB on the default subject).
def _default_data() -> DataConfig:
    return DataConfig(pose_smoothing="auto")


def _default_model() -> ModelConfig:
    return ModelConfig(
        upsampled="auto",
        avatar=AvatarConfig(shading=ShadingConfig(model="lambert"), closim=CloSimConfig(matmul="auto"), matmul="auto"),
    )


def _default_loss() -> LossConfig:
    return LossConfig(stretch=0.0, bending=0.0, normal=10.0, normal_initial=0.0, offset=0.1)


def _default_optim() -> OptimConfig:
    return OptimConfig(steps=400, decomposition_steps=170, lr_scale={**OptimConfig().lr_scale, "closim": 5.0})


@dataclass(frozen=True)
class FitConfig:
    """A whole fit's configuration; ``FitConfig()`` is the ``default`` preset (comment above)."""

    data: DataConfig = field(default_factory=_default_data)
    model: ModelConfig = field(default_factory=_default_model)
    loss: LossConfig = field(default_factory=_default_loss)
    optim: OptimConfig = field(default_factory=_default_optim)
    ablation: AblationConfig = field(default_factory=AblationConfig)
    seed: int = 0
    device: str = "cpu"

    def __post_init__(self) -> None:
        _require(
            isinstance(self.device, str) and DEVICE_NAME.fullmatch(self.device) is not None,
            f"device: expected cpu, cuda or cuda:INDEX, got {self.device!r}",
        )


def preset(name: str) -> FitConfig:
    """``fast`` | ``default`` (``FitConfig()``) | ``paper`` (see the module docstring)."""
    if name == "fast":
        return FitConfig(
            data=DataConfig(),
            model=ModelConfig(
                upsampled=False,
                avatar=AvatarConfig(triplane_resolution=32, closim=CloSimConfig(hidden=32, mlp_hidden=32)),
            ),
            loss=LossConfig(),
            optim=OptimConfig(steps=12, decomposition_steps=4, checkpoint_every=6, log_every=4),
        )
    if name == "default":
        return FitConfig()
    if name == "paper":
        return FitConfig(
            data=DataConfig(),
            model=ModelConfig(upsampled=True, avatar=AvatarConfig(isotropic=True, learn_opacity=False)),
            loss=LossConfig(lpips=0.1),
            optim=OptimConfig(steps=30000, decomposition_steps=3000, checkpoint_every=2000),
        )
    raise ValueError(f"preset: expected 'fast', 'default' or 'paper', got {name!r}")


PRESETS = ("fast", "default", "paper")


def to_json(config: FitConfig) -> str:
    return json.dumps(dataclasses.asdict(config), indent=2, sort_keys=True)


def _build(cls, values: dict, where: str):
    hints = typing.get_type_hints(cls)
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = set(values) - known
    if unknown:
        raise ValueError(f"{where}: unknown fields {sorted(unknown)}; expected some of {sorted(known)}")
    kwargs = {}
    for name, value in values.items():
        hint = hints[name]
        if dataclasses.is_dataclass(hint):
            if not isinstance(value, dict):
                raise ValueError(
                    f"{where}.{name}: expected a section {{FIELD: VALUE, …}} ({hint.__name__}), got {value!r}"
                )
            kwargs[name] = _build(hint, value, f"{where}.{name}")
        else:
            if not _fits(value, hint):
                raise ValueError(f"{where}.{name}: expected {_type_name(hint)}, got {value!r}")
            kwargs[name] = value
    for f in dataclasses.fields(cls):  # a section the text leaves out: its class defaults, as for a field
        if f.name not in kwargs and dataclasses.is_dataclass(hints[f.name]):
            kwargs[f.name] = hints[f.name]()
    return cls(**kwargs)


def from_json(text: str) -> FitConfig:
    """Inverse of :func:`to_json`; unknown fields are an error naming them. A field (or section) the text
    leaves out takes its class's default — what a file written before the field existed meant (a new
    lever is off there) — not the ``default`` preset's value."""
    return _build(FitConfig, json.loads(text), "config")


def _type_name(hint) -> str:
    if dataclasses.is_dataclass(hint):
        return f"a section ({hint.__name__})"
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_type_name(a) for a in typing.get_args(hint))
    if origin is not None:
        return {dict: "a mapping {KEY: VALUE, …}", tuple: "a list [A, B, …]", list: "a list [A, B, …]"}.get(
            origin, str(hint)
        )
    return {int: "an integer", float: "a number", str: "a string", bool: "true or false", type(None): "null"}.get(
        hint, getattr(hint, "__name__", str(hint))
    )


def _fits(value: object, hint) -> bool:
    """Whether ``value`` is of the field type ``hint`` (the plain types a config holds; others pass)."""
    if dataclasses.is_dataclass(hint):
        return isinstance(value, hint)
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        return any(_fits(value, a) for a in typing.get_args(hint))
    if origin is not None:
        return isinstance(value, (list, tuple) if origin in (tuple, list) else origin)
    if hint is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if hint in (str, bool, type(None)):
        return isinstance(value, hint)
    return True


def _check_type(dotted: str, value: object, hint, where: str = "override") -> None:
    if dataclasses.is_dataclass(hint) and not isinstance(value, hint):
        first = dataclasses.fields(hint)[0].name
        raise ValueError(
            f"{where} {dotted}={value!r}: {dotted} is a section ({hint.__name__}), not a value; "
            f"set one of its fields, e.g. {dotted}.{first}=VALUE"
        )
    if not _fits(value, hint):
        raise ValueError(f"{where} {dotted}={value!r}: expected {_type_name(hint)}")


def with_overrides(config: FitConfig, overrides: dict[str, object]) -> FitConfig:
    """Replace nested fields by dotted name, e.g. ``{"optim.steps": 100, "loss.lpips": 0.0}``.

    An entry of a mapping field is named by its key: ``{"optim.lr_scale.pose": 5.0}`` changes that
    one scale and keeps the others.
    """
    for dotted, value in overrides.items():
        path = dotted.split(".")
        chain = [config]
        for part in path[:-1]:
            if not hasattr(chain[-1], part):
                raise ValueError(f"override {dotted!r}: no field {part!r}")
            chain.append(getattr(chain[-1], part))
        target = chain[-1]
        if isinstance(target, dict) and len(chain) >= 2:  # an entry of a mapping field: its value type
            mapping_hint = typing.get_type_hints(type(chain[-2]))[path[-2]]
            _check_type(dotted, value, typing.get_args(mapping_hint)[1])
            new = {**target, path[-1]: value}
        else:
            if not dataclasses.is_dataclass(target) or path[-1] not in {f.name for f in dataclasses.fields(target)}:
                raise ValueError(f"override {dotted!r}: no field {path[-1]!r}")
            _check_type(dotted, value, typing.get_type_hints(type(target))[path[-1]])
            new = dataclasses.replace(target, **{path[-1]: value})
        for parent, part in zip(reversed(chain[:-1]), reversed(path[:-1]), strict=True):
            if isinstance(parent, dict):
                raise ValueError(f"override {dotted!r}: {part!r} is an entry of a mapping, not a section")
            new = dataclasses.replace(parent, **{part: new})
        config = new
    return config

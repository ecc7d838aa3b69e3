"""The embedded default subject: Anny in a simulated dress, walking a circle and twisting, ray-cast.

:func:`make_default_subject` builds it (or any variant a :class:`DefaultSubjectConfig` describes):

1. an Anny body (:mod:`monocloth_warp.body`) at a non-default phenotype;
2. a motion (:mod:`.choreography`; default: a walk around a full circle, then twists in place with
   swinging arms), posed on the body's base mesh by the body model;
3. a loose garment (:mod:`monocloth_warp.cloth`, glued on by :mod:`.dressing`) built around the
   body and simulated by the XPBD solver against the moving body — from its rest state, through a
   pre-roll that eases the body into the first frame and lets the cloth settle, then along the
   motion; or tight clothes painted onto the body's texture (:mod:`.outfit`: a t-shirt, trousers
   and shoes, labelled per texel);
4. procedural textures (:mod:`.textures`): skin with a face, hair and nails painted by 3D
   position, and a printed fabric;
5. rendered by the independent ray caster and written by :func:`~.scene.synthesize_subject`: RGB,
   mask, cloth labels, depth, normals, GT meshes (``body``, ``garment``), cameras, poses, a
   train/test split by frame (the last frames are held-out poses) and novel views of test frames.

Poses (``poses.npz``) are in the body module's parameterisation, ready for
``load_body_model("anny", phenotype=...)`` and ``body.forward(pose, transl=transl)``:

* ``pose`` ``[N, J, 3, 3]`` — per-joint rotations relative to Anny's rest pose (``J`` = 104, in
  ``metadata.body_model.joint_names`` order); ``transl`` ``[N, 3]`` metres. With ``pose_noise`` or
  ``transl_noise`` these are perturbed (what a pose estimator would hand the fit);
* ``pose_gt``, ``transl_gt`` — the clean poses the images were rendered with.

:data:`SUBJECT_PRESETS` names a suite of configurations (:func:`subject_preset`): ``default``
(exactly ``DefaultSubjectConfig()``), ``tight``, ``skirt`` and ``noisy-poses``.

Generation is deterministic for a config. Without ``out_dir`` the subject is cached under
``$MONOCLOTH_CACHE_DIR`` (default ``~/.cache/monocloth_warp``) ``/subjects/default-<hash>/``, keyed by
the config, :data:`GENERATOR_VERSION` and the Anny version; the subject is assembled in a hidden
sibling folder and renamed into place, so an interrupted run leaves no partial subject.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import roma
import torch

from monocloth_warp.body import BodyModel, anny_model, cache, load_body_model
from monocloth_warp.body.rig import SEMANTIC_JOINTS
from monocloth_warp.cloth import ClothSolverConfig
from monocloth_warp.data.cameras import CameraPath, camera_path
from monocloth_warp.data.subject import DEFAULT_LABEL_MAP, Body
from monocloth_warp.kernels.raycast import Shading

from . import textures
from .anny_appearance import anny_appearance
from .choreography import SEQUENCES, motion_names, named_motion
from .dressing import FABRICS, dress, fabric_texture, simulate, skin_texture
from .outfit import paint_outfit
from .scene import SynthConfig, SynthMesh, synthesize_subject

# Bump whenever a change here changes the subject written for the same config (cache key).
GENERATOR_VERSION = 1

# The label-map classes each garment's pixels carry. Dress and skirt are meshes simulated by the
# cloth solver; the t-shirt and trousers are painted onto the body (:mod:`.outfit`).
GARMENT_LABELS = {
    "dress": ("full_garment",),
    "skirt": ("lower_garment",),
    "tshirt_trousers": ("upper_garment", "lower_garment"),
}
SIMULATED_GARMENTS = ("dress", "skirt")
CAMERAS = ("static", "orbit", "handheld")
DEFAULT_PHENOTYPE = (
    ("gender", 0.2),
    ("age", 0.45),
    ("muscle", 0.4),
    ("weight", 0.55),
    ("height", 0.6),
    ("proportions", 0.6),
)

Log = Callable[[str], None]


@dataclass(frozen=True)
class DefaultSubjectConfig:
    """Everything that decides the default subject (all of it goes into the cache key).

    Attributes:
        width, height: image size in pixels.
        frames: frames kept from the start of the motion; fps: frame rate.
        motion: a :func:`~.choreography.motion_names` entry (``walk_turn``: a walk around a circle,
            then twists in place).
        phenotype: Anny phenotype values, ``(name, value)`` pairs or a mapping (gender 0 is female;
            each in [0, 1]; a phenotype left out is Anny's 0.5); stored as all six, in Anny's order.
        skin_tone: a :data:`~.textures.SKIN_TONES` name.
        garment: ``dress`` (labelled ``full_garment``) or ``skirt`` (``lower_garment``), simulated;
            or ``tshirt_trousers``, painted onto the body (``upper_garment``, ``lower_garment``; shoes
            ``shoes``): no garment mesh, no simulation.
        fabric: garment texture (the t-shirt's, for ``tshirt_trousers``; the trousers are denim),
            ``floral`` (a print), ``stripes`` or ``checks``.
        garment_spacing: target edge length of the garment mesh, metres (0.02: ~6k vertices).
        substeps: cloth-solver substeps per frame; settle_seconds: pre-roll from the pose the garment
            is built in (:func:`build_pose`) into the first frame (both only for simulated garments).
        camera: ``static`` (a tripod; the subject turns in front of it), ``orbit`` or ``handheld``.
        camera_distance: metres to the subject (grown automatically until every frame fits);
            camera_elevation: camera height above the aim point, metres; fov_y_deg: field of view.
        pose_noise: σ (radians) of Gaussian axis-angle noise on the stored rotations of the pelvis
            and the 21 body joints, per frame; transl_noise: σ (metres) on the stored translation.
        seed: seeds pose noise, textures, shading and hand-held shake.
        supersample, shadow_samples: ray-casting quality (0 shadow samples: no shadows);
            light_radius_deg: angular radius of the light (0: hard shadows; soft ones are noisy with
            few shadow samples, and noise in the images is something no fit can reproduce);
            texture_size: body texture height, texels.
        ambient, light: linear intensities of the unshadowed ambient term and of the directional
            light (:class:`~monocloth_warp.kernels.raycast.Shading`); a larger ambient share is a softer light.
        test_fraction: share of frames held out at the end; novel_views: cameras per test frame.
    """

    width: int = 384
    height: int = 384
    frames: int = 147
    fps: float = 30.0
    motion: str = "walk_turn"
    phenotype: tuple[tuple[str, float], ...] = DEFAULT_PHENOTYPE
    skin_tone: str = "medium"
    garment: str = "dress"
    fabric: str = "floral"
    garment_spacing: float = 0.02
    substeps: int = 10
    settle_seconds: float = 1.5
    camera: str = "static"
    camera_distance: float = 3.2
    camera_elevation: float = 0.25
    fov_y_deg: float = 40.0
    pose_noise: float = 0.0
    transl_noise: float = 0.0
    seed: int = 0
    supersample: int = 2
    shadow_samples: int = 1
    light_radius_deg: float = 0.0
    texture_size: int = 1024
    test_fraction: float = 0.2
    novel_views: int = 4
    ambient: float = 0.3
    light: float = 0.85

    def __post_init__(self) -> None:
        def need(ok: bool, name: str, expected: str) -> None:
            if not ok:
                raise ValueError(f"DefaultSubjectConfig.{name}: expected {expected}, got {getattr(self, name)!r}")

        need(16 <= self.width <= 4096, "width", "an image width in [16, 4096]")
        need(16 <= self.height <= 4096, "height", "an image height in [16, 4096]")
        need(self.frames >= 2, "frames", "at least 2")
        need(0 < self.fps <= 240, "fps", "a frame rate in (0, 240]")
        need(self.motion in motion_names(), "motion", f"one of {motion_names()}")
        # One spelling per phenotype (all six, in Anny's order), so equal configs share a cache key.
        values = anny_model.phenotype_vector(dict(self.phenotype))  # raises naming a bad phenotype
        object.__setattr__(self, "phenotype", tuple(zip(anny_model.PHENOTYPES, values.tolist(), strict=True)))
        need(self.skin_tone in textures.SKIN_TONES, "skin_tone", f"one of {tuple(textures.SKIN_TONES)}")
        need(self.garment in GARMENT_LABELS, "garment", f"one of {tuple(GARMENT_LABELS)}")
        need(self.fabric in FABRICS, "fabric", f"one of {FABRICS}")
        need(0.005 <= self.garment_spacing <= 0.1, "garment_spacing", "an edge length in [0.005, 0.1] metres")
        need(1 <= self.substeps <= 100, "substeps", "an int in [1, 100]")
        need(0 <= self.settle_seconds <= 10, "settle_seconds", "seconds in [0, 10]")
        need(self.camera in CAMERAS, "camera", f"one of {CAMERAS}")
        need(0.5 <= self.camera_distance <= 50, "camera_distance", "metres in [0.5, 50]")
        need(abs(self.camera_elevation) <= 5, "camera_elevation", "metres in [-5, 5]")
        need(5 <= self.fov_y_deg <= 120, "fov_y_deg", "degrees in [5, 120]")
        need(0 <= self.pose_noise <= 1, "pose_noise", "radians in [0, 1]")
        need(0 <= self.transl_noise <= 1, "transl_noise", "metres in [0, 1]")
        need(1 <= self.supersample <= 8, "supersample", "an int in [1, 8]")
        need(0 <= self.shadow_samples <= 64, "shadow_samples", "an int in [0, 64]")
        need(0 <= self.light_radius_deg <= 30, "light_radius_deg", "degrees in [0, 30]")
        need(64 <= self.texture_size <= 4096, "texture_size", "texels in [64, 4096]")
        need(0 <= self.ambient <= 2, "ambient", "an intensity in [0, 2]")
        need(0 <= self.light <= 2, "light", "an intensity in [0, 2]")
        need(0 < self.test_fraction < 1, "test_fraction", "a fraction in (0, 1)")
        need(self.novel_views >= 0, "novel_views", "a count >= 0")
        duration = (self.frames - 1) / self.fps
        if self.motion in SEQUENCES:
            longest = sum(s.duration for s in SEQUENCES[self.motion])
            need(duration <= longest + 1e-9, "frames", f"at most {int(longest * self.fps) + 1} at {self.fps:g} fps")

    def key(self) -> str:
        """Cache key: a hash of this config, :data:`GENERATOR_VERSION` and the Anny version.

        Fields added since the first version (:data:`_LATER_FIELDS`) enter it only when they differ
        from their defaults, so every config that existed before them keeps its key and its cache.
        """
        config = dataclasses.asdict(self)
        for name in _LATER_FIELDS:
            if config[name] == _DEFAULTS[name]:
                del config[name]
        return cache.cache_key(generator=GENERATOR_VERSION, anny=anny_model.anny_version(), config=config)


_DEFAULTS = {f.name: f.default for f in dataclasses.fields(DefaultSubjectConfig)}
_LATER_FIELDS = ("ambient", "light")

# The subject suite: named configurations, as changes to DefaultSubjectConfig().
SUBJECT_PRESETS: dict[str, dict] = {
    # The embedded default subject: a loose floral dress, hard light.
    "default": {},
    # Body-hugging clothes under soft light, as in the real videos monocular-avatar papers report on:
    # a printed t-shirt and jeans painted onto the body (they move with the skin: no garment mesh),
    # shoes; no shadows (soft shadows from a few rays per point are noise, and many rays cost minutes
    # per subject) with half the light ambient, so the shading still follows the pose but nothing
    # hard moves across the clothes.
    "tight": {
        "garment": "tshirt_trousers",
        "fabric": "floral",
        "phenotype": (("gender", 0.8), ("age", 0.4), ("weight", 0.5), ("height", 0.55)),
        "skin_tone": "light",
        "shadow_samples": 0,
        "ambient": 0.5,
        "light": 0.55,
    },
    # A striped skirt on another body and skin tone, twisting in place, filmed by an orbiting camera.
    "skirt": {
        "garment": "skirt",
        "fabric": "stripes",
        "phenotype": (("gender", 0.9), ("weight", 0.9), ("height", 0.35)),
        "skin_tone": "brown",
        "motion": "turn_and_swing",
        "camera": "orbit",
    },
    # The default subject with its stored poses perturbed as a monocular estimate's are: about 2.3°
    # per joint (22 joints: errors compound to 2–4 cm at the wrists and ankles, the size of the
    # PA-MPJPE of good video estimators after refinement) and 1.5 cm of root jitter per frame.
    "noisy-poses": {"pose_noise": 0.04, "transl_noise": 0.015},
}


def subject_preset(name: str) -> DefaultSubjectConfig:
    """The :data:`SUBJECT_PRESETS` configuration ``name`` (``dataclasses.replace`` it to change fields)."""
    if name not in SUBJECT_PRESETS:
        raise ValueError(f"subject preset: unknown name {name!r}; expected one of {', '.join(SUBJECT_PRESETS)}")
    return DefaultSubjectConfig(**SUBJECT_PRESETS[name])


def default_subject_path(config: DefaultSubjectConfig = DefaultSubjectConfig()) -> Path:
    """Where :func:`make_default_subject` caches ``config``'s subject."""
    return cache.cache_root() / "subjects" / f"default-{config.key()}"


def make_default_subject(
    out_dir: str | Path | None = None,
    config: DefaultSubjectConfig = DefaultSubjectConfig(),
    *,
    device: torch.device | str = "cpu",
    overwrite: bool = False,
    log: Log | None = None,
) -> Path:
    """Generate (or find) the subject of ``config``; returns its folder (the monocloth format).

    Args:
        out_dir: where to write it; default: the cache (:func:`default_subject_path`). A folder that
            already holds this config's subject is returned as is.
        config: what to generate.
        device: where to simulate and ray-cast (``cpu`` or ``cuda``). CPU and CUDA results agree to
            float round-off, not bit for bit, so the cache key leaves the device out.
        overwrite: replace whatever ``out_dir`` holds (another config's subject, for instance).
        log: called with one line per stage (and timing), e.g. ``print``.
    """
    path = default_subject_path(config) if out_dir is None else Path(out_dir)
    if _holds(path, config) and not overwrite:
        return path
    if path.exists() and not overwrite and out_dir is not None:
        raise FileExistsError(f"{path}: already exists and holds something else (pass overwrite=True to replace it)")
    try:
        return _generate(path, config, torch.device(device), overwrite or out_dir is None, log or (lambda _: None))
    except FileExistsError:
        if _holds(path, config):  # another process finished the same subject first
            return path
        raise


def _holds(path: Path, config: DefaultSubjectConfig) -> bool:
    try:
        doc = json.loads((path / "subject.json").read_text())
    except (OSError, ValueError):
        return False
    return doc.get("metadata", {}).get("default_subject", {}).get("key") == config.key()


def _noisy(body: BodyModel, poses: torch.Tensor, transl: torch.Tensor, config: DefaultSubjectConfig):
    """The stored (perturbed) poses: axis-angle noise on the semantic joints' drive bones, noise on transl."""
    rng = np.random.default_rng(config.seed)
    joints = [body.data.bone(name) for name in SEMANTIC_JOINTS]
    rotvec = torch.as_tensor(rng.normal(0.0, config.pose_noise, (poses.shape[0], len(joints), 3)), dtype=poses.dtype)
    offset = torch.as_tensor(rng.normal(0.0, config.transl_noise, tuple(transl.shape)), dtype=transl.dtype)
    noisy = poses.clone()
    noisy[:, joints] = poses[:, joints] @ roma.rotvec_to_rotmat(rotvec)
    return noisy, transl + offset


def _centres(points: torch.Tensor) -> torch.Tensor:
    """``[N, 3]`` the subject's centre per frame, smoothed over 9 frames, at the middle of its height range."""
    centre = points.mean(1)
    padded = torch.nn.functional.pad(centre.T[:, None], (4, 4), mode="replicate")
    centre = torch.nn.functional.conv1d(padded, torch.ones(1, 1, 9, dtype=centre.dtype) / 9)[:, 0].T.contiguous()
    centre[:, 1] = 0.5 * (points[..., 1].amin() + points[..., 1].amax())
    return centre


def _cameras(
    config: DefaultSubjectConfig, points: torch.Tensor, targets: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, float]:
    """``(Ks [N, 3, 3], viewmats [N, 4, 4], distance)``: the camera path, moved back until every frame fits.

    ``points [N, P, 3]`` are the subject's vertices per frame (a subsample). Every camera aims at
    ``targets [N, 3]``, the subject's smoothed centre: a static one stays where it was put for the
    first frame and pans like a camera on a tripod, an orbiting one circles the subject, a
    hand-held one shakes.
    """
    distance = config.camera_distance
    margin = 0.04 * min(config.width, config.height)
    for _ in range(60):
        height = float(targets[0, 1]) + config.camera_elevation
        path = CameraPath(config.camera, distance=distance, height=height, fov_y_deg=config.fov_y_deg, seed=config.seed)
        Ks, viewmats = camera_path(path, targets, config.width, config.height)
        cam = points @ viewmats[:, :3, :3].transpose(-1, -2) + viewmats[:, None, :3, 3]
        uv = cam[..., :2] / cam[..., 2:].clamp(min=1e-6) * Ks[:, None, [0, 1], [0, 1]] + Ks[:, None, :2, 2]
        inside = (uv[..., 0] > margin) & (uv[..., 0] < config.width - margin) & (cam[..., 2] > 0.1)
        inside &= (uv[..., 1] > margin) & (uv[..., 1] < config.height - margin)
        if bool(inside.all()):
            return Ks, viewmats, distance
        distance *= 1.05
    raise ValueError(f"camera: the subject does not fit the view even {distance:.1f} m away; widen fov_y_deg")


_POSE_KEYS = {
    "pose": "[N, J, 3, 3] rotations relative to the rest pose (monocloth_warp.body), perturbed by pose_noise",
    "transl": "[N, 3] root translation in metres, perturbed by transl_noise",
    "pose_gt": "[N, J, 3, 3] the clean rotations the images were rendered with",
    "transl_gt": "[N, 3] the clean root translation",
}


def _metadata(config, body, garment: dict, motion, distance) -> dict:
    return {
        "generator": "monocloth_warp.synth.default_subject",
        "default_subject": {"key": config.key(), "version": GENERATOR_VERSION, "config": dataclasses.asdict(config)},
        "body_model": {
            "name": "anny",
            "source": body.source,
            "phenotype": dict(config.phenotype),
            "canonical": "star",
            "mesh": "base template (BodyModel.template), posed",
            "joint_names": list(body.joint_names),
            "pose_keys": _POSE_KEYS,
            "pose_noise": {
                "rotation_rad": config.pose_noise,
                "translation_m": config.transl_noise,
                "joints": list(SEMANTIC_JOINTS),
                "seed": config.seed,
            },
        },
        "garment": {"name": config.garment, **garment},
        "motion": {"name": config.motion, "composed_of": motion.name},
        "camera": {"kind": config.camera, "distance": distance, "fov_y_deg": config.fov_y_deg},
    }


def _simulated_garment(config, body, poses, transl, skin, fabric, uvs, uv_faces, body_verts, device, log):
    """The body and the garment simulated over it: the meshes to render, the garment's metadata and
    points of it [N, P, 3] the camera has to keep in view."""
    stage = time.perf_counter()
    garment, start = dress(body, config.garment, config.garment_spacing)
    log(f"garment: {config.garment}, {garment.verts.shape[0]} vertices in {time.perf_counter() - stage:.1f} s")
    solver = ClothSolverConfig(fps=config.fps, substeps=config.substeps)
    cloth = simulate(
        body, garment, start, poses, transl, solver, settle_seconds=config.settle_seconds, device=device, log=log
    ).cpu()
    (label,) = GARMENT_LABELS[config.garment]
    meshes = [
        SynthMesh("body", "body", body_verts, body.template.faces.cpu(), skin, uvs, uv_faces),
        SynthMesh("garment", label, cloth, garment.faces, fabric, garment.uvs, garment.uv_faces),
    ]
    info = {
        "vertices": int(garment.verts.shape[0]),
        "attachment": garment.attachment,
        "fabric": config.fabric,
        "solver": dataclasses.asdict(solver),
    }
    return meshes, info, cloth[:, ::4]


# The ground-truth meshes of painted clothes: the body's faces under each garment, per frame.
_PAINTED_MESHES = {"tshirt": "upper_garment", "trousers": "lower_garment"}


def _painted_garment(config, body, appearance, skin, fabric, uvs, uv_faces, body_verts, log):
    """The body with the clothes painted on (labelled per texel), and the body's faces under each
    garment as that garment's ground-truth mesh (not rendered): the meshes, the garment's metadata and
    no extra points for the camera (the clothes are the body's surface)."""
    stage = time.perf_counter()
    outfit = paint_outfit(body, appearance, skin, fabric, DEFAULT_LABEL_MAP, config.seed)
    faces = body.template.faces.cpu()
    meshes = [SynthMesh("body", "body", body_verts, faces, outfit.texture, uvs, uv_faces, label_texture=outfit.labels)]
    counts = {}
    for name, label in _PAINTED_MESHES.items():
        under = torch.as_tensor(faces.numpy()[outfit.faces_under(faces.numpy(), DEFAULT_LABEL_MAP[label])])
        used, local = torch.unique(under, return_inverse=True)
        meshes.append(SynthMesh(name, label, body_verts[:, used], local.reshape(-1, 3), render=False))
        counts[name] = int(under.shape[0])
    log(f"garment: {config.garment}, painted onto the body in {time.perf_counter() - stage:.1f} s")
    info = {
        "fabric": config.fabric,
        "painted": "onto the body's texture (labels per texel); no garment mesh, no simulation",
        "ground_truth_meshes": {
            name: f"the body's {counts[name]} faces with two or more corners under the {name} ({label})"
            for name, label in _PAINTED_MESHES.items()
        },
    }
    return meshes, info, body_verts[:, :0]


def _generate(path: Path, config: DefaultSubjectConfig, device: torch.device, overwrite: bool, log: Log) -> Path:
    clock = time.perf_counter()
    body = load_body_model("anny", phenotype=dict(config.phenotype))
    appearance = anny_appearance(body)
    motion = named_motion(config.motion, body, config.fps, (config.frames - 1) / config.fps)
    poses, transl = motion.poses[: config.frames], motion.transl[: config.frames]
    body_verts = body.forward(poses, transl=transl)[1].detach().cpu()
    log(f"body and motion: {time.perf_counter() - clock:.1f} s")

    stage = time.perf_counter()
    skin = skin_texture(body, appearance, config.texture_size, config.skin_tone, config.seed)
    fabric = fabric_texture(config.fabric, config.texture_size // 2, config.seed)
    log(f"textures: {time.perf_counter() - stage:.1f} s")

    uvs, uv_faces = torch.as_tensor(appearance.uvs), torch.as_tensor(appearance.uv_faces)
    if config.garment in SIMULATED_GARMENTS:
        meshes, garment, garment_points = _simulated_garment(
            config, body, poses, transl, skin, fabric, uvs, uv_faces, body_verts, device, log
        )
    else:
        meshes, garment, garment_points = _painted_garment(
            config, body, appearance, skin, fabric, uvs, uv_faces, body_verts, log
        )

    sample = torch.cat([body_verts[:, :: max(1, body_verts.shape[1] // 2000)], garment_points], 1).double()
    targets = _centres(sample)
    Ks, viewmats, distance = _cameras(config, sample, targets)
    noisy_pose, noisy_transl = _noisy(body, poses, transl, config)
    stored = {"pose": noisy_pose, "transl": noisy_transl, "pose_gt": poses, "transl_gt": transl}
    shading = Shading(
        light=config.light,
        ambient=config.ambient,
        supersample=config.supersample,
        shadow_samples=config.shadow_samples,
        light_radius_deg=config.light_radius_deg,
        seed=config.seed,
    )
    synth = SynthConfig(
        width=config.width,
        height=config.height,
        fps=config.fps,
        shading=shading,
        test_fraction=config.test_fraction,
        novel_views=config.novel_views,
    )
    shape = {"phenotype": torch.tensor([value for _, value in config.phenotype], dtype=torch.float64)}
    stage = time.perf_counter()

    def progress(done: int, total: int) -> None:
        if done == total or done % max(1, total // 5) == 0:
            log(f"render: {done}/{total} frames, {time.perf_counter() - stage:.1f} s")

    out = synthesize_subject(
        path,
        meshes,
        synth,
        poses=stored,
        body=Body("anny", shape),
        cameras=(Ks, viewmats),
        targets=targets,
        metadata=_metadata(config, body, garment, motion, distance),
        overwrite=overwrite,
        device=device,
        progress=progress,
    )
    log(f"default subject: {out} in {time.perf_counter() - clock:.1f} s")
    return out


__all__ = [
    "CAMERAS",
    "GARMENT_LABELS",
    "GENERATOR_VERSION",
    "SIMULATED_GARMENTS",
    "SUBJECT_PRESETS",
    "DefaultSubjectConfig",
    "default_subject_path",
    "make_default_subject",
    "subject_preset",
]

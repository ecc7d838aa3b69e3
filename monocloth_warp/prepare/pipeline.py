"""``prepare_subject``: a person's video (or frames folder) → a monocloth subject, stage by stage.

Each stage can be replaced by the user's own files (``masks_dir``, ``cameras_file``, ``poses_file``,
``labels_dir``, ``landmarks_file``; ``geometry_priors=False`` leaves the normal and depth priors out);
MediaPipe is needed only while some stage still uses its detections (masks, or landmarks for the body
fit and the skin samples).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from monocloth_warp.data import geometry_priors as geometry

from . import camera, cloth
from . import masks as mask_stage
from .bodyfit import BodyFitConfig, fit_body, load_poses
from .decode import decode
from .detect import SECOND_PERSON_SAMPLES, Landmarks, detect, import_mediapipe, second_person
from .write import SIDE_FOLDER, load_labels, sheet_row, split_frames, write_prepared


@dataclass(frozen=True)
class PrepareOptions:
    """Options of :func:`prepare_subject` (the CLI's flags, ``monocloth prepare --help``)."""

    stride: int = 1
    max_frames: int | None = None
    size: int | None = 540
    fps: float | None = None
    fov_deg: float | None = None
    focal_px: float | None = None
    camera_motion: str = "static"
    mask_smoothing: float = 0.15
    garment: str = "separates"
    test_fraction: float = 0.2
    masks_dir: Path | None = None
    landmarks_file: Path | None = None
    cameras_file: Path | None = None
    poses_file: Path | None = None
    labels_dir: Path | None = None
    geometry_priors: bool = True
    body_fit: BodyFitConfig = field(default_factory=BodyFitConfig)
    overwrite: bool = False


def prepare_subject(
    source: str | Path, out: str | Path, options: PrepareOptions | None = None, log: Callable[[str], None] | None = None
) -> Path:
    """Prepare ``source`` (a video file or a folder of images) as a subject at ``out``; returns its path.

    Writes ``out/prepare/landmarks.npz`` (the MediaPipe landmarks, :class:`~.detect.Landmarks`) and
    ``out/prepare/contact_sheet.png`` beside the subject's own files; ``subject.json``'s metadata
    records where every stage's result came from and the seconds each took.
    """
    opt = options or PrepareOptions()
    say = log or (lambda _msg: None)
    out = Path(out)
    if out.exists() and not opt.overwrite:
        raise FileExistsError(f"{out}: already exists (pass --overwrite to replace it)")
    stages: dict[str, str] = {}
    seconds: dict[str, float] = {}
    clock = time.perf_counter()

    def done(stage: str, how: str) -> None:
        nonlocal clock
        now = time.perf_counter()
        stages[stage], seconds[stage] = how, round(now - clock, 2)
        say(f"{stage}: {how} ({now - clock:.1f} s)")
        clock = now

    # The body fit and the skin samples need landmarks, the masks MediaPipe's segmentation.
    needs_landmarks = opt.landmarks_file is None and (opt.poses_file is None or opt.labels_dir is None)
    need_detection = opt.masks_dir is None or needs_landmarks
    if need_detection:
        import_mediapipe()  # before decoding: a missing extra is reported at once
    frames = decode(source, stride=opt.stride, max_frames=opt.max_frames, size=opt.size, fps=opt.fps)
    names, images = frames.names, frames.images
    n, (w, h) = len(names), frames.size
    done("decode", f"{n} frames of {w}×{h} at {frames.fps:g} fps")

    landmarks = None
    if need_detection:
        probs, landmarks = detect(images)
        done("detect", f"MediaPipe Pose: the person in {int(landmarks.found.sum())} of {n} frames")
    if opt.landmarks_file is not None:
        landmarks = Landmarks.load(opt.landmarks_file, n)
        done("landmarks", "user file")
    if opt.masks_dir is not None:
        masks = mask_stage.load_masks(opt.masks_dir, names, (w, h))
        done("masks", "user files")
    else:
        missing = [name for name, f in zip(names, landmarks.found, strict=True) if not f]
        if missing:
            raise mask_stage.no_person(missing, n)
        masks = mask_stage.refine_masks(probs, names, opt.mask_smoothing)
        others = second_person(images, masks, names)
        if others:
            raise mask_stage.several_people(others, min(n, SECOND_PERSON_SAMPLES))
        done("masks", "MediaPipe segmentation, refined")

    if opt.cameras_file is not None:
        cams = camera.load_cameras(opt.cameras_file, n, w, h)
    else:
        focal, where = camera.focal_length(w, h, source_size=frames.source_size, fov_deg=opt.fov_deg,
                                           focal_px=opt.focal_px, focal_35mm=frames.focal_35mm)  # fmt: skip
        cams = camera.make_cameras(n, w, h, focal, where, motion=opt.camera_motion, images=images, masks=masks,
                                   names=names)  # fmt: skip
    done("camera", f"{cams.focal_source}, f = {cams.K[0, 0, 0]:.1f} px, {opt.camera_motion}")

    from monocloth_warp.body import load_body_model
    from monocloth_warp.body.anny_model import PHENOTYPES

    body = load_body_model("anny", upsample_vertices=0)
    if opt.poses_file is not None:
        pose, transl, phenotype = load_poses(opt.poses_file, n, body.num_joints)
        phenotype = body.default_shape.double().numpy() if phenotype is None else phenotype
        losses: dict[str, float] = {}
        done("body", "user file")
    else:
        fit = fit_body(body, landmarks, masks, cams.K, cams.viewmats, opt.body_fit, log=say)
        pose, transl, phenotype, losses = fit.pose, fit.transl, fit.phenotype, fit.losses
        done("body", "fitted to landmarks and silhouettes")

    shape = torch.as_tensor(phenotype, dtype=torch.float32)[None]
    body_verts = _posed_body(body, pose, transl, shape)
    body_px, body_far = _project(body_verts, cams)
    regions = cloth.vertex_regions(
        body.template.skin_indices.numpy(), body.template.skin_weights.numpy(), body.joint_names
    )
    if opt.labels_dir is not None:
        from monocloth_warp.data.subject import DEFAULT_LABEL_MAP

        labels = load_labels(opt.labels_dir, names, (w, h), DEFAULT_LABEL_MAP)
        done("labels", "user file")
    else:
        model = cloth.fit_skin_model(cloth.skin_samples(images, masks, landmarks.points, landmarks.visibility))
        labels = np.stack(
            [cloth.label_frame(images[i], masks[i], body_px[i], regions, model, opt.garment) for i in range(n)]
        )
        done("labels", f"skin colour model + body regions ({opt.garment})")

    priors = None
    if opt.geometry_priors:
        from monocloth_warp.data.subject import DEFAULT_CLOTH_CLASSES, DEFAULT_LABEL_MAP

        cloth_values = [DEFAULT_LABEL_MAP[c] for c in DEFAULT_CLOTH_CLASSES]

        garments = (np.isin(labels[i], cloth_values) for i in range(n))
        cast = geometry.frame_priors(body.template.faces, body_verts, cams.K, cams.viewmats, masks, garments)
        # normals kept in float16 while the video is in memory (ample for a prior)
        priors = [(normal.astype(np.float16), depth) for normal, depth in cast]
        done("geometry", "normal and depth priors from the fitted body and the inflated silhouette")

    splits = split_frames(names, opt.test_fraction)
    picks = sorted({round(k * (n - 1) / 3) for k in range(4)})
    blank = np.zeros((n, 33, 2), np.float32), np.zeros((n, 33), np.float32)
    pts, vis = (landmarks.points, landmarks.visibility) if landmarks is not None else blank
    rows = [sheet_row(images[i], masks[i], pts[i], vis[i], body_px[i], labels[i], names[i]) for i in picks]
    sheet = np.concatenate([np.concatenate(r, axis=1) for r in rows], axis=0)
    metadata = {
        "generator": "monocloth_warp.prepare",
        "source": str(source),
        "stages": stages,
        "seconds": seconds,
        "camera": {
            "focal": cams.focal_source,
            "motion": opt.camera_motion if opt.cameras_file is None else "user file",
        },
        "body_fit_losses": losses,
        "phenotype_names": list(PHENOTYPES),
        "side_files": {
            "landmarks": f"{SIDE_FOLDER}/landmarks.npz",
            "contact_sheet": f"{SIDE_FOLDER}/contact_sheet.png",
        },
    }
    if opt.garment in ("dress", "skirt"):
        metadata["garment"] = {"name": opt.garment}
    side = landmarks.arrays() if landmarks is not None else {}
    path = write_prepared(out, images=images, masks=masks, labels=labels, names=names, fps=frames.fps, K=cams.K,
                          viewmats=cams.viewmats, phenotype=phenotype, pose=pose, transl=transl, side_arrays=side,
                          priors=priors, max_depth=body_far, sheet=sheet, splits=splits, metadata=metadata,
                          overwrite=opt.overwrite)  # fmt: skip
    done("write", str(path))
    return path


def _posed_body(body, pose: np.ndarray, transl: np.ndarray, shape: torch.Tensor) -> np.ndarray:
    """``[N, V, 3]`` world positions of the posed body's vertices in every frame."""
    with torch.no_grad():
        return np.concatenate([
            body(torch.as_tensor(pose[i : i + 16]), shape, torch.as_tensor(transl[i : i + 16]),
                 check_values=False).verts.numpy()
            for i in range(0, len(pose), 16)
        ])  # fmt: skip


def _project(verts: np.ndarray, cams) -> tuple[np.ndarray, float]:
    """``[N, V, 2]`` pixels of ``verts [N, V, 3]`` in every frame, and their largest camera z (metres)."""
    R, t = cams.viewmats[:, :3, :3], cams.viewmats[:, :3, 3]
    c = np.einsum("nij,nvj->nvi", R, verts) + t[:, None]
    uv = c[..., :2] / np.maximum(c[..., 2:], 1e-3)
    px = np.einsum("nij,nvj->nvi", cams.K[:, :2, :2], uv) + cams.K[:, None, :2, 2]
    return px.astype(np.float32), float(c[..., 2].max())

"""Stage 4, camera: intrinsics from the user, EXIF or a phone's default, and the camera's rotation.

**Focal length**, first that applies: ``--focal PX`` (pixels of the full-size source frames, scaled
to the working size), ``--fov DEG`` (vertical field of view), the EXIF FocalLengthIn35mmFilm of a
folder of JPEGs, else a phone's main camera, 26 mm equivalent. A 35 mm-equivalent focal length
``f35`` is defined on the diagonal of a 36 × 24 mm frame (43.27 mm), so
``f_px = f35 / 43.27 · sqrt(W² + H²)`` for a W × H image (26 mm: ~0.60 of the diagonal, a ~69°
vertical view in portrait 9:16). The principal point is the image centre.

**Extrinsics.** The world is y up (the subject format's), so a still camera at the origin that
looks along world −z is ``viewmat = diag(1, −1, −1, 1)`` (OpenCV: y down, z forward); the body
stands in front of it, at negative world z. A handheld camera that turns (``camera_motion=
"rotation"``): background corners outside the dilated person mask are tracked frame to frame
(OpenCV Shi–Tomasi + pyramidal Lucas–Kanade), a homography ``H`` is fitted with RANSAC, and for a
pure rotation ``H = K R K⁻¹``, so the rotation is the nearest rotation to ``K⁻¹ H K`` (roma's
special Procrustes); rotations compose along the video. Translation is not estimated (a camera that
walks around the person needs COLMAP and ``--cameras``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from monocloth_warp.errors import UserError

PHONE_FOCAL_35MM = 26.0
FULL_FRAME_DIAGONAL_MM = math.hypot(36.0, 24.0)
# World (y up, x right, z toward the viewer) → OpenCV camera at the origin looking along world −z.
WORLD_TO_CAMERA = np.diag([1.0, -1.0, -1.0, 1.0])
CAMERA_MOTIONS = ("static", "rotation")
_MIN_TRACKS = 12


@dataclass(frozen=True)
class Cameras:
    """``K [N, 3, 3]`` and ``viewmats [N, 4, 4]`` (world → camera), float64, and where the focal came from."""

    K: np.ndarray
    viewmats: np.ndarray
    focal_source: str


def focal_from_35mm(focal_35mm: float, width: int, height: int) -> float:
    """Focal length in pixels of a 35 mm-equivalent focal length (mm) for a W × H image."""
    return focal_35mm / FULL_FRAME_DIAGONAL_MM * math.hypot(width, height)


def focal_length(
    width: int,
    height: int,
    *,
    source_size: tuple[int, int] | None = None,
    fov_deg: float | None = None,
    focal_px: float | None = None,
    focal_35mm: float | None = None,
) -> tuple[float, str]:
    """``(focal in pixels at W × H, where it came from)`` by the rules of the module docstring.

    ``focal_px`` is in pixels of ``source_size`` (default: W × H); ``focal_35mm`` is the EXIF value.
    """
    if fov_deg is not None and focal_px is not None:
        raise UserError("--fov and --focal: give one of them")
    if focal_px is not None:
        if not focal_px > 0:
            raise UserError(f"--focal: expected a positive focal length in pixels, got {focal_px}")
        scale = width / (source_size or (width, height))[0]
        return focal_px * scale, f"--focal {focal_px:g} px"
    if fov_deg is not None:
        if not 0 < fov_deg < 180:
            raise UserError(f"--fov: expected a vertical field of view in (0, 180) degrees, got {fov_deg}")
        return 0.5 * height / math.tan(math.radians(fov_deg) / 2), f"--fov {fov_deg:g}°"
    if focal_35mm is not None:
        return focal_from_35mm(focal_35mm, width, height), f"EXIF {focal_35mm:g} mm (35 mm equivalent)"
    return focal_from_35mm(PHONE_FOCAL_35MM, width, height), f"phone default {PHONE_FOCAL_35MM:g} mm (35 mm equivalent)"


def intrinsics(focal: float, width: int, height: int) -> np.ndarray:
    """``[3, 3]`` pinhole intrinsics with the principal point at the image centre."""
    return np.array([[focal, 0.0, width / 2], [0.0, focal, height / 2], [0.0, 0.0, 1.0]])


def relative_rotations(images: np.ndarray, masks: np.ndarray, K: np.ndarray, names: list[str]) -> np.ndarray:
    """``[N, 3, 3]`` camera rotations of every frame relative to the first (``R_0 = I``), from
    background motion (module docstring). ``images [N, H, W, 3]`` uint8, ``masks [N, H, W]`` bool."""
    import roma
    import torch

    n, h, w = masks.shape
    grow = max(3, round(0.03 * max(h, w))) | 1
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (grow, grow))
    rotations = [np.eye(3)]
    K_inv = np.linalg.inv(K)
    previous = cv2.cvtColor(images[0], cv2.COLOR_RGB2GRAY)
    for t in range(1, n):
        current = cv2.cvtColor(images[t], cv2.COLOR_RGB2GRAY)
        background = ~cv2.dilate((masks[t - 1] | masks[t]).astype(np.uint8), kernel).astype(bool)
        corners = cv2.goodFeaturesToTrack(
            previous, 400, 0.01, max(4, min(h, w) // 60), mask=background.astype(np.uint8) * 255
        )
        if corners is None or len(corners) < _MIN_TRACKS:
            raise UserError(f"camera rotation: frame {names[t - 1]} has too little background texture to track "
                            "(need a textured background, or --camera-motion static, or --cameras FILE)")  # fmt: skip
        moved, status, _ = cv2.calcOpticalFlowPyrLK(previous, current, corners, None, winSize=(21, 21), maxLevel=3)
        ok = status.reshape(-1) == 1
        if ok.sum() < _MIN_TRACKS:
            raise UserError(f"camera rotation: lost the background between frames {names[t - 1]} and {names[t]}")
        H, _ = cv2.findHomography(corners[ok], moved[ok], cv2.RANSAC, 2.0)
        if H is None:
            raise UserError(f"camera rotation: no homography between frames {names[t - 1]} and {names[t]}")
        step = K_inv @ H @ K
        step = step / np.cbrt(np.linalg.det(step))
        step = roma.special_procrustes(torch.as_tensor(step)).numpy()
        rotations.append(step @ rotations[-1])
        previous = current
    return np.stack(rotations)


def make_cameras(
    n: int,
    width: int,
    height: int,
    focal: float,
    focal_source: str,
    *,
    motion: str = "static",
    images: np.ndarray | None = None,
    masks: np.ndarray | None = None,
    names: list[str] | None = None,
) -> Cameras:
    """The cameras of ``n`` frames: still (``motion="static"``) or turning (``"rotation"``, from the
    images and person masks)."""
    if motion not in CAMERA_MOTIONS:
        raise UserError(f"--camera-motion: expected one of {CAMERA_MOTIONS}, got {motion!r}")
    K = intrinsics(focal, width, height)
    viewmats = np.repeat(WORLD_TO_CAMERA[None], n, axis=0)
    if motion == "rotation" and n > 1:
        rotations = relative_rotations(images, masks, K, names or [f"{i:06d}" for i in range(n)])
        viewmats = viewmats.copy()
        viewmats[:, :3, :3] = rotations @ WORLD_TO_CAMERA[:3, :3]
    return Cameras(np.repeat(K[None], n, axis=0), viewmats, focal_source)


def load_cameras(path: str | Path, n: int, width: int, height: int) -> Cameras:
    """Cameras the user supplies: an ``.npz`` with ``K [N, 3, 3]`` (or ``[3, 3]``) and ``viewmats
    [N, 4, 4]`` (world → camera, OpenCV; default: the still camera), at the working size."""
    from monocloth_warp.data.errors import Problems
    from monocloth_warp.data.validate import check_cameras

    try:
        data = np.load(path)
    except (OSError, ValueError) as err:
        raise UserError(f"--cameras {path}: cannot read the .npz file ({err})") from err
    if "K" not in data:
        raise UserError(f"--cameras {path}: expected an array K [N, 3, 3] (and viewmats [N, 4, 4])")
    K = np.asarray(data["K"], np.float64)
    K = np.repeat(K[None], n, axis=0) if K.shape == (3, 3) else K
    viewmats = (
        np.asarray(data["viewmats"], np.float64) if "viewmats" in data else np.repeat(WORLD_TO_CAMERA[None], n, 0)
    )
    if K.shape != (n, 3, 3) or viewmats.shape != (n, 4, 4):
        raise UserError(f"--cameras {path}: expected K [{n}, 3, 3] and viewmats [{n}, 4, 4] for {n} frames, "
                        f"got K {list(K.shape)} and viewmats {list(viewmats.shape)}")  # fmt: skip
    problems = Problems(Path(path).parent)
    check_cameras(K, viewmats, n, problems, Path(path))
    problems.raise_if_any()
    return Cameras(K, viewmats, f"--cameras {path}")

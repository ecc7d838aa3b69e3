"""COLMAP sparse models in text form (``cameras.txt``, ``images.txt``), as NeuMan ships them.

COLMAP's conventions match ours: images.txt holds world→camera rotations as unit quaternions
(w, x, y, z) and translations, with x right, y down, z forward, and pixel centres at +0.5.
Only undistorted pinhole models are accepted: a camera with non-zero distortion is reported, since
the subject format has no distortion terms (undistort the images with COLMAP first).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from .errors import Problems

# model → (number of parameters, index of the first distortion parameter)
_MODELS = {
    "SIMPLE_PINHOLE": (3, 3),
    "PINHOLE": (4, 4),
    "SIMPLE_RADIAL": (4, 3),
    "RADIAL": (5, 3),
    "OPENCV": (8, 4),
    "FULL_OPENCV": (12, 4),
}


@dataclass(frozen=True)
class ColmapCamera:
    width: int
    height: int
    K: np.ndarray  # [3, 3] float64


@dataclass(frozen=True)
class ColmapImage:
    name: str
    camera_id: int
    viewmat: np.ndarray  # [4, 4] float64 world→camera


def _lines(path: Path) -> list[str]:
    return [line.rstrip("\n") for line in path.read_text().splitlines() if not line.startswith("#")]


def read_cameras_txt(path: Path, problems: Problems) -> dict[int, ColmapCamera]:
    cameras: dict[int, ColmapCamera] = {}
    if not path.is_file():
        problems.add(path, "", "file is missing")
        return cameras
    for number, line in enumerate(_lines(path), 1):
        tokens = line.split()
        if not tokens:
            continue
        where = f"camera line {number}"
        if len(tokens) < 4 or tokens[1] not in _MODELS:
            problems.add(path, where, f"expected 'ID MODEL WIDTH HEIGHT PARAMS…' with MODEL one of {sorted(_MODELS)}")
            continue
        count, first_distortion = _MODELS[tokens[1]]
        try:
            cam_id, width, height = int(tokens[0]), int(tokens[2]), int(tokens[3])
            params = np.array([float(t) for t in tokens[4:]], np.float64)
        except ValueError:
            problems.add(path, where, "expected integer id/width/height and numeric parameters")
            continue
        if params.size != count or not np.isfinite(params).all():
            problems.add(path, where, f"{tokens[1]} takes {count} finite parameters, got {params.size}")
            continue
        if np.any(params[first_distortion:] != 0):
            problems.add(path, where, f"{tokens[1]} camera with non-zero distortion: undistort the images first")
            continue
        if first_distortion == 3:
            fx = fy = params[0]
            cx, cy = params[1], params[2]
        else:
            fx, fy, cx, cy = params[:4]
        cameras[cam_id] = ColmapCamera(width, height, np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], np.float64))
    return cameras


def read_images_txt(path: Path, problems: Problems) -> list[ColmapImage]:
    """Images in file order; each is a pose line followed by a (possibly empty) 2-D points line."""
    images: list[ColmapImage] = []
    if not path.is_file():
        problems.add(path, "", "file is missing")
        return images
    lines = _lines(path)
    i = 0
    while i < len(lines):
        tokens = lines[i].split()
        if not tokens:
            i += 1
            continue
        where = f"image line {i + 1}"
        try:
            qw, qx, qy, qz, tx, ty, tz = (float(t) for t in tokens[1:8])
            camera_id = int(tokens[8])
            name = " ".join(tokens[9:])
        except (ValueError, IndexError):
            problems.add(path, where, "expected 'IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME'")
            i += 2
            continue
        q = np.array([qx, qy, qz, qw])
        if not name or not np.isfinite(q).all() or abs(np.linalg.norm(q) - 1) > 1e-3:
            problems.add(path, where, "expected a unit quaternion and an image name")
            i += 2
            continue
        viewmat = np.eye(4)
        viewmat[:3, :3] = Rotation.from_quat(q).as_matrix()
        viewmat[:3, 3] = (tx, ty, tz)
        images.append(ColmapImage(name, camera_id, viewmat))
        i += 2
    return images

"""Pinhole cameras in the project's convention and camera paths for synthetic subjects.

OpenCV convention: x right, y down, z forward; ``viewmat`` is the 4×4 world→camera transform;
pixel centres at +0.5, so the principal point of a centred camera is (W/2, H/2). The world is
y-up. Every function returns float64 CPU tensors.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

Vec3 = Sequence[float] | torch.Tensor | np.ndarray


def intrinsics_from_fov(fov_y_deg: float, width: int, height: int) -> torch.Tensor:
    """[3, 3] K of a centred pinhole camera with vertical field of view ``fov_y_deg`` and square pixels."""
    if not 0 < fov_y_deg < 180:
        raise ValueError(f"fov_y_deg: expected a field of view in (0, 180) degrees, got {fov_y_deg}")
    return intrinsics_from_focal(0.5 * height / math.tan(math.radians(fov_y_deg) / 2), width, height)


def intrinsics_from_focal(focal_px: float, width: int, height: int) -> torch.Tensor:
    """[3, 3] K of a centred pinhole camera with focal length ``focal_px`` pixels and square pixels."""
    if not (isinstance(focal_px, (int, float)) and math.isfinite(focal_px) and focal_px > 0):
        raise ValueError(f"focal_px: expected a focal length > 0 pixels, got {focal_px}")
    if width <= 0 or height <= 0:
        raise ValueError(f"width, height: expected positive sizes, got {width}×{height}")
    f = float(focal_px)
    return torch.tensor([[f, 0.0, width / 2], [0.0, f, height / 2], [0.0, 0.0, 1.0]], dtype=torch.float64)


def look_at(eye: Vec3, target: Vec3, up: Vec3 = (0.0, 1.0, 0.0)) -> torch.Tensor:
    """[4, 4] world→camera viewmat of a camera at ``eye`` looking at ``target``, ``up`` toward image top."""
    eye, target, up = (torch.as_tensor(np.asarray(v, np.float64)) for v in (eye, target, up))
    forward = target - eye
    if forward.norm() < 1e-12:
        raise ValueError("look_at: eye and target coincide")
    z = forward / forward.norm()
    x = torch.linalg.cross(z, up)
    if x.norm() < 1e-9:
        raise ValueError("look_at: the viewing direction is parallel to up")
    x = x / x.norm()
    y = torch.linalg.cross(z, x)  # points down in the image
    viewmat = torch.eye(4, dtype=torch.float64)
    viewmat[:3, :3] = torch.stack([x, y, z])
    viewmat[:3, 3] = -viewmat[:3, :3] @ eye
    return viewmat


def camera_center(viewmat: torch.Tensor) -> torch.Tensor:
    """[..., 3] camera centres in world space of [..., 4, 4] world→camera viewmats."""
    rot, t = viewmat[..., :3, :3], viewmat[..., :3, 3]
    return -(rot.transpose(-1, -2) @ t[..., None])[..., 0]


@dataclass(frozen=True)
class CameraPath:
    """A camera path around a subject.

    ``kind``: ``"static"`` (a fixed camera aimed at the subject; make the subject turn),
    ``"orbit"`` (the camera circles the subject by ``sweep_deg`` over the sequence, following it)
    or ``"handheld"`` (a roughly static operator: the static camera plus smooth, seeded shake of
    ``shake`` metres in position and ``shake_deg`` degrees in aim, like a hand-held phone).
    Distances in metres, angles in degrees; azimuth 0 looks at the subject's front (+z side);
    ``height`` is the camera's world y.
    """

    kind: str = "static"
    distance: float = 3.0
    height: float = 1.0
    fov_y_deg: float = 40.0
    azimuth_deg: float = 0.0
    sweep_deg: float = 360.0
    shake: float = 0.02
    shake_deg: float = 0.6
    seed: int = 0

    def __post_init__(self) -> None:
        if self.kind not in ("static", "orbit", "handheld"):
            raise ValueError(f"CameraPath.kind: expected 'static', 'orbit' or 'handheld', got {self.kind!r}")
        if self.distance <= 0:
            raise ValueError(f"CameraPath.distance: expected > 0, got {self.distance}")


def _smooth_noise(n: int, dims: int, rng: np.random.Generator) -> np.ndarray:
    """[n, dims] smooth zero-mean noise in about [-1, 1]: a few random low-frequency sinusoids."""
    t = np.linspace(0.0, 1.0, n)[:, None]
    out = np.zeros((n, dims))
    for cycles in (0.7, 1.9, 4.3):
        phase = rng.uniform(0, 2 * np.pi, dims)
        out += np.sin(2 * np.pi * cycles * rng.uniform(0.8, 1.2, dims) * t + phase) / cycles
    return out / 1.5


def camera_path(path: CameraPath, targets: torch.Tensor, width: int, height: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Cameras of one path along a sequence.

    Args:
        targets: [N, 3] the point each frame's camera aims at (e.g. the subject's pelvis), world.
    Returns:
        Ks [N, 3, 3] and viewmats [N, 4, 4], float64.
    """
    targets = torch.as_tensor(targets, dtype=torch.float64)
    n = targets.shape[0]
    K = intrinsics_from_fov(path.fov_y_deg, width, height)
    sweep = path.sweep_deg if path.kind == "orbit" else 0.0
    azimuth = np.radians(path.azimuth_deg + sweep * np.arange(n) / max(n, 1))
    rng = np.random.default_rng(path.seed)
    shake = _smooth_noise(n, 6, rng) if path.kind == "handheld" else np.zeros((n, 6))
    viewmats = []
    for i in range(n):
        # A static or hand-held camera stays where it started; an orbiting one follows the subject.
        centre = targets[i if path.kind == "orbit" else 0].numpy()
        eye = centre + np.array([path.distance * np.sin(azimuth[i]), 0.0, path.distance * np.cos(azimuth[i])])
        eye[1] = path.height
        eye = eye + path.shake * shake[i, :3]
        aim = targets[i].numpy() + path.distance * np.tan(np.radians(path.shake_deg)) * shake[i, 3:]
        viewmats.append(look_at(eye, aim))
    return K.expand(n, 3, 3).clone(), torch.stack(viewmats)


def novel_view_cameras(
    target: Vec3,
    viewmat: torch.Tensor,
    count: int = 4,
    *,
    elevation_deg: Sequence[float] = (0.0, 20.0),
    distance: float | None = None,
) -> torch.Tensor:
    """[count, 4, 4] viewmats around ``target``, evenly spread in azimuth away from the given view.

    The first novel view is 360/count/2 degrees from the training camera's azimuth, so none repeats
    it; elevations alternate through ``elevation_deg``; ``distance`` defaults to the training
    camera's distance from the target.
    """
    if count < 1:
        raise ValueError(f"count: expected at least 1 novel view, got {count}")
    target = np.asarray(target, np.float64)
    centre = camera_center(viewmat).numpy()
    offset = centre - target
    radius = float(np.linalg.norm(offset)) if distance is None else float(distance)
    base = math.atan2(offset[0], offset[2])
    out = []
    for k in range(count):
        az = base + 2 * math.pi * (k + 0.5) / count
        el = math.radians(elevation_deg[k % len(elevation_deg)])
        eye = target + radius * np.array([math.cos(el) * math.sin(az), math.sin(el), math.cos(el) * math.cos(az)])
        out.append(look_at(eye, target))
    return torch.stack(out)

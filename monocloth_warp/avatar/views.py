"""Cameras for looking at an avatar: an orbit or a front view that frames the body, or cameras from a file.

Camera specs (what ``monocloth animate/render --camera`` take, :func:`parse_camera`):

* ``orbit`` / ``orbit:N`` — the camera circles the subject once, following it: over the frames of
  an animation, or in ``N`` evenly spaced views of one pose (azimuth 0 is the front, +z);
* ``front`` — a camera in front of the subject (world +z side), following it;
* a file ``cameras.npz`` — ``K`` ``[3, 3]`` or ``[C, 3, 3]`` and ``viewmats`` ``[4, 4]`` or
  ``[C, 4, 4]`` (world→camera, OpenCV, as in a subject's ``cameras.npz``), and optionally
  ``width`` and ``height`` (the image size ``K`` is for; without them the principal point is taken
  to be the image centre).

The orbit and front cameras are placed by :func:`frame_subject`: at the distance where the subject's
extent (its canonical Gaussians and the posed body's reach, :func:`~.animate.framing_points`) fills
the view with a margin, at the height of its centre plus a little elevation.
Cameras are float64 CPU tensors (:mod:`monocloth_warp.data.cameras`).
"""

from __future__ import annotations

import math
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from monocloth_warp.data.cameras import CameraPath, camera_path
from monocloth_warp.data.errors import Problems
from monocloth_warp.data.validate import check_cameras
from monocloth_warp.errors import UserError

CAMERA_SPECS = "orbit | orbit:N | front | FILE.npz"


@dataclass(frozen=True)
class CameraSpec:
    """``kind`` ``"orbit"``, ``"front"`` or ``"file"``; ``count`` the views of ``orbit:N``; ``path`` of a file."""

    kind: str
    count: int | None = None
    path: Path | None = None


def parse_camera(text: str) -> CameraSpec:
    """A camera spec (module docstring) → :class:`CameraSpec`; raises :class:`UserError` naming what was expected."""
    kind, sep, count = text.partition(":")
    if kind in ("orbit", "front"):
        if kind == "front" and sep:
            raise UserError(f"--camera: 'front' takes no count, got {text!r}")
        if not sep:
            return CameraSpec(kind)
        if not count.isdigit() or int(count) < 1:
            raise UserError(f"--camera: expected orbit:N with N a positive count of views, got {text!r}")
        return CameraSpec(kind, int(count))
    path = Path(text)
    if path.suffix != ".npz":
        raise UserError(f"--camera: expected {CAMERA_SPECS}, got {text!r}")
    if not path.is_file():
        raise FileNotFoundError(f"--camera: no such camera file: {path}")
    return CameraSpec("file", path=path)


@dataclass(frozen=True)
class Framing:
    """How orbit and front cameras frame the subject.

    Attributes:
        fov_y_deg: vertical field of view.
        margin: the subject's extent times this fills the view (> 1 leaves a border).
        elevation: the camera's height above the subject's centre, as a fraction of its height.
    """

    fov_y_deg: float = 30.0
    margin: float = 1.15
    elevation: float = 0.08


def frame_subject(points: torch.Tensor, width: int, height: int, framing: Framing = Framing()) -> tuple[float, float]:
    """``(distance, elevation)`` of cameras that frame a subject of this extent.

    Args:
        points: ``[N, 3]`` positions whose bounding box is the subject's extent (e.g. the avatar's
            canonical Gaussians), metres, world frame (y up).
    Returns:
        The camera distance from the subject's centre and the camera height above it (metres): the
        subject's height, or its widest horizontal extent, times ``framing.margin`` fills the view.
    """
    points = points.detach().double().cpu()
    size = points.amax(0) - points.amin(0)
    tan_v = math.tan(math.radians(framing.fov_y_deg) / 2)
    tan_h = tan_v * width / height
    horizontal = float(max(size[0], size[2]))  # the silhouette's width over a turn
    distance = framing.margin * max(float(size[1]) / (2 * tan_v), horizontal / (2 * tan_h)) + horizontal / 2
    return distance, framing.elevation * float(size[1])


def box_centre(points: torch.Tensor) -> torch.Tensor:
    """``[3]`` float64 CPU centre of the bounding box of ``points [N, 3]``."""
    points = points.detach().double().cpu()
    return (points.amin(0) + points.amax(0)) / 2


def path_cameras(
    kind: str, targets: torch.Tensor, distance: float, elevation: float, width: int, height: int, fov_y_deg: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """``Ks [T, 3, 3]``, ``viewmats [T, 4, 4]`` of an ``orbit`` (one full turn over the ``T`` targets)
    or ``front`` path that follows ``targets [T, 3]`` (world points to aim at)."""
    if kind not in ("orbit", "front"):
        raise ValueError(f"kind: expected 'orbit' or 'front', got {kind!r}")
    targets = targets.detach().double().cpu()
    eye_height = float(targets[:, 1].mean()) + elevation
    path = CameraPath(
        "orbit", distance=distance, height=eye_height, fov_y_deg=fov_y_deg, sweep_deg=360.0 if kind == "orbit" else 0.0
    )
    return camera_path(path, targets, width, height)


def load_cameras(path: str | Path, size: tuple[int, int] | None = None) -> tuple[torch.Tensor, torch.Tensor, int, int]:
    """Read a camera file (module docstring): ``(Ks [C, 3, 3], viewmats [C, 4, 4], width, height)``.

    ``size`` (width, height) renders at another size than the file's: the intrinsics are scaled to it.
    Raises :class:`UserError` naming the file and the array at fault.
    """
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
    except FileNotFoundError:
        raise FileNotFoundError(f"no such camera file: {path}") from None
    except (ValueError, OSError, EOFError, zipfile.BadZipFile) as err:
        raise UserError(f"{path}: not a readable .npz camera file ({err})") from None
    missing = [k for k in ("K", "viewmats") if k not in arrays]
    if missing:
        raise UserError(f"{path}: expected arrays K and viewmats (world→camera, OpenCV), missing {missing}")
    Ks, viewmats = np.asarray(arrays["K"], np.float64), np.asarray(arrays["viewmats"], np.float64)
    if Ks.ndim == 2:
        Ks = Ks[None]
    if viewmats.ndim == 2:
        viewmats = viewmats[None]
    count = max(len(Ks), len(viewmats))
    if len(Ks) == 1:
        Ks = np.repeat(Ks, count, axis=0)
    problems = Problems(path.parent)
    if not check_cameras(Ks, viewmats, count, problems, path):
        raise UserError("; ".join(str(p) for p in problems.items))
    if ("width" in arrays) != ("height" in arrays):
        raise UserError(f"{path}: expected both width and height, or neither")
    if "width" in arrays:
        file_size = (int(arrays["width"]), int(arrays["height"]))
    else:
        file_size = (round(2 * Ks[0, 0, 2]), round(2 * Ks[0, 1, 2]))
    if min(file_size) < 1:
        raise UserError(f"{path}: expected a positive image size, got {file_size[0]}×{file_size[1]}")
    Ks = torch.from_numpy(Ks)
    width, height = file_size if size is None else size
    if (width, height) != file_size:
        scale = torch.tensor([width / file_size[0], height / file_size[1], 1.0], dtype=torch.float64)
        Ks = Ks * scale[:, None]
    return Ks, torch.from_numpy(viewmats), width, height


def spec_cameras(
    spec: CameraSpec,
    points: torch.Tensor,
    targets: torch.Tensor,
    size: tuple[int, int] | None,
    framing: Framing = Framing(),
    default_size: tuple[int, int] = (384, 384),
) -> tuple[torch.Tensor, torch.Tensor, int, int]:
    """The cameras of a spec: ``(Ks [C, 3, 3], viewmats [C, 4, 4], width, height)``, float64 CPU.

    Orbit and front cameras are one per target (``targets [C, 3]``, world points to aim at) and frame
    a subject whose extent is that of ``points [N, 3]`` (e.g. :func:`~.animate.framing_points`, or
    the canonical Gaussians); a file gives its own cameras (any ``C``).
    ``size`` (width, height) defaults to the file's, or ``default_size``.
    """
    if spec.kind == "file":
        return load_cameras(spec.path, size)
    width, height = default_size if size is None else size
    distance, elevation = frame_subject(points, width, height, framing)
    Ks, viewmats = path_cameras(spec.kind, targets, distance, elevation, width, height, framing.fov_y_deg)
    return Ks, viewmats, width, height


def parse_size(text: str) -> tuple[int, int]:
    """``"WxH"`` or ``"N"`` (square) → ``(width, height)``; raises :class:`UserError` otherwise."""
    parts = text.lower().split("x")
    if len(parts) in (1, 2) and all(p.isdigit() and 8 <= int(p) <= 8192 for p in parts):
        return (int(parts[0]), int(parts[-1]))
    raise UserError(f"--size: expected WxH or N, pixels in [8, 8192], got {text!r}")

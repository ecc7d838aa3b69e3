"""Between the browser's camera and the project's (both OpenCV: x right, y down, z forward).

viser gives a client's camera as its pose in the world, ``P_world = R p_camera + t`` with ``R`` as a
wxyz quaternion, a vertical field of view in radians and an aspect ratio; the rasteriser takes a
world→camera ``viewmat [4, 4]`` and intrinsics ``K [3, 3]``. numpy float64 throughout.
"""

from __future__ import annotations

import math

import numpy as np
import roma
import torch

from monocloth_warp.data.cameras import intrinsics_from_fov


def quat_to_matrix(wxyz: np.ndarray) -> np.ndarray:
    """The rotation ``[3, 3]`` of a quaternion (wxyz, normalised here)."""
    q = torch.as_tensor(np.asarray(wxyz, dtype=np.float64) / np.linalg.norm(wxyz))
    return roma.unitquat_to_rotmat(q.roll(-1)).numpy()  # roma's quaternions are xyzw


def matrix_to_quat(rot: np.ndarray) -> np.ndarray:
    """The unit quaternion (wxyz, w ≥ 0) of a rotation ``[3, 3]``."""
    q = roma.rotmat_to_unitquat(torch.as_tensor(np.asarray(rot, dtype=np.float64))).roll(1).numpy()
    return q if q[0] >= 0 else -q


def viewmat_of_pose(wxyz: np.ndarray, position: np.ndarray) -> np.ndarray:
    """World→camera ``viewmat [4, 4]`` of a camera at ``position [3]`` with orientation ``wxyz``
    (camera→world, as viser's camera and frustum handles hold it)."""
    rot = quat_to_matrix(wxyz)
    viewmat = np.eye(4)
    viewmat[:3, :3] = rot.T
    viewmat[:3, 3] = -rot.T @ np.asarray(position, dtype=np.float64)
    return viewmat


def pose_of_viewmat(viewmat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(wxyz, position)`` of the camera of a world→camera ``viewmat [4, 4]``; inverse of :func:`viewmat_of_pose`."""
    viewmat = np.asarray(viewmat, dtype=np.float64)
    rot = viewmat[:3, :3].T
    return matrix_to_quat(rot), -rot @ viewmat[:3, 3]


def intrinsics(fov: float, width: int, height: int) -> np.ndarray:
    """``K [3, 3]`` of a centred pinhole camera with vertical field of view ``fov`` (radians) and square pixels."""
    return intrinsics_from_fov(math.degrees(fov), width, height).numpy()


def vertical_fov(K: np.ndarray, height: int) -> float:
    """The vertical field of view (radians) of intrinsics ``K [3, 3]`` for images ``height`` pixels tall."""
    return 2.0 * math.atan(0.5 * height / float(K[1, 1]))

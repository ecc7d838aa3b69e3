"""Between the browser's camera and the project's (both OpenCV: x right, y down, z forward).

viser gives a client's camera as its pose in the world, ``P_world = R p_camera + t`` with ``R`` as a
wxyz quaternion, a vertical field of view in radians and an aspect ratio; the rasteriser takes a
world→camera ``viewmat [4, 4]`` and intrinsics ``K [3, 3]``. numpy float64 throughout.
"""

from __future__ import annotations

import math

import numpy as np


def quat_to_matrix(wxyz: np.ndarray) -> np.ndarray:
    """The rotation ``[3, 3]`` of a quaternion (wxyz, normalised here)."""
    w, x, y, z = np.asarray(wxyz, dtype=np.float64) / np.linalg.norm(wxyz)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quat(rot: np.ndarray) -> np.ndarray:
    """The unit quaternion (wxyz, w ≥ 0) of a rotation ``[3, 3]`` (Shepperd's method)."""
    m = np.asarray(rot, dtype=np.float64)
    trace = np.trace(m)
    if trace > 0:
        s = 2.0 * math.sqrt(trace + 1.0)
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    else:
        i = int(np.argmax(np.diag(m)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k])
        q = [0.0] * 4
        q[0] = (m[k, j] - m[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (m[j, i] + m[i, j]) / s
        q[1 + k] = (m[k, i] + m[i, k]) / s
    q = np.array(q)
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
    """``K [3, 3]`` of a pinhole camera with vertical field of view ``fov`` (radians), square pixels,
    the principal point at the image centre."""
    focal = 0.5 * height / math.tan(0.5 * fov)
    return np.array([[focal, 0.0, 0.5 * width], [0.0, focal, 0.5 * height], [0.0, 0.0, 1.0]])


def vertical_fov(K: np.ndarray, height: int) -> float:
    """The vertical field of view (radians) of intrinsics ``K [3, 3]`` for images ``height`` pixels tall."""
    return 2.0 * math.atan(0.5 * height / float(K[1, 1]))

"""Quick previews of simulated garments: a Warp ray caster that shades meshes and writes PNG strips.

Meant for looking at results (e.g. a few frames of a dress on a walking body), not for training
data: one ray per pixel against every mesh's BVH, Lambert shading with a head light and a key
light, two-sided for cloth. Cameras follow the project convention (OpenCV: x right, y down, z
forward; ``viewmat`` world → camera, intrinsics ``K``, pixel centres at +0.5).
"""

from collections.abc import Sequence

import numpy as np
import torch
import warp as wp

from monocloth_warp.kernels.bridge import warp_device

# A mesh to draw: vertices [V, 3], faces [F, 3], RGB colour in [0, 1].
Drawable = tuple[np.ndarray | torch.Tensor, np.ndarray | torch.Tensor, Sequence[float]]


@wp.kernel
def _cast(
    meshes: wp.array(dtype=wp.uint64),
    colours: wp.array(dtype=wp.vec3),
    cam_to_world: wp.mat33,
    eye: wp.vec3,
    k_inv: wp.mat33,
    light: wp.vec3,
    image: wp.array2d(dtype=wp.vec3),
):
    y, x = wp.tid()
    ray = wp.normalize(cam_to_world @ (k_inv @ wp.vec3(float(x) + 0.5, float(y) + 0.5, 1.0)))
    best = float(1.0e9)
    colour = wp.vec3(0.96, 0.96, 0.97) - wp.vec3(0.12, 0.12, 0.1) * (float(y) / float(image.shape[0]))
    for m in range(meshes.shape[0]):
        q = wp.mesh_query_ray(meshes[m], eye, ray, best)
        if q.result:
            best = q.t
            n = wp.normalize(q.normal)
            head = wp.abs(wp.dot(n, ray))
            key = wp.abs(wp.dot(n, light))
            colour = colours[m] * (0.25 + 0.45 * key + 0.35 * head)
    image[y, x] = colour


def look_at(eye: Sequence[float], target: Sequence[float], up: Sequence[float] = (0.0, 1.0, 0.0)) -> np.ndarray:
    """``[4, 4]`` world → camera matrix (OpenCV axes) of a camera at ``eye`` looking at ``target``."""
    eye, target, up = (np.asarray(v, dtype=np.float64) for v in (eye, target, up))
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    view = np.eye(4)
    view[:3, :3] = np.stack([x, y, z])
    view[:3, 3] = -view[:3, :3] @ eye
    return view


def intrinsics(width: int, height: int, fov_y_deg: float = 35.0) -> np.ndarray:
    """``[3, 3]`` pinhole intrinsics with square pixels and the principal point at the image centre."""
    f = 0.5 * height / np.tan(np.radians(fov_y_deg) / 2)
    return np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1]])


def _np(a) -> np.ndarray:
    return a.detach().cpu().numpy() if isinstance(a, torch.Tensor) else np.asarray(a)


def render(
    drawables: Sequence[Drawable], viewmat: np.ndarray, K: np.ndarray, width: int, height: int, device: str = "cpu"
) -> np.ndarray:
    """Ray-cast meshes into an ``[H, W, 3]`` uint8 RGB image.

    Args:
        drawables: ``(verts [V, 3], faces [F, 3], rgb)`` per mesh, metres.
        viewmat: ``[4, 4]`` world → camera (OpenCV axes).
        K: ``[3, 3]`` intrinsics.
        width, height: image size in pixels.
        device: Warp/torch device to cast on (``cpu`` or ``cuda``).
    """
    wp_device = warp_device(torch.device(device))
    rot = np.asarray(viewmat, dtype=np.float64)[:3, :3]
    eye = -rot.T @ np.asarray(viewmat, dtype=np.float64)[:3, 3]
    meshes = [
        wp.Mesh(
            wp.array(_np(v).astype(np.float32), dtype=wp.vec3, device=wp_device),
            wp.array(_np(f).astype(np.int32).reshape(-1), dtype=wp.int32, device=wp_device),
        )
        for v, f, _ in drawables
    ]
    light = rot.T @ np.array([-0.5, -0.7, 0.5])
    image = wp.zeros((height, width), dtype=wp.vec3, device=wp_device)
    wp.launch(
        _cast,
        dim=(height, width),
        inputs=[
            wp.array([m.id for m in meshes], dtype=wp.uint64, device=wp_device),
            wp.array(np.array([c for _, _, c in drawables], dtype=np.float32), dtype=wp.vec3, device=wp_device),
            wp.mat33(*rot.T.reshape(-1).tolist()),
            wp.vec3(*eye.tolist()),
            wp.mat33(*np.linalg.inv(K).reshape(-1).tolist()),
            wp.vec3(*(light / np.linalg.norm(light)).tolist()),
            image,
        ],
        device=wp_device,
    )
    return (np.clip(image.numpy(), 0, 1) * 255 + 0.5).astype(np.uint8)


def render_strip(
    frames: Sequence[Sequence[Drawable]],
    *,
    width: int = 320,
    height: int = 480,
    eye: Sequence[float] = (1.6, 1.3, 2.6),
    target: Sequence[float] = (0.0, 0.9, 0.0),
    follow: bool = True,
    device: str = "cpu",
) -> np.ndarray:
    """Render frames side by side into one ``[H, n·W, 3]`` uint8 image.

    Args:
        frames: per frame, the meshes to draw (e.g. body and garment).
        width, height: size of each panel.
        eye, target: camera placement relative to the subject (world frame at frame 0).
        follow: move the camera with the first mesh's centroid (keeps a walking body in view).
        device: where to cast rays.
    """
    panels = []
    K = intrinsics(width, height)
    for drawables in frames:
        shift = np.zeros(3)
        if follow:
            shift = _np(drawables[0][0]).mean(axis=0) * np.array([1.0, 0.0, 1.0])
        view = look_at(np.asarray(eye) + shift, np.asarray(target) + shift)
        panels.append(render(drawables, view, K, width, height, device))
    return np.concatenate(panels, axis=1)


__all__ = ["intrinsics", "look_at", "render", "render_strip"]

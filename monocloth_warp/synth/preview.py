"""Quick previews of simulated garments: meshes shaded by the studio's ray caster, tiled into strips.

Meant for looking at results (e.g. a few frames of a dress on a walking body), not for training
data. Each mesh gets one flat colour; the shading is the ray caster's
(:class:`~monocloth_warp.kernels.raycast.Shading`: Lambert under one light plus ambient, two-sided,
no shadows). Cameras follow the project convention (:mod:`monocloth_warp.data.cameras`).
"""

from collections.abc import Sequence

import numpy as np
import torch

from monocloth_warp.data.cameras import intrinsics_from_fov, look_at
from monocloth_warp.kernels.raycast import RayCaster, RenderMesh, Shading

# A mesh to draw: vertices [V, 3], faces [F, 3], sRGB colour in [0, 1].
Drawable = tuple[np.ndarray | torch.Tensor, np.ndarray | torch.Tensor, Sequence[float]]

_SHADING = Shading(shadow_samples=0, background=(0.9, 0.9, 0.91))
_FOV_Y_DEG = 35.0


def _tensor(a: np.ndarray | torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    return a.detach().to("cpu", dtype) if isinstance(a, torch.Tensor) else torch.as_tensor(np.asarray(a), dtype=dtype)


def render(
    drawables: Sequence[Drawable],
    viewmat: torch.Tensor | np.ndarray,
    K: torch.Tensor | np.ndarray,
    width: int,
    height: int,
    device: str = "cpu",
) -> np.ndarray:
    """Ray-cast meshes into an ``[H, W, 3]`` uint8 sRGB image.

    Args:
        drawables: ``(verts [V, 3], faces [F, 3], rgb)`` per mesh, metres.
        viewmat: ``[4, 4]`` world → camera (OpenCV axes).
        K: ``[3, 3]`` intrinsics.
        width, height: image size in pixels.
        device: where to cast rays (``cpu`` or ``cuda``).
    """
    verts = [_tensor(v, torch.float32) for v, _, _ in drawables]
    meshes = [
        RenderMesh(
            faces=_tensor(f, torch.int64),
            label=1,
            vertex_colors=torch.tensor(rgb, dtype=torch.float32).expand(v.shape[0], 3),
            num_verts=v.shape[0],
        )
        for v, (_, f, rgb) in zip(verts, drawables, strict=True)
    ]
    caster = RayCaster(meshes, device)
    caster.set_vertices([v.to(caster.device) for v in verts])
    out = caster.render(torch.as_tensor(K), torch.as_tensor(viewmat), width, height, _SHADING)
    return (out.rgb.cpu().numpy() * 255 + 0.5).astype(np.uint8)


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
        eye, target: camera placement relative to the subject (world frame at frame 0, y up).
        follow: move the camera with the first mesh's centroid (keeps a walking body in view).
        device: where to cast rays.
    """
    panels = []
    K = intrinsics_from_fov(_FOV_Y_DEG, width, height)
    for drawables in frames:
        shift = np.zeros(3)
        if follow:
            shift = _tensor(drawables[0][0], torch.float64).mean(0).numpy() * np.array([1.0, 0.0, 1.0])
        view = look_at(np.asarray(eye) + shift, np.asarray(target) + shift)
        panels.append(render(drawables, view, K, width, height, device))
    return np.concatenate(panels, axis=1)


__all__ = ["render", "render_strip"]

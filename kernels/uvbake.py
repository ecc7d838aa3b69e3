"""Baking 3D positions into texture space, so that detail can be painted by where it lies on a body.

:func:`uv_positions` rasterises a mesh's UV layout (a Warp kernel, one thread per triangle) and
returns, for every texel, the 3D point of the mesh that maps to it. Procedural functions of 3D
position (eyes on the head, nails on the fingertips; see :mod:`monocloth_warp.synth.textures`) then paint at texture
resolution, independent of how finely the mesh is tessellated.

UV convention: u to the right, v up; texel (row j, column i) has its centre at
u = (i + 0.5) / W, v = 1 − (j + 0.5) / H.
"""

import numpy as np
import torch
import warp as wp

from .bridge import launch_tensors


@wp.kernel(enable_backward=False)
def _bake(
    points: wp.array(dtype=wp.vec3),
    faces: wp.array2d(dtype=wp.int32),
    uvs: wp.array(dtype=wp.vec2),
    uv_faces: wp.array2d(dtype=wp.int32),
    out_pos: wp.array2d(dtype=wp.vec3),
    out_cover: wp.array2d(dtype=wp.int32),
):
    f = wp.tid()
    h = out_pos.shape[0]
    w = out_pos.shape[1]
    # Texel-space corners: x = u·W, y = (1 − v)·H.
    a = wp.vec2(uvs[uv_faces[f, 0]][0] * float(w), (1.0 - uvs[uv_faces[f, 0]][1]) * float(h))
    b = wp.vec2(uvs[uv_faces[f, 1]][0] * float(w), (1.0 - uvs[uv_faces[f, 1]][1]) * float(h))
    c = wp.vec2(uvs[uv_faces[f, 2]][0] * float(w), (1.0 - uvs[uv_faces[f, 2]][1]) * float(h))
    area = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
    if wp.abs(area) < 1.0e-12:
        return
    x0 = wp.max(int(wp.floor(wp.min(a[0], wp.min(b[0], c[0])))), 0)
    x1 = wp.min(int(wp.ceil(wp.max(a[0], wp.max(b[0], c[0])))), w - 1)
    y0 = wp.max(int(wp.floor(wp.min(a[1], wp.min(b[1], c[1])))), 0)
    y1 = wp.min(int(wp.ceil(wp.max(a[1], wp.max(b[1], c[1])))), h - 1)
    pa = points[faces[f, 0]]
    pb = points[faces[f, 1]]
    pc = points[faces[f, 2]]
    for y in range(y0, y1 + 1):
        for x in range(x0, x1 + 1):
            p = wp.vec2(float(x) + 0.5, float(y) + 0.5)
            wa = ((b[0] - p[0]) * (c[1] - p[1]) - (b[1] - p[1]) * (c[0] - p[0])) / area
            wb = ((c[0] - p[0]) * (a[1] - p[1]) - (c[1] - p[1]) * (a[0] - p[0])) / area
            wc = 1.0 - wa - wb
            if wa >= -1.0e-6 and wb >= -1.0e-6 and wc >= -1.0e-6:
                out_pos[y, x] = wa * pa + wb * pb + wc * pc
                out_cover[y, x] = 1


def uv_positions(
    verts: torch.Tensor, faces: torch.Tensor, uvs: torch.Tensor, uv_faces: torch.Tensor | None, size: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray]:
    """The 3D point behind every texel of a mesh's UV layout.

    Args:
        verts: [V, 3] positions (e.g. the canonical body), faces: [F, 3] int triangles.
        uvs: [T, 2] texture coordinates; uv_faces: [F, 3] indices into ``uvs`` (None: ``faces``).
        size: texture (width, height).
    Returns:
        positions [H, W, 3] float32 (zero where no triangle maps) and covered [H, W] bool, numpy.
    """
    verts = torch.as_tensor(verts, dtype=torch.float32).cpu().contiguous()
    faces = torch.as_tensor(faces, dtype=torch.int32).cpu().contiguous()
    uvs = torch.as_tensor(uvs, dtype=torch.float32).cpu().contiguous()
    uv_faces = faces if uv_faces is None else torch.as_tensor(uv_faces, dtype=torch.int32).cpu().contiguous()
    if faces.dim() != 2 or faces.shape[1] != 3 or uv_faces.shape != faces.shape:
        raise ValueError(
            f"faces, uv_faces: expected two [F, 3] arrays, got {list(faces.shape)}, {list(uv_faces.shape)}"
        )
    if uvs.dim() != 2 or uvs.shape[1] != 2:
        raise ValueError(f"uvs: expected [T, 2], got {list(uvs.shape)}")
    w, h = size
    pos = torch.zeros(h, w, 3)
    cover = torch.zeros(h, w, dtype=torch.int32)
    launch_tensors(_bake, faces.shape[0], [verts, faces, uvs, uv_faces, pos, cover], torch.device("cpu"))
    return pos.numpy(), cover.numpy().astype(bool)

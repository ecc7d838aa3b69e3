"""Geometry priors: per-frame normals (and depth on the skin) from a fitted body and the person mask.

The fit's normal and depth terms need a prior where a real video has none; the paper takes them from
a monocular estimator (Sapiens), whose weights this offline package cannot ship. What every subject
has gives two cues instead (``monocloth prepare`` writes them as a subject's channels; a fit builds
them for a subject without normals, ``data.geometry_priors``):

* **the fitted body**, ray cast from each frame's camera (:class:`~monocloth_warp.kernels.raycast.RayCaster`):
  its normals and depth are the surface wherever the person shows skin (or clothes that hug it);
* **the silhouette, inflated** (:func:`inflate`): a height field over the person mask whose
  horizontal and vertical cross-sections are round — exact for a cylinder seen side-on, so a skirt,
  a sleeve or a trouser leg gets normals that turn away from the camera towards its outline, which
  the body under a loose garment does not have.

Per pixel of the person (:func:`geometry_priors`): on skin hit by the body, the body's normal and depth;
on garment hit by the body, the normalised sum of the body's and the silhouette's normals (no depth:
a loose garment stands off the body by an unknown amount); where the body is not hit (a skirt's flare,
hair, mask beyond the fitted body), the silhouette's normal. Normals are in the camera frame (OpenCV:
x right, y down, z forward) facing the camera, zero off the person, as the subject format stores them.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spl
import torch

SOURCE = "fitted body + inflated silhouette"


def inflate(mask: np.ndarray) -> np.ndarray:
    """``[H, W]`` heights in pixels of a round inflation of ``mask`` (``[H, W]`` bool), zero outside.

    Solves ∇²h = −2 inside the mask with h = 0 on and outside its outline (5-point Laplacian, one
    sparse direct solve) and returns √h: for a strip of half-width R that is √(R² − x²), a half
    cylinder, and for a disc of radius R √2 · √(R² − r²), a dome. Pixels on the image border count as
    outside.
    """
    mask = np.asarray(mask)
    if mask.ndim != 2:
        raise ValueError(f"mask: expected [H, W], got shape {list(mask.shape)}")
    inside = mask.astype(bool).copy()
    inside[[0, -1], :] = False
    inside[:, [0, -1]] = False
    ys, xs = np.nonzero(inside)
    heights = np.zeros(inside.shape, np.float64)
    n = len(ys)
    if n == 0:
        return heights
    index = np.full(inside.shape, -1, np.int64)
    index[ys, xs] = np.arange(n)
    rows, cols, vals = [np.arange(n)], [np.arange(n)], [np.full(n, 4.0)]
    for dy, dx in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        j = index[ys + dy, xs + dx]
        ok = j >= 0
        rows.append(np.nonzero(ok)[0])
        cols.append(j[ok])
        vals.append(np.full(int(ok.sum()), -1.0))
    lap = sp.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n))
    h = spl.spsolve(lap, np.full(n, 2.0))
    heights[ys, xs] = np.sqrt(np.maximum(h, 0.0))
    return heights


def height_normals(heights: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """``[H, W, 3]`` float32 unit normals of a height field rising toward the camera, zero off ``mask``.

    A surface ``(u, v, −s(u, v))`` in camera coordinates (orthographic in pixel units) has the
    camera-facing normal ``(−∂s/∂u, −∂s/∂v, −1)``, normalised; derivatives by central differences.
    """
    gy, gx = np.gradient(np.asarray(heights, np.float64))
    normals = np.stack([-gx, -gy, -np.ones_like(gx)], -1)
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
    normals[~np.asarray(mask, bool)] = 0.0
    return normals.astype(np.float32)


def geometry_priors(
    mask: np.ndarray,
    cloth: np.ndarray,
    body_normals: np.ndarray,
    body_depth: np.ndarray,
    body_hit: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """``(normals [H, W, 3] float32, depth [H, W] float32)`` priors of one frame (module docstring).

    Args:
        mask: ``[H, W]`` bool person mask. cloth: ``[H, W]`` bool garment pixels (inside the mask).
        body_normals, body_depth, body_hit: the fitted body ray cast from the frame's camera —
            camera-frame normals facing the camera, camera z in metres, and where a ray hit it.
    Depth is 0 (unknown) except on skin hit by the body.
    """
    mask = np.asarray(mask, bool)
    cloth = np.asarray(cloth, bool) & mask
    hit = np.asarray(body_hit, bool) & mask
    silhouette = height_normals(inflate(mask), mask)
    both = body_normals + silhouette
    both /= np.maximum(np.linalg.norm(both, axis=-1, keepdims=True), 1e-6)
    normals = np.where((hit & cloth)[..., None], both, np.where((hit & ~cloth)[..., None], body_normals, silhouette))
    normals[~mask] = 0.0
    depth = np.where(hit & ~cloth, body_depth, 0.0)
    return normals.astype(np.float32), depth.astype(np.float32)


def frame_priors(faces: torch.Tensor, verts: Iterable[torch.Tensor], Ks, viewmats, masks, cloth):
    """Yield :func:`geometry_priors` ``(normals, depth)`` of each frame: the body mesh (``faces [F, 3]``,
    one ``[V, 3]`` world position set per frame) ray cast on the CPU from that frame's camera
    (``Ks [N, 3, 3]``, ``viewmats [N, 4, 4]``) against its person mask and garment pixels (``masks``,
    ``cloth``: one ``[H, W]`` bool array per frame)."""
    from monocloth_warp.kernels.raycast import RayCaster, RenderMesh

    caster = RayCaster([RenderMesh(faces=torch.as_tensor(faces).cpu(), label=1)])
    for i, (v, mask, garment) in enumerate(zip(verts, masks, cloth, strict=True)):
        mask = np.asarray(mask, bool)
        height, width = mask.shape
        caster.set_vertices([torch.as_tensor(v).detach().float().cpu()])
        out = caster.render(torch.as_tensor(Ks[i]).cpu(), torch.as_tensor(viewmats[i]).cpu(), width, height)
        yield geometry_priors(mask, garment, out.normals.numpy(), out.depth.numpy(), out.mask.numpy())

"""Dressing an Anny body for a synthetic video: a garment built around it and simulated along a
motion, and the textures of both.

The glue between :mod:`monocloth_warp.body` (the body and its poses), :mod:`monocloth_warp.cloth`
(garment templates and the XPBD solver) and the renderer's textures:

* :func:`dress` builds a garment around the body in :func:`~monocloth_warp.cloth.wearing.build_pose`
  (the canonical star with the arms raised, so that no hand hangs where a skirt's rings go) and gives
  it skinning weights from the torso and legs only; :func:`~monocloth_warp.cloth.wearing.simulate`
  (re-exported here) runs the cloth solver from there along the motion;
* :func:`skin_texture` and :func:`fabric_texture` paint the body (skin, face, hair, nails, eyes,
  all placed by 3D position) and the garment.

World frame: y up, the body facing +z, metres; poses in the body module's parameterisation.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from monocloth_warp.body import BodyModel
from monocloth_warp.cloth import Garment, make_garment
from monocloth_warp.cloth.wearing import build_pose, garment_body, simulate, torso_weights
from monocloth_warp.kernels.uvbake import uv_positions

from . import textures
from .anny_appearance import AnnyAppearance, fingertips, head_frame

FABRICS = ("floral", "stripes", "checks")


def dress(body: BodyModel, garment: str, spacing: float) -> tuple[Garment, torch.Tensor]:
    """A garment (a :data:`monocloth_warp.cloth.garments.GARMENTS` name) around ``body`` and the pose
    it was built in (:func:`~monocloth_warp.cloth.wearing.build_pose`), the start of :func:`simulate`.
    Edges about ``spacing`` m."""
    start = build_pose(body)
    described = garment_body(body, start)
    made = make_garment(garment, described, spacing=spacing)
    return dataclasses.replace(made, skin_weights=torso_weights(body, made.verts, described.verts)), start


def skin_texture(
    body: BodyModel, appearance: AnnyAppearance, height: int, tone: str = "medium", seed: int = 0
) -> np.ndarray:
    """``[height, 1.25·height, 3]`` float32 sRGB texture in ``appearance``'s layout: skin, a face,
    hair and nails painted by 3D position on the canonical template, and eyeballs with irises."""
    canonical = body.template.verts.cpu().numpy().astype(np.float64)
    faces = body.template.faces.cpu().numpy()
    size = appearance.texture_size(height)
    head = head_frame(canonical, appearance)
    tips, dirs, nails = fingertips(body, canonical)
    tex = textures.body_texture(
        canonical, faces, appearance.uvs, appearance.uv_faces, head=head, fingertips=tips, finger_dirs=dirs,
        nail_normals=nails, size=size, tone=tone, seed=seed,
    )  # fmt: skip
    # The eyeballs: white, then the face painter's iris, pupil and lid line, by position.
    eye = appearance.eye_faces
    positions, covered = uv_positions(canonical, faces[eye], appearance.uvs, appearance.uv_faces[eye], size)
    tex[covered] = (0.9, 0.88, 0.85)
    textures.paint_face(tex, positions, covered, head)
    return tex


def fabric_texture(fabric: str, height: int, seed: int = 0) -> np.ndarray:
    """``[height, 2·height, 3]`` float32 sRGB fabric (one of :data:`FABRICS`) for the garment templates,
    whose u runs around the garment (about 2 m at a dress's hem) and v along it (about 1 m)."""
    size = (2 * height, height)
    if fabric == "floral":
        return textures.floral_print(size, count=120, radius=height / 24, seed=seed)
    if fabric == "stripes":
        colors = ((0.62, 0.1, 0.14), (0.95, 0.92, 0.86), (0.12, 0.2, 0.42), (0.95, 0.92, 0.86))
        return textures.stripes(size, colors, period=height // 8, vertical=True, seed=seed)
    if fabric == "checks":
        return textures.checks(size, period=height // 6, seed=seed)
    raise ValueError(f"fabric: expected one of {FABRICS}, got {fabric!r}")


__all__ = ["FABRICS", "dress", "fabric_texture", "simulate", "skin_texture"]

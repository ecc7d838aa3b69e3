"""Stage 6, cloth masks: the person mask split into skin, garment, hair and shoes (the label maps).

No offline human parser exists, so the labels come from two cues:

* **a skin colour model**: a Gaussian in CIE Lab fitted to the pixels around the face and hand
  landmarks (inside the person mask, pooled over the video); a pixel is skin when its squared
  Mahalanobis distance is below :data:`SKIN_CHI2` (the 99 % point of χ² with 3 degrees of freedom);
* **the body prior**: each person pixel takes the region of the nearest projected vertex of the
  fitted body (:data:`REGIONS`, from the bone that moves the vertex most).

Then: skin → ``body``; else by region: head → ``hair``, hands → ``body``, feet → ``shoes``, legs and
hips → ``lower_garment`` (``full_garment`` for ``garment="dress"``), the rest → ``upper_garment`` (or
``full_garment``). Values follow :data:`monocloth_warp.data.subject.DEFAULT_LABEL_MAP`.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.spatial import cKDTree

from monocloth_warp.data.subject import DEFAULT_LABEL_MAP
from monocloth_warp.errors import UserError

SKIN_CHI2 = 11.34
HEAD, HAND, FOOT, LEG, TORSO = range(5)
REGIONS = ("head", "hand", "foot", "leg", "torso")
# Landmarks whose neighbourhoods are skin: the face (nose, eyes, mouth) and the hands.
SKIN_LANDMARKS = (0, 1, 2, 4, 5, 9, 10, 15, 16, 17, 18, 19, 20, 21, 22)
GARMENTS = ("separates", "dress", "skirt")


def bone_region(name: str) -> int:
    """The :data:`REGIONS` index of an Anny bone name."""
    if name.startswith(("neck", "head", "eye")):
        return HEAD
    if name.startswith(("wrist", "finger", "metacarpal")):
        return HAND
    if name.startswith(("foot", "toe")):
        return FOOT
    if name.startswith(("upperleg", "lowerleg", "pelvis", "root")):
        return LEG  # the hips too: a waistband or a skirt's top belongs to the lower garment
    return TORSO


def vertex_regions(skin_indices: np.ndarray, skin_weights: np.ndarray, joint_names) -> np.ndarray:
    """``[V]`` region of each vertex: that of its strongest bone."""
    strongest = skin_indices[np.arange(len(skin_indices)), skin_weights.argmax(1)]
    table = np.array([bone_region(n) for n in joint_names])
    return table[strongest]


def to_lab(image: np.ndarray) -> np.ndarray:
    """``[H, W, 3]`` uint8 RGB → float32 CIE Lab (L in [0, 100])."""
    return cv2.cvtColor(image.astype(np.float32) / 255.0, cv2.COLOR_RGB2LAB)


def fit_skin_model(samples: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(mean [3], inverse covariance [3, 3])`` of ``samples [P, 3]`` Lab colours (regularised)."""
    if len(samples) < 10:
        raise UserError(f"cloth masks: only {len(samples)} skin pixels near the face and hands; the colour model "
                        "needs the face or hands visible (or pass --labels DIR)")  # fmt: skip
    mean = samples.mean(0)
    cov = np.cov(samples.T) + np.diag([4.0, 1.0, 1.0])
    return mean, np.linalg.inv(cov)


def skin_samples(images: np.ndarray, masks: np.ndarray, points: np.ndarray, visibility: np.ndarray) -> np.ndarray:
    """``[P, 3]`` Lab colours of person pixels within a small disc around the visible skin landmarks."""
    n, h, w = masks.shape
    radius = max(2, round(0.012 * max(h, w)))
    out = []
    for i in range(n):
        disc = np.zeros((h, w), np.uint8)
        for k in SKIN_LANDMARKS:
            if visibility[i, k] > 0.5:
                cv2.circle(disc, (int(points[i, k, 0]), int(points[i, k, 1])), radius, 1, -1)
        take = disc.astype(bool) & masks[i]
        if take.any():
            out.append(to_lab(images[i])[take])
    return np.concatenate(out) if out else np.zeros((0, 3), np.float32)


def is_skin(lab: np.ndarray, model: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """``[...]`` bool: Lab colours ``[..., 3]`` within the skin model's χ² bound."""
    mean, inv = model
    d = lab - mean
    return np.einsum("...i,ij,...j->...", d, inv, d) < SKIN_CHI2


def label_frame(
    image: np.ndarray,
    mask: np.ndarray,
    vertex_px: np.ndarray,
    regions: np.ndarray,
    model: tuple[np.ndarray, np.ndarray],
    garment: str = "separates",
) -> np.ndarray:
    """``[H, W]`` uint8 labels of one frame (module docstring).

    Args:
        image: ``[H, W, 3]`` uint8. mask: ``[H, W]`` bool. vertex_px: ``[M, 2]`` projected body
            vertices (pixels). regions: ``[M]`` their regions. garment: one of :data:`GARMENTS`.
    """
    if garment not in GARMENTS:
        raise UserError(f"--garment: expected one of {GARMENTS}, got {garment!r}")
    m = DEFAULT_LABEL_MAP
    ys, xs = np.nonzero(mask)
    labels = np.zeros(mask.shape, np.uint8)
    if len(xs) == 0:
        return labels
    _, nearest = cKDTree(vertex_px).query(np.stack([xs + 0.5, ys + 0.5], 1))
    region = regions[nearest]
    skin = is_skin(to_lab(image)[ys, xs], model)
    upper, lower = ("full_garment", "full_garment") if garment == "dress" else ("upper_garment", "lower_garment")
    by_region = np.array([m["hair"], m["body"], m["shoes"], m[lower], m[upper]], np.uint8)
    labels[ys, xs] = np.where(skin, m["body"], by_region[region])
    return labels

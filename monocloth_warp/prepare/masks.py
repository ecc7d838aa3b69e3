"""Stage 2, person masks: a segmentation's probabilities → one clean person mask per frame.

Refinement, per frame: the probabilities are averaged with their neighbours in time (weights
``(s, 1 − 2s, s)``, ``s = smoothing``: at the default 0.15 a pixel seen in one frame only still
passes 0.5, so only flicker at the threshold is changed), thresholded, opened and closed with an
elliptic kernel of ~0.8 % of the image's long side (OpenCV morphology), reduced to its largest
connected component, and its small holes filled (below 1 % of the person's area: filling every
enclosed region would also close the gap between an arm on the hip and the body, which on the
synthetic subjects cost 0.5 points of IoU). A second component at least ``SECOND_PERSON_FRACTION`` of the
largest one's area is taken for a second person and refused: the fit models one.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from monocloth_warp.errors import UserError

# A second component this large (relative to the largest) is a second person, not a stray blob.
SECOND_PERSON_FRACTION = 0.25
# Enclosed background smaller than this fraction of the person is a hole in the segmentation.
HOLE_FRACTION = 0.01
# Below this fraction of the image, a mask is "no person".
MIN_PERSON_FRACTION = 0.002


class MaskError(UserError):
    """A frame without a person or with several; ``frames`` names them."""

    def __init__(self, message: str, frames: list[str]) -> None:
        super().__init__(message)
        self.frames = frames


def temporal_smooth(probs: np.ndarray, smoothing: float = 0.15) -> np.ndarray:
    """``[N, H, W]`` probabilities averaged over (previous, this, next) with weights ``(s, 1 − 2s, s)``
    (the ends reuse their own frame for the missing neighbour)."""
    if not 0 <= smoothing < 0.5:
        raise UserError(f"--mask-smoothing: expected a weight in [0, 0.5), got {smoothing}")
    probs = np.asarray(probs, np.float32)
    if smoothing == 0 or len(probs) < 2:
        return probs
    before = np.concatenate([probs[:1], probs[:-1]])
    after = np.concatenate([probs[1:], probs[-1:]])
    return smoothing * (before + after) + (1 - 2 * smoothing) * probs


def fill_holes(mask: np.ndarray, max_fraction: float = HOLE_FRACTION) -> np.ndarray:
    """``[H, W]`` bool mask with its small holes filled: background regions not connected to the
    border and smaller than ``max_fraction`` of the mask's area. Larger enclosed regions stay: the
    gap between an arm on the hip and the body is background."""
    count, labels, stats, _ = cv2.connectedComponentsWithStats((~mask).astype(np.uint8), connectivity=4)
    h, w = mask.shape
    out = mask.copy()
    for j in range(1, count):
        x, y, bw, bh, area = stats[j]
        inner = x > 0 and y > 0 and x + bw < w and y + bh < h
        if inner and area < max_fraction * mask.sum():
            out[labels == j] = True
    return out


def refine_mask(prob: np.ndarray, name: str = "", threshold: float = 0.5) -> np.ndarray:
    """One frame: ``[H, W]`` probabilities (or a 0/1 mask) → ``[H, W]`` bool person mask (module docstring).

    Raises:
        MaskError: no person (an empty mask) or several (a second large component), naming ``name``.
    """
    h, w = prob.shape
    binary = (np.asarray(prob) > threshold).astype(np.uint8)
    k = max(3, round(0.008 * max(h, w))) | 1
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
    binary = cv2.morphologyEx(binary, cv2.MORPH_OPEN, kernel)
    binary = cv2.morphologyEx(binary, cv2.MORPH_CLOSE, kernel)
    count, labels, stats, _ = cv2.connectedComponentsWithStats(binary, connectivity=8)
    areas = stats[1:, cv2.CC_STAT_AREA]
    if count < 2 or areas.max() < MIN_PERSON_FRACTION * h * w:
        raise MaskError(f"frame {name}: no person found", [name])
    order = np.argsort(areas)[::-1]
    if len(order) > 1 and areas[order[1]] >= SECOND_PERSON_FRACTION * areas[order[0]]:
        raise MaskError(f"frame {name}: several people (person-sized regions of {areas[order[0]]} and "
                        f"{areas[order[1]]} pixels); the fit models one person", [name])  # fmt: skip
    return fill_holes(labels == order[0] + 1)


def refine_masks(probs: np.ndarray, names: list[str], smoothing: float = 0.15) -> np.ndarray:
    """``[N, H, W]`` probabilities → ``[N, H, W]`` bool masks; errors name every failing frame."""
    smoothed = temporal_smooth(probs, smoothing)
    masks, empty, several = [], [], []
    for prob, name in zip(smoothed, names, strict=True):
        try:
            masks.append(refine_mask(prob, name))
        except MaskError as err:
            (empty if "no person" in str(err) else several).append(name)
    if empty:
        raise no_person(empty, len(names))
    if several:
        raise several_people(several, len(names))
    return np.stack(masks)


def no_person(frames: list[str], total: int) -> MaskError:
    return MaskError(f"no person found in {len(frames)} of {total} frames: {name_list(frames)} "
                     "(trim the video to the frames that show the person, or pass --masks DIR)", frames)  # fmt: skip


def several_people(frames: list[str], total: int) -> MaskError:
    return MaskError(f"several people in {len(frames)} of {total} frames: {name_list(frames)}; "
                     "the fit models one person (crop the video, or pass --masks DIR)", frames)  # fmt: skip


def load_masks(folder: str | Path, names: list[str], size: tuple[int, int]) -> np.ndarray:
    """Masks the user supplies: ``folder/<frame>.png`` (``>= 128`` is the person) for every frame name
    (or, when the names do not match, the folder's images in sorted order, one per frame), scaled to
    ``size = (W, H)`` with nearest-neighbour sampling. Returns ``[N, H, W]`` bool."""
    import imageio.v3 as iio

    from .decode import IMAGE_SUFFIXES

    folder = Path(folder)
    if not folder.is_dir():
        raise UserError(f"--masks {folder}: not a folder of mask images")
    by_name = [folder / f"{n}.png" for n in names]
    if not all(p.is_file() for p in by_name):
        files = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if len(files) != len(names):
            raise UserError(f"--masks {folder}: expected <frame>.png for frames {name_list(names)} or {len(names)} "
                            f"images in order, found {len(files)} images")  # fmt: skip
        by_name = files
    out = []
    for path in by_name:
        mask = np.asarray(iio.imread(path))
        if mask.ndim == 3:
            mask = mask[..., 0]
        mask = cv2.resize((mask >= 128).astype(np.uint8), size, interpolation=cv2.INTER_NEAREST).astype(bool)
        if not mask.any():
            raise UserError(f"--masks {path}: the mask is empty (expected the person as values >= 128)")
        out.append(mask)
    return np.stack(out)


def name_list(names: list[str], limit: int = 10) -> str:
    shown = ", ".join(names[:limit])
    return shown + (f", … ({len(names) - limit} more)" if len(names) > limit else "")

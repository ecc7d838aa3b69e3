"""Stages 8–9, split and write: train/test frames, the subject through
:class:`~monocloth_warp.data.monocloth_writer.SubjectWriter` (atomic), and a contact sheet of overlays."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from monocloth_warp.data.contact_sheet import colorize_labels
from monocloth_warp.data.files import depth_scale_for, write_npz, write_png
from monocloth_warp.data.geometry_priors import SOURCE as GEOMETRY_SOURCE
from monocloth_warp.data.monocloth_writer import SubjectWriter
from monocloth_warp.data.subject import Body
from monocloth_warp.errors import UserError

SIDE_FOLDER = "prepare"  # landmarks.npz and contact_sheet.png, inside the subject


def split_frames(names: list[str], test_fraction: float = 0.2) -> dict[str, list[str]]:
    """``{"train": …, "test": …}``: the last ``ceil(test_fraction · N)`` frames are the test split
    (held-out poses, as the synthetic subjects have them); at least one frame is kept for training."""
    if not 0 <= test_fraction < 1:
        raise UserError(f"--test-fraction: expected a fraction in [0, 1), got {test_fraction}")
    n_test = min(math.ceil(test_fraction * len(names)), len(names) - 1)
    return {"train": names[: len(names) - n_test], "test": names[len(names) - n_test :]}


def load_labels(
    folder: str | Path, names: list[str], size: tuple[int, int], label_map: Mapping[str, int]
) -> np.ndarray:
    """Label maps the user supplies: ``folder/<frame>.png`` (8-bit values of ``label_map``), scaled to
    ``size = (W, H)`` with nearest-neighbour sampling. Returns ``[N, H, W]`` uint8."""
    import imageio.v3 as iio

    folder = Path(folder)
    if not folder.is_dir():
        raise UserError(f"--labels {folder}: not a folder of label images")
    allowed = set(label_map.values())
    out = []
    for name in names:
        path = folder / f"{name}.png"
        if not path.is_file():
            raise UserError(f"--labels {folder}: no {path.name} for frame {name} (expected <frame>.png per frame)")
        labels = np.asarray(iio.imread(path))
        labels = labels[..., 0] if labels.ndim == 3 else labels
        bad = sorted(set(np.unique(labels).tolist()) - allowed)
        if bad:
            raise UserError(f"--labels {path}: values {bad[:10]} are not in the label map {dict(label_map)}")
        out.append(cv2.resize(labels.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST))
    return np.stack(out)


def overlay(image: np.ndarray, mask: np.ndarray, color: tuple[int, int, int], alpha: float = 0.45) -> np.ndarray:
    """``image`` with ``mask`` tinted in ``color`` (RGB)."""
    out = image.astype(np.float32)
    out[mask] = (1 - alpha) * out[mask] + alpha * np.array(color, np.float32)
    return out.clip(0, 255).astype(np.uint8)


def sheet_row(image, mask, points, visibility, body_px, labels, name: str) -> list[np.ndarray]:
    """One frame's tiles: RGB | mask | landmarks | posed body | labels."""
    h, w = mask.shape
    marks = image.copy()
    r = max(1, round(0.006 * max(h, w)))
    for (x, y), v in zip(points, visibility, strict=True):
        cv2.circle(marks, (int(x), int(y)), r, (0, 255, 0) if v > 0.5 else (255, 0, 0), -1)
    silhouette = np.zeros((h, w), bool)
    px = np.round(body_px - 0.5).astype(np.int64)
    keep = (px[:, 0] >= 0) & (px[:, 0] < w) & (px[:, 1] >= 0) & (px[:, 1] < h)
    silhouette[px[keep, 1], px[keep, 0]] = True
    silhouette = cv2.dilate(silhouette.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    tiles = [
        image,
        overlay(image, mask, (255, 60, 60)),
        marks,
        overlay(overlay(image, silhouette & ~mask, (255, 40, 40), 0.7), silhouette & mask, (40, 220, 255)),
        (0.5 * image + 0.5 * colorize_labels(labels)).astype(np.uint8),
    ]
    captions = (f"frame {name}", "mask", "landmarks", "body (red: outside mask)", "labels")
    return [_caption(t, c) for t, c in zip(tiles, captions, strict=True)]


def _caption(tile: np.ndarray, text: str) -> np.ndarray:
    tile = np.ascontiguousarray(tile).copy()
    scale = max(0.3, tile.shape[0] / 900)
    cv2.putText(
        tile, text, (4, int(14 * scale / 0.4)), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), 1, cv2.LINE_AA
    )
    return tile


def write_prepared(
    out: str | Path,
    *,
    images: np.ndarray,
    masks: np.ndarray,
    labels: np.ndarray,
    names: list[str],
    fps: float,
    K: np.ndarray,
    viewmats: np.ndarray,
    phenotype: np.ndarray,
    pose: np.ndarray,
    transl: np.ndarray,
    side_arrays: Mapping[str, np.ndarray],
    sheet: np.ndarray,
    priors: Sequence[tuple[np.ndarray, np.ndarray]] | None = None,
    max_depth: float = 0.0,
    splits: Mapping[str, list[str]],
    metadata: Mapping[str, Any],
    overwrite: bool = False,
) -> Path:
    """Write the subject (every frame with its labels; poses ``pose``/``transl``; the phenotype in
    ``body.shape``; with ``priors``, one ``(normals [H, W, 3], depth [H, W])`` per frame, the normal and
    depth channels, the depth PNGs' scale chosen for ``max_depth`` metres) and, inside it,
    ``prepare/landmarks.npz`` and ``prepare/contact_sheet.png``; all appear together when the writer
    moves the finished folder into place."""
    h, w = masks.shape[1:]
    body = Body("anny", {"phenotype": torch.as_tensor(phenotype, dtype=torch.float64)})
    sources = {"labels": "monocloth prepare: skin colour model + fitted body regions"}
    if metadata.get("stages", {}).get("labels") == "user file":
        sources = {"labels": "user file (--labels)"}
    channels = ("labels",)
    if priors is not None:
        channels = ("labels", "normals", "depths")
        sources |= dict.fromkeys(("normals", "depths"), f"monocloth prepare: {GEOMETRY_SOURCE}")
    scale = depth_scale_for(max(max_depth, 1.0))
    with SubjectWriter(out, width=w, height=h, fps=fps, body=body, channels=channels, channel_sources=sources,
                       depth_scale=scale, overwrite=overwrite) as writer:  # fmt: skip
        for i, name in enumerate(names):
            normals, depth = (None, None) if priors is None else priors[i]
            writer.add_frame(name, images[i], masks[i], K[i], viewmats[i], labels=labels[i],
                             normals=None if normals is None else normals.astype(np.float32), depth=depth)  # fmt: skip
        write_npz(writer.tmp / SIDE_FOLDER / "landmarks.npz", dict(side_arrays))
        write_png(writer.tmp / SIDE_FOLDER / "contact_sheet.png", sheet)
        return writer.finish(
            {"pose": np.asarray(pose, np.float32), "transl": np.asarray(transl, np.float32)}, splits, metadata
        )

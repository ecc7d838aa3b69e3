"""External per-frame priors: depth, normal and human-parsing maps from any estimator (e.g. Sapiens).

No depth, normal or parsing model runs here; their outputs are read from folders, one file per
frame named after the frame's image stem:

* depth: ``<stem>.npy`` (float [H, W]) or an 8/16-bit ``<stem>.png`` times ``depth_scale``; 0 = unknown.
  ``depth_kind`` says whether it is metric (metres) or relative (any affine scale, as monocular
  estimators give).
* normals: ``<stem>.npy`` (float [H, W, 3] in [-1, 1]) or an 8/16-bit RGB ``<stem>.png`` encoding
  ``(n + 1) / 2``; ``normal_convention`` names the estimator's camera axes ("opencv": x right, y down,
  z forward; "opengl": x right, y up, z backward; or three signs like "+--" applied to x, y, z) and
  they are converted to OpenCV. Vectors shorter than 0.5 count as unknown (zero).
* parsing: ``<stem>.png`` (8-bit grey) or ``<stem>.npy`` integer class maps, with a mapping from the
  estimator's classes to the subject's label map: a preset name (``"lip"``, ``"atr"``, ``"sapiens"``),
  a dict ``{source class id: label name}``, or a ``labels.json`` of that dict in the folder. A class
  the mapping does not name is reported as an unknown label.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from .errors import Problems
from .files import find_file, read_image, read_npy
from .subject import DEFAULT_LABEL_MAP

# Source class → monocloth class, for common human parsers. Faces, limbs, hands and feet are body.
_LIP = [
    "background", "hair", "hair", "body", "body", "upper_garment", "full_garment", "upper_garment",
    "shoes", "lower_garment", "full_garment", "upper_garment", "lower_garment", "body",
    "body", "body", "body", "body", "shoes", "shoes",
]  # fmt: skip
_ATR = [
    "background", "hair", "hair", "body", "upper_garment", "lower_garment", "lower_garment", "full_garment",
    "lower_garment", "shoes", "shoes", "body", "body", "body", "body", "body", "body", "upper_garment",
]  # fmt: skip
_SAPIENS = [
    "background", "upper_garment", "body", "hair", "body", "body", "body", "body", "shoes", "shoes", "body",
    "body", "lower_garment", "body", "body", "body", "body", "shoes", "shoes", "body", "body", "body",
    "upper_garment", "body", "body", "body", "body", "body",
]  # fmt: skip
PARSING_PRESETS: dict[str, dict[int, str]] = {
    # LIP / SCHP-LIP: background, hat, hair, glove, sunglasses, upper-clothes, dress, coat, socks, pants,
    # jumpsuits, scarf, skirt, face, left/right arm, left/right leg, left/right shoe.
    "lip": dict(enumerate(_LIP)),
    # ATR: background, hat, hair, sunglasses, upper-clothes, skirt, pants, dress, belt, left/right shoe,
    # face, left/right leg, left/right arm, bag, scarf.
    "atr": dict(enumerate(_ATR)),
    # Sapiens body-part segmentation (Goliath, 28 classes): "Apparel" counts as upper garment.
    "sapiens": dict(enumerate(_SAPIENS)),
}
_CONVENTIONS = {"opencv": "+++", "opengl": "+--"}


@dataclass(frozen=True)
class Priors:
    """Where to read external priors from; any folder left ``None`` is not read."""

    depth: Path | None = None
    depth_scale: float = 1e-3
    depth_kind: str = "metric"
    normals: Path | None = None
    normal_convention: str = "opencv"
    parsing: Path | None = None
    parsing_map: str | Mapping[int, str] | None = None

    @staticmethod
    def find(root: Path, **overrides) -> Priors:
        """The ``priors/{depth,normals,parsing}`` folders that exist under ``root``, with ``overrides``."""
        found = {k: root / "priors" / k for k in ("depth", "normals", "parsing") if (root / "priors" / k).is_dir()}
        found.update(overrides)
        return Priors(**found)


def _signs(convention: str) -> np.ndarray:
    spec = _CONVENTIONS.get(convention, convention)
    if len(spec) != 3 or any(c not in "+-" for c in spec):
        raise ValueError(
            f"normal_convention: expected 'opencv', 'opengl' or three signs like '+--', got {convention!r}"
        )
    return np.array([1.0 if c == "+" else -1.0 for c in spec], np.float32)


def _parsing_table(priors: Priors, label_map: Mapping[str, int], problems: Problems) -> np.ndarray | None:
    """A 256-entry lookup source class → label value, with -1 for classes the mapping does not name."""
    mapping = priors.parsing_map
    if mapping is None:
        spec = priors.parsing / "labels.json"
        if not spec.is_file():
            problems.add(priors.parsing, "parsing_map", "parsing maps given without a label mapping: pass "
                         "parsing_map= (a preset 'lip', 'atr', 'sapiens' or a dict) or write labels.json")  # fmt: skip
            return None
        try:
            mapping = {int(k): v for k, v in json.loads(spec.read_text()).items()}
        except (ValueError, AttributeError) as exc:
            problems.add(spec, "", f"expected a JSON object of class id → label name ({exc})")
            return None
    if isinstance(mapping, str):
        if mapping not in PARSING_PRESETS:
            raise ValueError(f"parsing_map: unknown preset {mapping!r}, expected one of {sorted(PARSING_PRESETS)}")
        mapping = PARSING_PRESETS[mapping]
    table = np.full(256, -1, np.int64)
    for source, name in mapping.items():
        if name not in label_map or not 0 <= int(source) < 256:
            problems.add(priors.parsing, "parsing_map", f"class {source} → {name!r}: expected an id in [0, 255] "
                         f"and a label of {sorted(label_map)}")  # fmt: skip
            return None
        table[int(source)] = label_map[name]
    return table


def read_priors(
    priors: Priors,
    stems: Sequence[str],
    size: tuple[int, int],
    problems: Problems,
    label_map: Mapping[str, int] = DEFAULT_LABEL_MAP,
) -> tuple[dict[str, torch.Tensor], dict[str, str]]:
    """Read the priors of every frame: returns ({"labels"|"normals"|"depths": [N, H, W(, 3)]}, their sources)."""
    w, h = size
    n = len(stems)
    out: dict[str, np.ndarray] = {}
    sources: dict[str, str] = {}
    if priors.depth is not None:
        if priors.depth_kind not in ("metric", "relative"):
            raise ValueError(f"depth_kind: expected 'metric' or 'relative', got {priors.depth_kind!r}")
        depths = np.zeros((n, h, w), np.float32)
        for i, stem in enumerate(stems):
            path = find_file(priors.depth, stem, (".npy", ".png"))
            if path is None:
                problems.add(priors.depth / f"{stem}.npy", "depth", "file is missing (looked for .npy and .png)")
                continue
            if path.suffix == ".npy":
                d = read_npy(path, problems, "depth", shape=(h, w))
            else:
                code = read_image(path, problems, "depth", channels=1, dtype=(np.uint8, np.uint16), size=size)
                d = None if code is None else code.astype(np.float32) * np.float32(priors.depth_scale)
            if d is not None:
                depths[i] = np.maximum(d, 0.0) if priors.depth_kind == "relative" else d
                if priors.depth_kind == "metric" and (d < 0).any():
                    problems.add(path, "depth", "negative values in a metric depth map")
        out["depths"] = depths
        sources["depths"] = f"{priors.depth_kind} depth prior from {priors.depth}"
    if priors.normals is not None:
        signs = _signs(priors.normal_convention)
        normals = np.zeros((n, h, w, 3), np.float32)
        for i, stem in enumerate(stems):
            path = find_file(priors.normals, stem, (".npy", ".png"))
            if path is None:
                problems.add(priors.normals / f"{stem}.npy", "normals", "file is missing (looked for .npy and .png)")
                continue
            if path.suffix == ".npy":
                v = read_npy(path, problems, "normals", shape=(h, w, 3))
            else:
                v = _read_normal_png(path, problems, size)
            if v is not None:
                v = v.astype(np.float32) * signs
                length = np.linalg.norm(v, axis=-1, keepdims=True)
                normals[i] = np.where(length >= 0.5, v / np.maximum(length, 1e-12), 0.0)
        out["normals"] = normals
        sources["normals"] = f"normal prior from {priors.normals} ({priors.normal_convention} axes)"
    if priors.parsing is not None:
        table = _parsing_table(priors, label_map, problems)
        labels = np.zeros((n, h, w), np.uint8)
        for i, stem in enumerate(stems if table is not None else ()):
            path = find_file(priors.parsing, stem, (".png", ".npy"))
            if path is None:
                problems.add(priors.parsing / f"{stem}.png", "parsing", "file is missing (looked for .png and .npy)")
                continue
            if path.suffix == ".npy":
                raw = read_npy(path, problems, "parsing", shape=(h, w))
                if raw is not None and (not np.issubdtype(raw.dtype, np.integer) or raw.min() < 0 or raw.max() > 255):
                    problems.add(path, "parsing", "expected integer class ids in [0, 255]")
                    raw = None
            else:
                raw = read_image(path, problems, "parsing", channels=1, size=size)
            if raw is None:
                continue
            mapped = table[raw.astype(np.int64)]
            if (mapped < 0).any():
                unknown = sorted(set(np.unique(raw[mapped < 0]).tolist()))
                problems.add(
                    path,
                    "parsing",
                    f"unknown labels {unknown} (the mapping names {np.flatnonzero(table >= 0).tolist()})",
                )
                continue
            labels[i] = mapped
        out["labels"] = labels
        sources["labels"] = f"parsing prior from {priors.parsing}"
    return {k: torch.from_numpy(v) for k, v in out.items()}, sources


def _read_normal_png(path: Path, problems: Problems, size: tuple[int, int]) -> np.ndarray | None:
    code = read_image(path, problems, "normals", channels=3, dtype=(np.uint8, np.uint16), size=size)
    if code is None:
        return None
    top = 65535.0 if code.dtype == np.uint16 else 255.0
    v = code.astype(np.float32) * np.float32(2.0 / top) - 1.0
    return np.where(code.any(-1, keepdims=True), v, 0.0)

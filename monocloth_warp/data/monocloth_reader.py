"""Reading subjects in the monocloth format (``docs/subject_format.md``), validating everything.

Every file is opened and checked — JSON fields, camera and pose arrays, each image's size, bit depth
and channels, label values, normal lengths, mesh topology — and every problem found is reported
together in one :class:`~monocloth_warp.data.errors.SubjectError`; nothing is returned half-read.
"""

from __future__ import annotations

import json
import os
import zipfile
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import torch
import trimesh

from .errors import Problems
from .files import decode_depth, decode_normals, read_image, read_npy
from .monocloth_writer import CHANNEL_DIRS, FORMAT_NAME, FORMAT_VERSION, OPTIONAL_CHANNELS, valid_name
from .subject import Body, MeshSequence, Subject, Views
from .validate import check_cameras, check_labels, check_poses, split_indices

_NORMAL_TOL = 1e-2
_READERS = min(4, os.cpu_count() or 1)


def read_npz(path: Path, problems: Problems, keys: Sequence[str] | None = None) -> dict[str, np.ndarray] | None:
    """All arrays of an ``.npz`` (numeric, no pickles); ``keys`` must be present."""
    if not path.is_file():
        problems.add(path, "", "file is missing")
        return None
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except (ValueError, OSError, EOFError, zipfile.BadZipFile) as exc:
        problems.add(path, "", f"not a readable .npz archive ({exc})")
        return None
    missing = [k for k in keys or () if k not in arrays]
    for k in missing:
        problems.add(path, k, "array is missing")
    return None if missing else arrays


def _field(doc: dict, key: str, types: type | tuple[type, ...], problems: Problems, file: Path) -> Any:
    if key not in doc:
        problems.add(file, key, "required field is missing")
        return None
    value = doc[key]
    allowed = types if isinstance(types, tuple) else (types,)
    if not isinstance(value, allowed) or (isinstance(value, bool) and bool not in allowed):
        names = " or ".join(t.__name__ for t in allowed)
        problems.add(file, key, f"expected {names}, got {type(value).__name__}")
        return None
    return value


def _read_views(
    folder: Path,
    names: Sequence[str],
    frame_index: np.ndarray,
    Ks: np.ndarray,
    viewmats: np.ndarray,
    channels: Sequence[str],
    size: tuple[int, int],
    allowed: np.ndarray,
    depth_scale: float,
    encoding: str,
    problems: Problems,
) -> Views | None:
    w, h = size
    m = len(names)
    images = np.zeros((m, h, w, 3), np.uint8)
    masks = np.zeros((m, h, w), bool)
    labels = np.zeros((m, h, w), np.uint8) if "labels" in channels else None
    normals = np.zeros((m, h, w, 3), np.float32) if "normals" in channels else None
    depths = np.zeros((m, h, w), np.float32) if "depths" in channels else None
    ext = ".png" if encoding == "png16" else ".npy"

    def read(i: int) -> Problems:
        # Each view reads into its own slots and problem list, so views decode in parallel threads
        # (OpenCV and NumPy release the GIL) and problems still come out in view order.
        name, found = names[i], Problems(problems.root)
        image = read_image(folder / "images" / f"{name}.png", found, "image", channels=3, size=size)
        if image is not None:
            images[i] = image
        mask = read_image(folder / "masks" / f"{name}.png", found, "mask", channels=1, size=size)
        if mask is not None:
            masks[i] = mask >= 128
        if labels is not None:
            path = folder / "labels" / f"{name}.png"
            lab = read_image(path, found, "labels", channels=1, size=size)
            if lab is not None and check_labels(lab, allowed, found, path, "labels"):
                labels[i] = lab
        if normals is not None:
            path = folder / CHANNEL_DIRS["normals"] / f"{name}{ext}"
            if encoding == "png16":
                code = read_image(path, found, "normals", channels=3, dtype=np.uint16, size=size)
                n = None
                if code is not None:
                    n, error = decode_normals(code, with_error=True)
                    if error > _NORMAL_TOL:
                        found.add(path, "normals", "encoded vectors are not unit length (is this a normal map?)")
                        n = None
            else:
                n = read_npy(path, found, "normals", shape=(h, w, 3))
            if n is not None:
                normals[i] = n
        if depths is not None:
            path = folder / CHANNEL_DIRS["depths"] / f"{name}{ext}"
            if encoding == "png16":
                code = read_image(path, found, "depth", channels=1, dtype=np.uint16, size=size)
                d = None if code is None else decode_depth(code, depth_scale)
            else:
                d = read_npy(path, found, "depth", shape=(h, w))
                if d is not None and (d < 0).any():
                    found.add(path, "depth", "negative depth values")
                    d = None
            if d is not None:
                depths[i] = d
        return found

    with ThreadPoolExecutor(max_workers=_READERS) as pool:
        for found in pool.map(read, range(m)):
            problems.items.extend(found.items)
    if problems:
        return None

    def t(a: np.ndarray | None) -> torch.Tensor | None:
        return None if a is None else torch.from_numpy(a)

    return Views(
        names=tuple(names),
        frame_index=torch.from_numpy(np.asarray(frame_index, dtype=np.int64)),
        images=torch.from_numpy(images),
        masks=torch.from_numpy(masks),
        Ks=torch.from_numpy(Ks.astype(np.float64)),
        viewmats=torch.from_numpy(viewmats.astype(np.float64)),
        labels=t(labels),
        normals=t(normals),
        depths=t(depths),
    )


def _read_meshes(
    root: Path, declared: dict, names: Sequence[str], label_map: dict, problems: Problems, file: Path
) -> dict[str, MeshSequence]:
    out: dict[str, MeshSequence] = {}
    for mesh_name, spec in declared.items():
        if not valid_name(mesh_name):
            problems.add(file, f"meshes.{mesh_name}", "expected a mesh name of letters, digits and -_.")
            continue
        label = spec.get("label") if isinstance(spec, dict) else None
        if label not in label_map:
            problems.add(file, f"meshes.{mesh_name}.label", f"expected a class of the label map, got {label!r}")
            continue
        verts, faces = [], None
        for name in names:
            path = root / "meshes" / mesh_name / f"{name}.ply"
            if not path.is_file():
                problems.add(path, "mesh", "file is missing")
                continue
            try:
                mesh = trimesh.load(path, file_type="ply", process=False, force="mesh")
            except Exception as exc:  # trimesh raises many types for a bad file
                problems.add(path, "mesh", f"not a readable PLY mesh ({type(exc).__name__}: {exc})")
                continue
            v, f = np.asarray(mesh.vertices, np.float32), np.asarray(mesh.faces, np.int64)
            if faces is None:
                faces = f
            elif not np.array_equal(f, faces) or v.shape != verts[0].shape:
                problems.add(path, "mesh", "topology differs from the first frame's (meshes keep their faces)")
                continue
            if not np.isfinite(v).all():
                problems.add(path, "mesh", "NaN or infinite vertex positions")
                continue
            verts.append(v)
        if len(verts) == len(names) and faces is not None:
            out[mesh_name] = MeshSequence(label, torch.from_numpy(np.stack(verts)), torch.from_numpy(faces))
    return out


def read_monocloth(root: str | Path) -> Subject:
    """Read and validate a subject folder in the monocloth format."""
    root = Path(root)
    problems = Problems(root)
    file = root / "subject.json"
    if not file.is_file():
        problems.add(file, "", "file is missing (not a monocloth subject?)")
        problems.raise_if_any()
    try:
        doc = json.loads(file.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        problems.add(file, "", f"not valid JSON ({exc})")
        problems.raise_if_any()
    if not isinstance(doc, dict):
        problems.add(file, "", "expected a JSON object")
        problems.raise_if_any()
    if doc.get("format") != FORMAT_NAME:
        problems.add(file, "format", f"expected {FORMAT_NAME!r}, got {doc.get('format')!r}")
    if doc.get("version") != FORMAT_VERSION:
        problems.add(file, "version", f"this reader knows version {FORMAT_VERSION}, got {doc.get('version')!r}")
    if doc.get("units", "metres") != "metres":
        problems.add(file, "units", f"expected 'metres', got {doc.get('units')!r}")
    fps = _field(doc, "fps", (int, float), problems, file)
    size_doc = _field(doc, "image_size", dict, problems, file)
    names = _field(doc, "frames", list, problems, file)
    splits_doc = _field(doc, "splits", dict, problems, file)
    body_doc = _field(doc, "body", dict, problems, file)
    poses_doc = _field(doc, "poses", dict, problems, file)
    labels_doc = _field(doc, "labels", dict, problems, file)
    channels = doc.get("channels", [])
    problems.raise_if_any()

    size = (size_doc.get("width"), size_doc.get("height"))
    if not all(isinstance(s, int) and s > 0 for s in size):
        problems.add(file, "image_size", f"expected positive integer width and height, got {size_doc}")
    if not names or not all(isinstance(n, str) and valid_name(n) for n in names) or len(set(names)) != len(names):
        problems.add(file, "frames", "expected a non-empty list of unique frame names (letters, digits, -_.)")
    for split, members in splits_doc.items():
        if not isinstance(members, list) or not all(isinstance(m, str) for m in members):
            problems.add(file, f"splits.{split}", "expected a list of frame names")
    shape_doc = body_doc.get("shape", {})
    try:
        shape = {str(k): torch.tensor(v, dtype=torch.float64) for k, v in dict(shape_doc).items()}
    except (TypeError, ValueError, RuntimeError):
        problems.add(file, "body.shape", "expected an object of parameter name → number or nested list of numbers")
    unknown_ch = [c for c in channels if c not in OPTIONAL_CHANNELS]
    if unknown_ch:
        problems.add(file, "channels", f"unknown channels {unknown_ch}, expected a subset of {list(OPTIONAL_CHANNELS)}")
    label_map = labels_doc.get("map", {})
    if not isinstance(label_map, dict) or not all(isinstance(v, int) and 0 <= v < 256 for v in label_map.values()):
        problems.add(file, "labels.map", "expected an object of class name → integer in [0, 255]")
        label_map = {}
    cloth = labels_doc.get("cloth", [])
    if not all(c in label_map for c in cloth):
        problems.add(file, "labels.cloth", f"classes {[c for c in cloth if c not in label_map]} are not in labels.map")
    pose_keys = poses_doc.get("keys", {})
    if not isinstance(pose_keys, dict) or not all(
        isinstance(s, list) and all(isinstance(d, int) and d >= 0 for d in s) for s in pose_keys.values()
    ):
        problems.add(file, "poses.keys", "expected an object of pose name → per-frame shape (list of integers)")
    depth_doc, normals_doc = doc.get("depth", {}), doc.get("normals", {})
    encoding = depth_doc.get("encoding", "png16")
    if encoding not in ("png16", "npy") or normals_doc.get("encoding", encoding) != encoding:
        problems.add(file, "depth.encoding", "expected 'png16' or 'npy', the same for depth and normals")
    if normals_doc.get("frame", "camera") != "camera":
        problems.add(file, "normals.frame", f"expected 'camera', got {normals_doc.get('frame')!r}")
    depth_scale = depth_doc.get("scale", 1e-4)
    if not isinstance(depth_scale, (int, float)) or depth_scale <= 0:
        problems.add(file, "depth.scale", f"expected a positive number of metres per unit, got {depth_scale!r}")
    problems.raise_if_any()

    n = len(names)
    cams = read_npz(root / "cameras.npz", problems, ("K", "viewmats"))
    if cams is not None:
        check_cameras(cams["K"], cams["viewmats"], n, problems, root / "cameras.npz")
    poses = read_npz(root / poses_doc.get("file", "poses.npz"), problems)
    if poses is not None:
        check_poses(poses, n, problems, root / poses_doc.get("file", "poses.npz"), shapes=pose_keys)
    splits = split_indices(splits_doc, names, problems, file)
    allowed = np.zeros(256, bool)
    allowed[list(label_map.values())] = True
    problems.raise_if_any()

    frames = _read_views(
        root, names, np.arange(n), cams["K"], cams["viewmats"], channels, size, allowed, depth_scale, encoding, problems
    )
    novel = None
    novel_doc = doc.get("novel_views")
    if novel_doc:
        novel = _read_novel(root, novel_doc, names, channels, size, allowed, depth_scale, encoding, problems, file)
    meshes = _read_meshes(root, doc.get("meshes", {}), names, label_map, problems, file)
    problems.raise_if_any()

    return Subject(
        name=str(doc.get("name", root.name)),
        source="monocloth",
        root=root,
        fps=float(fps),
        frames=frames,
        poses={k: torch.from_numpy(v) for k, v in poses.items()},
        body=Body(
            model=str(body_doc.get("model", "unknown")),
            shape=shape,
            gender=str(body_doc.get("gender") or "neutral"),
        ),
        splits={k: torch.from_numpy(v) for k, v in splits.items()},
        label_map=dict(label_map),
        cloth_classes=tuple(cloth),
        channel_sources={c: str(doc.get("channel_sources", {}).get(c, "ground truth")) for c in channels},
        novel_views=novel,
        meshes=meshes,
        metadata=dict(doc.get("metadata", {})),
    )


def _read_novel(root, novel_doc, names, channels, size, allowed, depth_scale, encoding, problems, file) -> Views | None:
    if not isinstance(novel_doc, list) or not all(
        isinstance(e, dict) and "name" in e and "frame" in e for e in novel_doc
    ):
        problems.add(file, "novel_views", "expected a list of {name, frame} objects")
        return None
    position = {name: i for i, name in enumerate(names)}
    view_names = [str(e["name"]) for e in novel_doc]
    if not all(valid_name(v) for v in view_names) or len(set(view_names)) != len(view_names):
        problems.add(file, "novel_views", "expected unique view names of letters, digits and -_.")
        return None
    unknown = [e["frame"] for e in novel_doc if e["frame"] not in position]
    if unknown:
        problems.add(file, "novel_views", f"views of unknown frames {unknown[:10]}")
        return None
    cam_file = root / "novel" / "cameras.npz"
    cams = read_npz(cam_file, problems, ("K", "viewmats", "frame_index"))
    if cams is None or not check_cameras(cams["K"], cams["viewmats"], len(view_names), problems, cam_file):
        return None
    want = np.array([position[e["frame"]] for e in novel_doc], dtype=np.int64)
    if cams["frame_index"].shape != want.shape or not np.array_equal(cams["frame_index"], want):
        problems.add(cam_file, "frame_index", "does not match the frames of subject.json's novel_views")
        return None
    return _read_views(
        root / "novel",
        view_names,
        want,
        cams["K"],
        cams["viewmats"],
        channels,
        size,
        allowed,
        depth_scale,
        encoding,
        problems,
    )

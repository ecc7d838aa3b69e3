"""Writing subjects in the monocloth format (``docs/subject_format.md``), frame by frame and atomically.

:class:`SubjectWriter` streams frames to a temporary folder beside the destination and moves the
finished subject into place in one ``os.replace`` when :meth:`SubjectWriter.finish` succeeds, so a
crashed or interrupted write never leaves something that looks like a subject (this is what makes
caching a generated subject safe). :func:`write_subject` writes an in-memory :class:`Subject`.
"""

from __future__ import annotations

import io
import os
import shutil
import tempfile
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import torch
import trimesh

from .errors import Problems
from .files import (
    atomic_write_bytes,
    depth_scale_for,
    encode_depth,
    encode_normals,
    write_json,
    write_npz,
    write_png,
)
from .subject import DEFAULT_CLOTH_CLASSES, DEFAULT_LABEL_MAP, Body, Subject
from .validate import check_cameras

# Views are encoded by worker threads (OpenCV releases the GIL) while the caller renders the next
# one; at most _MAX_PENDING views wait in memory.
_WRITERS = min(2, os.cpu_count() or 1)
_MAX_PENDING = 8
FORMAT_NAME = "monocloth-subject"
FORMAT_VERSION = 1
OPTIONAL_CHANNELS = ("labels", "normals", "depths")
# Folder of each per-view channel inside a subject (and inside novel/).
CHANNEL_DIRS = {"images": "images", "masks": "masks", "labels": "labels", "normals": "normals", "depths": "depth"}


def _np(a: Any, dtype: Any = None) -> np.ndarray:
    if isinstance(a, torch.Tensor):
        a = a.detach().cpu().numpy()
    return np.asarray(a, dtype=dtype)


def valid_name(name: str) -> bool:
    """A frame, view or mesh name: letters, digits and ``-_.``, usable as a file stem."""
    return bool(name) and name not in (".", "..") and all(c.isalnum() or c in "-_." for c in name)


class SubjectWriter:
    """Writes one subject frame by frame; use as a context manager and call :meth:`finish`.

    Args:
        path: destination folder; it must not exist unless ``overwrite``.
        width, height: image size of every view.
        fps: frame rate.
        body: body model id, gender and shape parameters.
        channels: which optional per-view channels every view carries (subset of
            ``("labels", "normals", "depths")``).
        label_map, cloth_classes: the label map of ``labels`` images.
        depth_scale: metres per unit of the 16-bit depth PNGs (default 0.1 mm: up to 6.5 m).
        encoding: ``"png16"`` (default) or ``"npy"`` (float32 arrays) for normals and depth.
        channel_sources: where each optional channel comes from (default ``"ground truth"``).
        name: subject name (default: the folder name).
    """

    def __init__(
        self,
        path: str | Path,
        *,
        width: int,
        height: int,
        fps: float,
        body: Body,
        channels: Sequence[str] = OPTIONAL_CHANNELS,
        label_map: Mapping[str, int] = DEFAULT_LABEL_MAP,
        cloth_classes: Sequence[str] = DEFAULT_CLOTH_CLASSES,
        depth_scale: float = 1e-4,
        encoding: str = "png16",
        channel_sources: Mapping[str, str] | None = None,
        name: str | None = None,
        overwrite: bool = False,
    ) -> None:
        self.path = Path(path)
        if self.path.exists() and not overwrite:
            raise FileExistsError(f"{self.path}: already exists (pass overwrite=True to replace it)")
        unknown = set(channels) - set(OPTIONAL_CHANNELS)
        if unknown:
            raise ValueError(f"channels: unknown channels {sorted(unknown)}, expected a subset of {OPTIONAL_CHANNELS}")
        if encoding not in ("png16", "npy"):
            raise ValueError(f"encoding: expected 'png16' or 'npy', got {encoding!r}")
        if not all(c in label_map for c in cloth_classes):
            raise ValueError(f"cloth_classes: {list(cloth_classes)} must all be names in label_map {dict(label_map)}")
        if not (0 < fps < 1e4) or width <= 0 or height <= 0 or depth_scale <= 0:
            raise ValueError("fps, width, height and depth_scale must be positive")
        self.width, self.height, self.fps = int(width), int(height), float(fps)
        self.body = body
        self.channels = tuple(c for c in OPTIONAL_CHANNELS if c in channels)
        self.label_map = {str(k): int(v) for k, v in label_map.items()}
        self.cloth_classes = tuple(cloth_classes)
        self.depth_scale = float(depth_scale)
        self.encoding = encoding
        self.channel_sources = {c: (channel_sources or {}).get(c, "ground truth") for c in self.channels}
        self.name = name or self.path.name
        self.overwrite = overwrite
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = Path(tempfile.mkdtemp(prefix=f".{self.path.name}.", suffix=".partial", dir=self.path.parent))
        self.frames: list[str] = []
        self.Ks: list[np.ndarray] = []
        self.viewmats: list[np.ndarray] = []
        self.novel: list[tuple[str, str]] = []
        self.novel_Ks: list[np.ndarray] = []
        self.novel_viewmats: list[np.ndarray] = []
        self.mesh_labels: dict[str, str] = {}
        self.mesh_faces: dict[str, np.ndarray] = {}
        self._pool = ThreadPoolExecutor(max_workers=_WRITERS)
        self._pending: list[Future] = []
        self.done = False

    def __enter__(self) -> SubjectWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)
        if not self.done:
            shutil.rmtree(self.tmp, ignore_errors=True)

    def _submit(self, job: Callable[[], None]) -> None:
        self._pending.append(self._pool.submit(job))
        if len(self._pending) > _MAX_PENDING:
            self._drain(_MAX_PENDING // 2)

    def _drain(self, keep: int = 0) -> None:
        """Wait for queued writes until at most ``keep`` remain; re-raises a failed write's error."""
        while len(self._pending) > keep:
            self._pending.pop(0).result()

    def _write_view(self, folder: Path, name: str, image, mask, K, viewmat, labels, normals, depth):
        """Validate one view now and queue its files for writing (PNG encoding runs in worker threads)."""
        h, w = self.height, self.width
        image = np.array(_np(image), copy=True)
        if image.dtype != np.uint8 or image.shape != (h, w, 3):
            raise ValueError(f"{name}: image must be uint8 [{h}, {w}, 3], got {image.dtype} {list(image.shape)}")
        mask = _np(mask)
        if mask.shape != (h, w):
            raise ValueError(f"{name}: mask must be [{h}, {w}], got {list(mask.shape)}")
        mask = np.where(mask.astype(bool), 255, 0).astype(np.uint8)
        given = {"labels": labels, "normals": normals, "depths": depth}
        for channel, value in given.items():
            if (value is not None) != (channel in self.channels):
                state = "given" if value is not None else "missing"
                raise ValueError(f"{name}: {channel} {state}, but the writer's channels are {self.channels}")
        K, viewmat = _np(K, np.float64), _np(viewmat, np.float64)
        if K.shape != (3, 3) or viewmat.shape != (4, 4):
            raise ValueError(f"{name}: K must be [3, 3] and viewmat [4, 4], got {list(K.shape)}, {list(viewmat.shape)}")
        files: list[tuple[Path, Callable[[], np.ndarray], bool]] = [
            (folder / "images" / f"{name}.png", lambda: image, True),
            (folder / "masks" / f"{name}.png", lambda: mask, True),
        ]
        if labels is not None:
            labels = np.array(_np(labels), dtype=np.uint8, copy=True)
            if labels.shape != (h, w):
                raise ValueError(f"{name}: labels must be [{h}, {w}], got {list(labels.shape)}")
            unknown = sorted(set(np.unique(labels).tolist()) - set(self.label_map.values()))
            if unknown:
                raise ValueError(f"{name}: labels {unknown} are not in the label map {self.label_map}")
            files.append((folder / "labels" / f"{name}.png", lambda: labels, True))
        png = self.encoding == "png16"
        ext = ".png" if png else ".npy"
        if normals is not None:
            normals = np.array(_np(normals), dtype=np.float32, copy=True)
            if normals.shape != (h, w, 3):
                raise ValueError(f"{name}: normals must be [{h}, {w}, 3], got {list(normals.shape)}")
            files.append(
                (
                    folder / "normals" / f"{name}{ext}",
                    (lambda: encode_normals(normals)) if png else (lambda: normals),
                    png,
                )
            )
        if depth is not None:
            depth = np.array(_np(depth), dtype=np.float32, copy=True)
            if depth.shape != (h, w):
                raise ValueError(f"{name}: depth must be [{h}, {w}], got {list(depth.shape)}")
            if png:
                code = encode_depth(depth, self.depth_scale)  # raises now if the depth does not fit 16 bits
                files.append((folder / "depth" / f"{name}.png", lambda: code, True))
            else:
                files.append((folder / "depth" / f"{name}.npy", lambda: depth, False))

        def job() -> None:
            for path, make, as_png in files:
                (write_png if as_png else _write_npy)(path, make())

        self._submit(job)
        return K, viewmat

    def add_frame(
        self,
        name: str,
        image,
        mask,
        K,
        viewmat,
        *,
        labels=None,
        normals=None,
        depth=None,
        meshes: Mapping[str, tuple[Any, Any, str]] | None = None,
    ) -> None:
        """Add the next frame of the video.

        Args:
            name: frame name (letters, digits, ``-_.``), used as the file stem.
            image: [H, W, 3] uint8 RGB. mask: [H, W] bool or 0/1.
            K: [3, 3] intrinsics. viewmat: [4, 4] world→camera (OpenCV).
            labels: [H, W] uint8 label map; normals: [H, W, 3] camera-frame unit normals (zero = none);
                depth: [H, W] camera z in metres (0 = none) — each exactly when the writer's channels say.
            meshes: mesh name → (verts [V, 3], faces [F, 3], label name); the same names, labels and
                faces every frame.
        """
        if not valid_name(name) or name in self.frames:
            raise ValueError(f"frame name {name!r}: expected a new, non-empty name of letters, digits and -_.")
        meshes = dict(meshes or {})
        if self.frames and set(meshes) != set(self.mesh_labels):
            raise ValueError(
                f"frame {name}: meshes {sorted(meshes)} differ from the first frame's {sorted(self.mesh_labels)}"
            )
        checked = {}
        for mesh_name, (verts, faces, label) in meshes.items():
            if not valid_name(mesh_name):
                raise ValueError(f"mesh name {mesh_name!r}: expected letters, digits and -_.")
            if label not in self.label_map:
                raise ValueError(f"mesh {mesh_name}: label {label!r} is not in the label map {self.label_map}")
            verts, faces = _np(verts, np.float32), _np(faces, np.int64)
            if verts.ndim != 2 or verts.shape[1] != 3 or not np.isfinite(verts).all():
                raise ValueError(f"mesh {mesh_name}: expected finite verts [V, 3], got {list(verts.shape)}")
            if self.frames and (
                label != self.mesh_labels[mesh_name] or not np.array_equal(faces, self.mesh_faces[mesh_name])
            ):
                raise ValueError(f"frame {name}: mesh {mesh_name} changed its label or faces")
            checked[mesh_name] = (verts, faces, label)
        K, viewmat = self._write_view(self.tmp, name, image, mask, K, viewmat, labels, normals, depth)
        for mesh_name, (verts, faces, label) in checked.items():
            if not self.frames:
                self.mesh_labels[mesh_name], self.mesh_faces[mesh_name] = label, faces
            mesh = trimesh.Trimesh(vertices=verts, faces=faces, process=False)
            atomic_write_bytes(self.tmp / "meshes" / mesh_name / f"{name}.ply", mesh.export(file_type="ply"))
        self.frames.append(name)
        self.Ks.append(K)
        self.viewmats.append(viewmat)

    def add_novel_view(self, frame: str, image, mask, K, viewmat, *, labels=None, normals=None, depth=None) -> str:
        """Add a view of an already added frame from another camera; returns the view's name."""
        if frame not in self.frames:
            raise ValueError(f"novel view of frame {frame!r}: add the frame first")
        count = sum(1 for _, f in self.novel if f == frame)
        name = f"{frame}_v{count:02d}"
        K, viewmat = self._write_view(self.tmp / "novel", name, image, mask, K, viewmat, labels, normals, depth)
        self.novel.append((name, frame))
        self.novel_Ks.append(K)
        self.novel_viewmats.append(viewmat)
        return name

    def finish(
        self,
        poses: Mapping[str, Any],
        splits: Mapping[str, Sequence[str]],
        metadata: Mapping[str, Any] | None = None,
    ) -> Path:
        """Write cameras, poses and ``subject.json``, then move the subject into place; returns its path.

        Args:
            poses: key → [N, ...] float array, one entry per frame added.
            splits: split name → frame names (train and test must not overlap).
            metadata: JSON-serialisable extras stored under ``"metadata"``.
        """
        n = len(self.frames)
        if n == 0:
            raise ValueError("finish: no frame was added")
        self._drain()
        arrays = {k: _np(v) for k, v in poses.items()}
        for key, value in arrays.items():
            if not np.issubdtype(value.dtype, np.floating) or value.ndim == 0 or value.shape[0] != n:
                raise ValueError(
                    f"poses[{key!r}]: expected a float array [{n}, ...], got {value.dtype} {list(value.shape)}"
                )
            if not np.isfinite(value).all():
                raise ValueError(f"poses[{key!r}]: NaN or infinite values")
        known = set(self.frames)
        for split, members in splits.items():
            if not set(members) <= known:
                raise ValueError(f"splits[{split!r}]: unknown frames {sorted(set(members) - known)[:10]}")
        if set(splits.get("train", ())) & set(splits.get("test", ())):
            raise ValueError("splits: train and test share frames")
        problems = Problems(self.path)
        check_cameras(np.stack(self.Ks), np.stack(self.viewmats), n, problems, "cameras.npz")
        if self.novel:
            check_cameras(
                np.stack(self.novel_Ks), np.stack(self.novel_viewmats), len(self.novel), problems, "novel/cameras.npz"
            )
        problems.raise_if_any()
        write_npz(self.tmp / "cameras.npz", {"K": np.stack(self.Ks), "viewmats": np.stack(self.viewmats)})
        write_npz(self.tmp / "poses.npz", arrays)
        doc: dict[str, Any] = {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "name": self.name,
            "units": "metres",
            "fps": self.fps,
            "image_size": {"width": self.width, "height": self.height},
            "frames": list(self.frames),
            "splits": {k: list(v) for k, v in splits.items()},
            "body": {
                "model": self.body.model,
                "gender": self.body.gender,
                "shape": {k: _np(v, np.float64).tolist() for k, v in self.body.shape.items()},
            },
            "poses": {"file": "poses.npz", "keys": {k: list(v.shape[1:]) for k, v in arrays.items()}},
            "cameras": {"file": "cameras.npz", "convention": "opencv", "viewmats": "world_to_camera"},
            "channels": list(self.channels),
            "channel_sources": self.channel_sources,
            "labels": {"map": self.label_map, "cloth": list(self.cloth_classes)},
            "depth": {"encoding": self.encoding, "scale": self.depth_scale, "units": "metres"},
            "normals": {"encoding": self.encoding, "frame": "camera"},
            "meshes": {k: {"label": v} for k, v in self.mesh_labels.items()},
            "metadata": dict(metadata or {}),
        }
        if self.novel:
            write_npz(
                self.tmp / "novel" / "cameras.npz",
                {
                    "K": np.stack(self.novel_Ks),
                    "viewmats": np.stack(self.novel_viewmats),
                    "frame_index": np.array([self.frames.index(f) for _, f in self.novel], dtype=np.int64),
                },
            )
            doc["novel_views"] = [{"name": v, "frame": f} for v, f in self.novel]
        write_json(self.tmp / "subject.json", doc)
        self._move_into_place()
        self.done = True
        return self.path

    def _move_into_place(self) -> None:
        old = None
        if self.path.exists():
            if not self.overwrite:
                raise FileExistsError(f"{self.path}: appeared while writing (pass overwrite=True to replace it)")
            old = self.path.with_name(f".{self.path.name}.old-{self.tmp.name}")
            self.path.rename(old)
        self.tmp.rename(self.path)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)


def _write_npy(path: Path, array: np.ndarray) -> None:
    buffer = io.BytesIO()
    np.save(buffer, array)
    atomic_write_bytes(path, buffer.getvalue())


def write_subject(
    subject: Subject,
    path: str | Path,
    *,
    overwrite: bool = False,
    encoding: str = "png16",
    depth_scale: float | None = None,
) -> Path:
    """Write an in-memory subject in the monocloth format; returns the folder.

    ``depth_scale`` defaults to the finest 16-bit scale that holds the subject's largest depth.
    """
    v, nv = subject.frames, subject.novel_views
    channels = [c for c in OPTIONAL_CHANNELS if getattr(v, c) is not None]
    if nv is not None:
        missing = [c for c in channels if getattr(nv, c) is None]
        if missing or any(getattr(nv, c) is not None for c in OPTIONAL_CHANNELS if c not in channels):
            raise ValueError("write_subject: novel views must carry the same optional channels as the frames")
    if depth_scale is None:
        depth_max = max(
            float(x.depths.max()) if x is not None and x.depths is not None and x.depths.numel() else 0.0
            for x in (v, nv)
        )
        depth_scale = depth_scale_for(depth_max)
    names = v.names
    with SubjectWriter(
        path,
        width=v.width,
        height=v.height,
        fps=subject.fps,
        body=subject.body,
        channels=channels,
        label_map=subject.label_map,
        cloth_classes=subject.cloth_classes,
        depth_scale=depth_scale,
        encoding=encoding,
        channel_sources={c: subject.channel_sources.get(c, "ground truth") for c in channels},
        name=subject.name,
        overwrite=overwrite,
    ) as writer:
        for i, name in enumerate(names):
            f = subject.frame(i)
            meshes = {k: (m.verts[i], m.faces, m.label) for k, m in subject.meshes.items()}
            writer.add_frame(
                name, f.image, f.mask, f.K, f.viewmat, labels=f.labels, normals=f.normal, depth=f.depth, meshes=meshes
            )
        if nv is not None:
            for j in range(len(nv)):

                def at(t, j=j):
                    return None if t is None else t[j]

                writer.add_novel_view(
                    names[int(nv.frame_index[j])],
                    nv.images[j],
                    nv.masks[j],
                    nv.Ks[j],
                    nv.viewmats[j],
                    labels=at(nv.labels),
                    normals=at(nv.normals),
                    depth=at(nv.depths),
                )
        splits = {k: [names[i] for i in idx.tolist()] for k, idx in subject.splits.items()}
        return writer.finish(subject.poses, splits, subject.metadata)

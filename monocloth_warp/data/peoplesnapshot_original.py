"""The files of PeopleSnapshot's original release, decoded (the subject is assembled in ``peoplesnapshot``).

One subject folder as downloaded (e.g. ``male-3-casual/``)::

    male-3-casual.mp4          the video (the one .mp4 of the folder, or the one named after it)
    masks.hdf5                 dataset ``masks`` [N, H, W] uint8, 1 = person
    camera.pkl                 Python-2 pickle: camera_f [2] focal lengths (px), camera_c [2] principal
                               point, camera_k [5] OpenCV distortion (k1 k2 p1 p2 k3), camera_rt [3]
                               (Rodrigues) and camera_t [3] world→camera, width, height
    reconstructed_poses.hdf5   pose [N, 72] SMPL axis-angle, trans [N, 3], betas [10]
    consensus.pkl              optional Python-2 pickle: betas [10], v_personal [6890, 3]

Frames and masks are undistorted with OpenCV when ``camera_k`` is not zero, onto the same K (as
InstantAvatar's preprocessing does): frames bilinearly, exactly as ``cv2.undistort``; masks by the
nearest sample, so they stay binary. The video, the masks and the poses of a real subject may hold
a frame or two more than each other: the first frames common to all three are used and the counts
are recorded; a larger difference is an error. The pickles are read with ``encoding="latin1"``:
load only data you trust.
"""

from __future__ import annotations

import pickle
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from .errors import Problems

# How many frames the video, the masks and the poses may differ by (the release's own off-by-ones).
FRAME_COUNT_TOLERANCE = 2
DISTORTION_SIZES = (4, 5, 8, 12, 14)  # what OpenCV accepts for camera_k


@dataclass
class Release:
    """What the release's files hold, for the frames kept (``numbers``: their indices in the video)."""

    numbers: np.ndarray  # [M] int64 video frame numbers
    images: np.ndarray  # [M, H, W, 3] uint8 RGB, undistorted
    masks: np.ndarray  # [M, H, W] bool, undistorted
    K: np.ndarray  # [3, 3] float64
    viewmat: np.ndarray  # [4, 4] float64 world→camera
    poses: dict[str, np.ndarray]  # global_orient [M, 3], body_pose [M, 69], transl [M, 3]
    betas: np.ndarray  # [B] float64
    video_fps: float
    metadata: dict[str, Any] = field(default_factory=dict)


def is_release(root: Path) -> bool:
    """Whether ``root`` holds any of the files that only the original release has."""
    return any((root / name).is_file() for name in ("masks.hdf5", "camera.pkl", "reconstructed_poses.hdf5"))


def _video_path(root: Path, problems: Problems) -> Path | None:
    videos = sorted(root.glob("*.mp4"))
    named = root / f"{root.name}.mp4"
    if named in videos:
        return named
    if len(videos) == 1:
        return videos[0]
    if videos:
        names = ", ".join(p.name for p in videos)
        problems.add(named, "", f"several videos ({names}) and none named after the folder")
    else:
        problems.add(named, "", "file is missing (expected the subject's .mp4 video)")
    return None


def _pickle(path: Path, problems: Problems) -> dict | None:
    if not path.is_file():
        problems.add(path, "", "file is missing")
        return None
    try:
        with open(path, "rb") as f:
            data = pickle.load(f, encoding="latin1")  # written by Python 2
    except Exception as exc:  # a bad pickle raises anything
        problems.add(path, "", f"not a readable pickle ({type(exc).__name__}: {exc})")
        return None
    if not isinstance(data, dict):
        problems.add(path, "", f"expected a pickled dict, got {type(data).__name__}")
        return None
    return data


def _values(data: dict, key: str, sizes: tuple[int, ...] | None, problems: Problems, path: Path) -> np.ndarray | None:
    """``data[key]`` as finite float64 values, flattened; their count must be one of ``sizes`` (any but 0 if None)."""
    if key not in data:
        problems.add(path, key, "field is missing")
        return None
    try:
        value = np.asarray(data[key], np.float64).reshape(-1)
    except (TypeError, ValueError):
        problems.add(path, key, f"expected numbers, got {type(data[key]).__name__}")
        return None
    if (value.size == 0) if sizes is None else (value.size not in sizes):
        want = "some" if sizes is None else " or ".join(map(str, sizes))
        problems.add(path, key, f"expected {want} values, got {value.size}")
        return None
    if not np.isfinite(value).all():
        problems.add(path, key, "NaN or infinite values")
        return None
    return value


def _camera(root: Path, problems: Problems) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[int, int]] | None:
    path = root / "camera.pkl"
    data = _pickle(path, problems)
    if data is None:
        return None
    f, c, k, rt, t, w, h = (
        _values(data, key, sizes, problems, path)
        for key, sizes in (
            ("camera_f", (2,)),
            ("camera_c", (2,)),
            ("camera_k", DISTORTION_SIZES),
            ("camera_rt", (3,)),
            ("camera_t", (3,)),
            ("width", (1,)),
            ("height", (1,)),
        )
    )
    for key, value in (("width", w), ("height", h)):
        if value is not None and not (value[0] >= 1 and value[0] == int(value[0])):
            problems.add(path, key, f"expected a positive whole number of pixels, got {value[0]:g}")
            return None
    if any(v is None for v in (f, c, k, rt, t, w, h)):
        return None
    K = np.array([[f[0], 0.0, c[0]], [0.0, f[1], c[1]], [0.0, 0.0, 1.0]])
    viewmat = np.eye(4)
    viewmat[:3, :3] = cv2.Rodrigues(rt)[0]
    viewmat[:3, 3] = t
    return K, viewmat, k, (int(w[0]), int(h[0]))


def _hdf5(path: Path, problems: Problems):
    import h5py

    if not path.is_file():
        problems.add(path, "", "file is missing")
        return None
    try:
        return h5py.File(path, "r")
    except OSError as exc:
        problems.add(path, "", f"not a readable HDF5 file ({exc})")
        return None


def _dataset(file, key: str, ndim: int, problems: Problems, path: Path):
    if key not in file or not hasattr(file[key], "shape"):
        problems.add(path, key, "dataset is missing")
        return None
    ds = file[key]
    if len(ds.shape) != ndim or not np.issubdtype(ds.dtype, np.number):
        problems.add(path, key, f"expected a numeric {ndim}-D array, got {ds.dtype} {list(ds.shape)}")
        return None
    return ds


def _poses(root: Path, problems: Problems) -> tuple[dict[str, np.ndarray], np.ndarray] | None:
    path = root / "reconstructed_poses.hdf5"
    file = _hdf5(path, problems)
    if file is None:
        return None
    with file:
        pose, trans = _dataset(file, "pose", 2, problems, path), _dataset(file, "trans", 2, problems, path)
        betas = np.asarray(file["betas"], np.float64) if "betas" in file else None
        pose = None if pose is None else np.asarray(pose, np.float64)
        trans = None if trans is None else np.asarray(trans, np.float64)
    if betas is None:
        problems.add(path, "betas", "dataset is missing")
    elif not (betas.ndim == 1 or (betas.ndim == 2 and betas.shape[0] == 1)) or betas.size == 0:
        problems.add(path, "betas", f"expected [B] (SMPL shape, e.g. [10]), got {list(betas.shape)}")
        betas = None
    elif not np.isfinite(betas).all():
        problems.add(path, "betas", "NaN or infinite values")
        betas = None
    for key, value, width in (("pose", pose, 72), ("trans", trans, 3)):
        if value is not None and value.shape[1] != width:
            problems.add(path, key, f"expected [N, {width}], got {list(value.shape)}")
            return None
    if pose is None or trans is None or betas is None:
        return None
    if pose.shape[0] != trans.shape[0]:
        problems.add(path, "trans", f"{trans.shape[0]} frames for the {pose.shape[0]} of pose")
        return None
    poses = {"global_orient": pose[:, :3], "body_pose": pose[:, 3:], "transl": trans}
    return poses, betas.reshape(-1)


def _consensus(root: Path, problems: Problems) -> list[float] | None:
    path = root / "consensus.pkl"
    if not path.is_file():
        return None
    data = _pickle(path, problems)
    if data is None:
        return None
    betas = _values(data, "betas", None, problems, path)
    return None if betas is None else betas.tolist()


def _frame_counts(counts: dict[str, int], problems: Problems, root: Path) -> int:
    n = min(counts.values())
    if n == 0:
        problems.add(root, "frames", f"no frames ({', '.join(f'{k} {v}' for k, v in counts.items())})")
    elif max(counts.values()) - n > FRAME_COUNT_TOLERANCE:
        listed = ", ".join(f"{name} {count}" for name, count in counts.items())
        problems.add(root, "frames", f"the video, masks and poses differ by more than {FRAME_COUNT_TOLERANCE} "
                     f"frames ({listed}): not the same recording")  # fmt: skip
    return n


def read_release(root: Path, problems: Problems, *, stride: int, max_frames: int | None) -> Release | None:
    """Decode the release's files (see the module docstring), keeping video frames ``0, stride, 2·stride, …``
    (at most ``max_frames`` of them); ``None`` after recording every problem found."""
    import imageio_ffmpeg

    video = _video_path(root, problems)
    camera = _camera(root, problems)
    poses = _poses(root, problems)
    consensus_betas = _consensus(root, problems)
    mask_path = root / "masks.hdf5"
    mask_file = _hdf5(mask_path, problems)
    try:
        masks_ds = None if mask_file is None else _dataset(mask_file, "masks", 3, problems, mask_path)
        if video is None or camera is None or poses is None or masks_ds is None:
            return None
        K, viewmat, distortion, (w, h) = camera
        if tuple(masks_ds.shape[1:]) != (h, w):
            problems.add(mask_path, "masks", f"expected frames of {w}×{h} (camera.pkl), got "
                         f"{masks_ds.shape[2]}×{masks_ds.shape[1]}")  # fmt: skip
            return None
        try:
            video_frames, _ = imageio_ffmpeg.count_frames_and_secs(str(video))
            reader = imageio_ffmpeg.read_frames(str(video))
            meta = next(reader)
        except (OSError, RuntimeError, StopIteration) as exc:
            problems.add(video, "", f"not a readable video ({type(exc).__name__}: {exc})")
            return None
        try:
            if tuple(meta["size"]) != (w, h):
                problems.add(
                    video, "", f"expected frames of {w}×{h} (camera.pkl), got {meta['size'][0]}×{meta['size'][1]}"
                )
                return None
            counts = {video.name: int(video_frames), "masks.hdf5": int(masks_ds.shape[0]),
                      "reconstructed_poses.hdf5": int(poses[0]["transl"].shape[0])}  # fmt: skip
            n = _frame_counts(counts, problems, root)
            if problems:
                return None
            numbers = np.arange(0, n, stride, dtype=np.int64)[:max_frames]
            undistort = _undistorter(K, distortion, (w, h))
            images = np.zeros((len(numbers), h, w, 3), np.uint8)
            kept = {int(number): i for i, number in enumerate(numbers)}
            decoded = 0
            for index, buffer in enumerate(reader):
                if index in kept:
                    images[kept[index]] = undistort(np.frombuffer(buffer, np.uint8).reshape(h, w, 3), cv2.INTER_LINEAR)
                    decoded += 1
                if index >= numbers[-1]:
                    break
        finally:
            reader.close()
        if decoded != len(numbers):
            problems.add(video, "", f"decoded {decoded} of the {len(numbers)} frames wanted (truncated video?)")
            return None
        masks = np.zeros((len(numbers), h, w), bool)
        for i, number in enumerate(numbers):
            raw = np.asarray(masks_ds[int(number)])
            person = (raw >= (128 if raw.max() > 1 else 1)).astype(np.uint8)
            masks[i] = undistort(person, cv2.INTER_NEAREST) > 0
    finally:
        if mask_file is not None:
            mask_file.close()
    metadata: dict[str, Any] = {"layout": "original", "video": video.name, "frame_counts": counts}
    if len(set(counts.values())) > 1:
        metadata["note"] = f"frame counts differ ({counts}): the first {n} frames, common to all three, are used"
    if consensus_betas is not None:
        metadata["consensus_betas"] = consensus_betas  # consensus.pkl's v_personal offsets are not read
    return Release(
        numbers=numbers,
        images=images,
        masks=masks,
        K=K,
        viewmat=viewmat,
        poses={k: v[numbers] for k, v in poses[0].items()},
        betas=poses[1],
        video_fps=float(meta["fps"]),
        metadata=metadata,
    )


def _undistorter(K: np.ndarray, distortion: np.ndarray, size: tuple[int, int]):
    """``undistort(image, interpolation)`` onto the same K; the identity when ``distortion`` is zero.

    Bilinear uses OpenCV's fixed-point maps, which is what ``cv2.undistort`` does (same result to the
    bit); nearest uses float maps, so it rounds to the nearest source pixel rather than flooring.
    """
    if not distortion.any():
        return lambda image, _interpolation: image
    fixed = cv2.initUndistortRectifyMap(K, distortion, None, K, size, cv2.CV_16SC2)
    exact = cv2.initUndistortRectifyMap(K, distortion, None, K, size, cv2.CV_32FC1)

    def undistort(image: np.ndarray, interpolation: int) -> np.ndarray:
        maps = fixed if interpolation == cv2.INTER_LINEAR else exact
        return cv2.remap(image, *maps, interpolation, borderMode=cv2.BORDER_CONSTANT)

    return undistort

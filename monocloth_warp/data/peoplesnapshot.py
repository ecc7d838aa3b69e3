"""PeopleSnapshot (Alldieck et al., CVPR 2018): the original release, or InstantAvatar's preprocessed layout.

:func:`read_peoplesnapshot` picks the layout from the files of the folder:

* **The original release** (``masks.hdf5``, ``camera.pkl``, ``reconstructed_poses.hdf5``, the
  ``.mp4``; see :mod:`.peoplesnapshot_original`): decoded and undistorted on load.
* **InstantAvatar's layout**, which its preprocessing writes from the release::

    cameras.npz          intrinsic [3, 3], extrinsic [4, 4] (world→camera), height, width
    images/image_0000.png …   frames (undistorted)
    masks/mask_0000.npy …     person masks (0/1 or 0/255); PNG masks are accepted too
    poses.npz            betas [1, 10] or [10], thetas [N, 72] (or global_orient [N, 3] + body_pose
                         [N, 69]), transl [N, 3] — SMPL, world = camera-independent frame of ``extrinsic``
    poses/anim_nerf_{train,val,test}.npz   optional refined poses of each split's frames

A folder holding both is refused (keep one layout per folder). Both give the same subject: frames
named ``image_0000`` … by their number in the video, ``Body("smpl", {"betas"})``, gender from the
folder name (``male-…``, ``female-…``, else neutral), poses ``global_orient`` [N, 3], ``body_pose``
[N, 69], ``transl`` [N, 3]. Splits are those of Anim-NeRF/InstantAvatar for the four subjects usually
evaluated (frame ranges by folder name); other folders put every frame in train unless ``splits``
(name → video frame numbers) is given. Refined poses replace the raw ones for the frames of their
split when their count matches it.

To bound memory (the release's videos are ~600 frames of 1080×1080, about 3.5 MB a frame once
decoded), ``stride`` keeps every stride-th frame (the frame rate is divided to match) and
``max_frames`` the first that many. A split frame that the stride skips is an error; split frames
past the last frame loaded are left out, and how many is recorded in ``metadata["split_frames_left_out"]``.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import torch

from .assemble import assemble_subject
from .errors import Problems
from .files import read_image, read_mask
from .monocloth_reader import read_npz
from .peoplesnapshot_original import is_release, read_release
from .priors import Priors
from .subject import Body, Subject
from .validate import check_cameras, check_poses

# Anim-NeRF / InstantAvatar frame ranges: (train start, stop, step), (test start, stop, step).
STANDARD_SPLITS = {
    "male-3-casual": ((0, 456, 4), (456, 676, 4)),
    "male-4-casual": ((0, 660, 6), (660, 873, 6)),
    "female-3-casual": ((0, 446, 4), (446, 648, 4)),
    "female-4-casual": ((0, 336, 4), (335, 524, 4)),
}


def is_instantavatar(root: Path) -> bool:
    """Whether ``root`` holds the files of InstantAvatar's layout (cameras.npz, poses.npz, masks/)."""
    return (root / "cameras.npz").is_file() and (root / "poses.npz").is_file() and (root / "masks").is_dir()


def _number(path: Path) -> int | None:
    m = re.search(r"(\d+)$", path.stem)
    return int(m.group(1)) if m else None


def _smpl(arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    out = {k: np.asarray(v, np.float64) for k, v in arrays.items()}
    if "thetas" in out:
        thetas = out.pop("thetas")
        out["global_orient"], out["body_pose"] = thetas[:, :3], thetas[:, 3:]
    return out


def _kept(n: int, stride: int, max_frames: int | None) -> np.ndarray:
    return np.arange(0, n, stride, dtype=np.int64)[:max_frames]


def _split_frames(root: Path, splits: dict | None) -> dict[str, np.ndarray]:
    """Split name → video frame numbers: ``splits``, else the standard ranges of the folder's name, else None."""
    if splits is None and root.name in STANDARD_SPLITS:
        splits = {name: range(*r) for name, r in zip(("train", "test"), STANDARD_SPLITS[root.name], strict=True)}
    return {k: np.asarray(list(v), np.int64) for k, v in (splits or {}).items()}


def _positions(
    frames: dict[str, np.ndarray], numbers: np.ndarray, stride: int, problems: Problems, root: Path
) -> tuple[dict[str, np.ndarray], dict[str, int]]:
    """Video frame numbers of each split → positions among the loaded frames ``numbers``; frames past the
    last one loaded are left out (counted), frames the stride skips are a problem."""
    if not frames:
        return {"train": np.arange(len(numbers))}, {}
    position = {int(f): i for i, f in enumerate(numbers)}
    last = int(numbers[-1])
    out, left_out = {}, {}
    for split, members in frames.items():
        skipped = [int(m) for m in members if m <= last and int(m) not in position]
        if skipped:
            problems.add(root, f"splits.{split}", f"frames {skipped[:5]} are skipped by stride {stride}: pick a "
                         "stride that divides the split's frame numbers, or pass splits")  # fmt: skip
        if (members < 0).any():
            problems.add(root, f"splits.{split}", "negative frame numbers")
        out[split] = np.array([position[int(m)] for m in members if int(m) in position], np.int64)
        if (members > last).any():
            left_out[split] = int((members > last).sum())
    return out, left_out


def read_peoplesnapshot(
    root: str | Path,
    *,
    fps: float | None = None,
    splits: dict | None = None,
    stride: int = 1,
    max_frames: int | None = None,
    priors: Priors | None = None,
) -> Subject:
    """Read and validate a PeopleSnapshot subject folder in either layout (see the module docstring).

    Args:
        fps: the frame rate of the video; default: the video's own (original release) or 30.
        splits: split name → video frame numbers, instead of the standard ones.
        stride: keep video frames ``0, stride, 2·stride, …`` (the subject's fps is ``fps / stride``).
        max_frames: keep at most this many of them.
    """
    root = Path(root)
    problems = Problems(root)
    if not (isinstance(stride, int) and stride >= 1):
        raise ValueError(f"stride: expected an integer ≥ 1, got {stride!r}")
    if max_frames is not None and not (isinstance(max_frames, int) and max_frames >= 1):
        raise ValueError(f"max_frames: expected an integer ≥ 1 or None, got {max_frames!r}")
    if is_release(root) and is_instantavatar(root):
        problems.add(root, "format", "holds both PeopleSnapshot's original release (camera.pkl, masks.hdf5, …) "
                     "and InstantAvatar's layout (cameras.npz, images/, …): keep one layout per folder")  # fmt: skip
        problems.raise_if_any()
    frames = _split_frames(root, splits)
    if is_release(root):
        release = read_release(root, problems, stride=stride, max_frames=max_frames)
        problems.raise_if_any()
        n = len(release.numbers)
        views = {
            "images": release.images,
            "masks": release.masks,
            "Ks": np.tile(release.K, (n, 1, 1)),
            "viewmats": np.tile(release.viewmat, (n, 1, 1)),
        }
        poses, betas, numbers = release.poses, release.betas, release.numbers
        check_poses(poses, n, problems, root / "reconstructed_poses.hdf5")
        names = [f"image_{int(f):04d}" for f in numbers]  # as InstantAvatar's preprocessing names them
        fps = (release.video_fps if fps is None else fps) / stride
        metadata, cam_file = release.metadata, root / "camera.pkl"
    else:
        views, poses, betas, numbers, names = _read_instantavatar(root, frames, stride, max_frames, problems)
        fps = (30.0 if fps is None else fps) / stride
        metadata, cam_file = {"layout": "instantavatar"}, root / "cameras.npz"
    n = len(numbers)
    check_cameras(views["Ks"], views["viewmats"], n, problems, cam_file)
    split_index, left_out = _positions(frames, numbers, stride, problems, root)
    if left_out:
        metadata["split_frames_left_out"] = left_out
    gender = next((g for g in ("female", "male") if root.name.startswith(f"{g}-")), "neutral")
    return assemble_subject(
        name=root.name,
        source="peoplesnapshot",
        root=root,
        fps=fps,
        stems=names,
        views=views,
        poses=poses,
        body=Body("smpl", {"betas": torch.from_numpy(betas)}, gender=gender),
        splits=split_index,
        priors=priors or Priors.find(root),
        problems=problems,
        metadata=metadata,
    )


def _read_instantavatar(
    root: Path, frames: dict[str, np.ndarray], stride: int, max_frames: int | None, problems: Problems
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], np.ndarray, np.ndarray, list[str]]:
    """Views (images, masks, Ks, viewmats), poses and betas of the kept frames, their numbers and names."""
    cams = read_npz(root / "cameras.npz", problems, ("intrinsic", "extrinsic", "height", "width"))
    raw = read_npz(root / "poses.npz", problems, ("betas", "transl"))
    image_paths = sorted((root / "images").glob("*.png"))
    mask_paths = sorted((root / "masks").glob("*.npy")) or sorted((root / "masks").glob("*.png"))
    if not image_paths:
        problems.add(root / "images", "", "no PNG frame found")
    problems.raise_if_any()

    n_all = len(image_paths)
    size = (int(cams["width"]), int(cams["height"]))
    K, extrinsic = cams["intrinsic"].astype(np.float64), cams["extrinsic"].astype(np.float64)
    if K.shape != (3, 3) or extrinsic.shape != (4, 4):
        problems.add(root / "cameras.npz", "intrinsic/extrinsic", f"expected [3, 3] and [4, 4], got "
                     f"{list(K.shape)} and {list(extrinsic.shape)}")  # fmt: skip
        problems.raise_if_any()
    if len(mask_paths) != n_all:
        problems.add(root / "masks", "", f"{len(mask_paths)} masks for {n_all} frames")
    numbers = _kept(n_all, stride, max_frames)
    masks_by_number = {_number(p): p for p in mask_paths}
    w, h = size
    images = np.zeros((len(numbers), h, w, 3), np.uint8)
    masks = np.zeros((len(numbers), h, w), bool)
    for i, number in enumerate(numbers):
        path = image_paths[number]
        image = read_image(path, problems, "image", channels=3, size=size, drop_alpha=True)
        if image is not None:
            images[i] = image
        mask_path = masks_by_number.get(_number(path))
        if mask_path is None:
            problems.add(root / "masks" / f"mask_{_number(path) or 0:04d}.npy", "mask", f"no mask for {path.name}")
            continue
        mask = read_mask(mask_path, problems, "mask", size=size)
        if mask is not None:
            masks[i] = mask

    betas = np.asarray(raw.pop("betas"), np.float64).reshape(-1)
    poses = _smpl(raw)
    check_poses(poses, n_all, problems, root / "poses.npz")
    for key, want in (("global_orient", 3), ("body_pose", 69), ("transl", 3)):
        if key not in poses or poses[key].shape[1:] != (want,):
            problems.add(root / "poses.npz", key, f"expected [{n_all}, {want}] (from thetas or {key})")
    for split, members in frames.items():
        index = members[(members >= 0) & (members < n_all)]
        refined = root / "poses" / f"anim_nerf_{split}.npz"
        if split not in ("train", "val", "test") or not refined.is_file() or problems:
            continue
        arrays = read_npz(refined, problems)
        if arrays is None:
            continue
        arrays.pop("betas", None)
        refined_poses = _smpl(arrays)
        if all(k in refined_poses and refined_poses[k].shape == (len(index), *poses[k].shape[1:]) for k in poses):
            check_poses(refined_poses, len(index), problems, refined)
            for k in poses:
                poses[k][index] = refined_poses[k]
    problems.raise_if_any()
    views = {
        "images": images,
        "masks": masks,
        "Ks": np.tile(K, (len(numbers), 1, 1)),
        "viewmats": np.tile(extrinsic, (len(numbers), 1, 1)),
    }
    names = [image_paths[i].stem for i in numbers]
    return views, {k: v[numbers] for k, v in poses.items()}, betas, numbers, names

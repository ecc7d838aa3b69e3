"""PeopleSnapshot (Alldieck et al., CVPR 2018) in the layout InstantAvatar's preprocessing writes.

Layout of one subject folder (e.g. ``male-3-casual``)::

    cameras.npz          intrinsic [3, 3], extrinsic [4, 4] (world→camera), height, width
    images/image_0000.png …   frames (undistorted)
    masks/mask_0000.npy …     person masks (0/1 or 0/255); PNG masks are accepted too
    poses.npz            betas [1, 10] or [10], thetas [N, 72] (or global_orient [N, 3] + body_pose
                         [N, 69]), transl [N, 3] — SMPL, world = camera-independent frame of ``extrinsic``
    poses/anim_nerf_{train,val,test}.npz   optional refined poses of each split's frames

Splits are those of Anim-NeRF/InstantAvatar for the four subjects usually evaluated (frame ranges
by folder name); other folders put every frame in train unless ``splits`` is given. Refined poses
replace the raw ones for the frames of their split when their count matches it.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import torch

from .errors import Problems
from .files import read_image, read_mask
from .monocloth_reader import read_npz
from .priors import Priors, read_priors
from .subject import Body, Subject, Views
from .validate import check_cameras, check_poses

# Anim-NeRF / InstantAvatar frame ranges: (train start, stop, step), (test start, stop, step).
STANDARD_SPLITS = {
    "male-3-casual": ((0, 456, 4), (456, 676, 4)),
    "male-4-casual": ((0, 660, 6), (660, 873, 6)),
    "female-3-casual": ((0, 446, 4), (446, 648, 4)),
    "female-4-casual": ((0, 336, 4), (335, 524, 4)),
}


def _number(path: Path) -> int | None:
    m = re.search(r"(\d+)$", path.stem)
    return int(m.group(1)) if m else None


def _smpl(arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    out = {k: np.asarray(v, np.float64) for k, v in arrays.items()}
    if "thetas" in out:
        thetas = out.pop("thetas")
        out["global_orient"], out["body_pose"] = thetas[:, :3], thetas[:, 3:]
    return out


def read_peoplesnapshot(
    root: str | Path, *, fps: float = 30.0, splits: dict | None = None, priors: Priors | None = None
) -> Subject:
    """Read and validate a PeopleSnapshot subject folder (see the module docstring for the layout)."""
    root = Path(root)
    problems = Problems(root)
    cams = read_npz(root / "cameras.npz", problems, ("intrinsic", "extrinsic", "height", "width"))
    raw = read_npz(root / "poses.npz", problems, ("betas", "transl"))
    image_paths = sorted((root / "images").glob("*.png"))
    mask_paths = sorted((root / "masks").glob("*.npy")) or sorted((root / "masks").glob("*.png"))
    if not image_paths:
        problems.add(root / "images", "", "no PNG frame found")
    problems.raise_if_any()

    n = len(image_paths)
    size = (int(cams["width"]), int(cams["height"]))
    K, extrinsic = cams["intrinsic"].astype(np.float64), cams["extrinsic"].astype(np.float64)
    if K.shape != (3, 3) or extrinsic.shape != (4, 4):
        problems.add(root / "cameras.npz", "intrinsic/extrinsic", f"expected [3, 3] and [4, 4], got "
                     f"{list(K.shape)} and {list(extrinsic.shape)}")  # fmt: skip
        problems.raise_if_any()
    Ks, viewmats = np.tile(K, (n, 1, 1)), np.tile(extrinsic, (n, 1, 1))
    check_cameras(Ks, viewmats, n, problems, root / "cameras.npz")

    masks_by_number = {_number(p): p for p in mask_paths}
    if len(mask_paths) != n:
        problems.add(root / "masks", "", f"{len(mask_paths)} masks for {n} frames")
    w, h = size
    images = np.zeros((n, h, w, 3), np.uint8)
    masks = np.zeros((n, h, w), bool)
    for i, path in enumerate(image_paths):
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
    check_poses(poses, n, problems, root / "poses.npz")
    for key, want in (("global_orient", 3), ("body_pose", 69), ("transl", 3)):
        if key not in poses or poses[key].shape[1:] != (want,):
            problems.add(root / "poses.npz", key, f"expected [{n}, {want}] (from thetas or {key})")

    if splits is None and root.name in STANDARD_SPLITS:
        splits = {name: range(*r) for name, r in zip(("train", "test"), STANDARD_SPLITS[root.name], strict=True)}
    split_index = {k: np.array([i for i in v if i < n], np.int64) for k, v in (splits or {"train": range(n)}).items()}
    for split, index in split_index.items():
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

    extra, sources = read_priors(priors or Priors.find(root), [p.stem for p in image_paths], size, problems)
    problems.raise_if_any()
    frames = Views(
        names=tuple(p.stem for p in image_paths),
        frame_index=torch.arange(n),
        images=torch.from_numpy(images),
        masks=torch.from_numpy(masks),
        Ks=torch.from_numpy(Ks),
        viewmats=torch.from_numpy(viewmats),
        **extra,
    )
    gender = next((g for g in ("female", "male") if root.name.startswith(g)), "neutral")
    return Subject(
        name=root.name,
        source="peoplesnapshot",
        root=root,
        fps=fps,
        frames=frames,
        poses={k: torch.from_numpy(v) for k, v in poses.items()},
        body=Body("smpl", {"betas": torch.from_numpy(betas)}, gender=gender),
        splits={k: torch.from_numpy(v) for k, v in split_index.items()},
        channel_sources=sources,
    )

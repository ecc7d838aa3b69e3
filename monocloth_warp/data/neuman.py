"""NeuMan (Jiang et al., ECCV 2022) scenes, in the layout its release ships.

Layout of one scene folder::

    images/00000.png …            frames
    segmentations/00000.png …     person masks, *inverted*: the person is 0, background 255
                                  (``<name>.npy`` is accepted too, as NeuMan's reader does)
    sparse/cameras.txt, images.txt  COLMAP text model: intrinsics and world→camera poses
    smpl_output_optimized.pkl     joblib pickle {id: {"pose": [N, 72], "betas": [N, 10], …}}, indexed by
                                  the frame number in the image name (``smpl_output_romp.pkl`` as fallback)
    alignments.npy                pickled dict image name → [4, 3] matrix A with world = [v, 1] · A:
                                  the similarity (scale, rotation, translation) from SMPL to the scene
    train_split.txt, val_split.txt, test_split.txt   image names, one per line

Poses come out as ``global_orient`` [N, 3], ``body_pose`` [N, 69], ``betas`` [N, 10] (SMPL axis-angle)
and ``body_to_world`` [N, 4, 4] (the alignment as a column-vector transform); ``body.shape["betas"]``
is the mean of the per-frame betas. NeuMan's SMPL is posed with zero translation and then moved by
``body_to_world``. The pickles are read with joblib/numpy: load only data you trust.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from .assemble import assemble_subject
from .colmap import read_cameras_txt, read_images_txt
from .errors import Problems
from .files import find_file, read_image, read_mask
from .priors import Priors
from .subject import Body, Subject
from .validate import check_cameras, check_poses


def _read_split(path: Path) -> list[str]:
    return [line.strip() for line in path.read_text().splitlines() if line.strip()]


def _read_smpl(root: Path, problems: Problems) -> tuple[dict | None, Path]:
    import joblib

    for name in ("smpl_output_optimized.pkl", "smpl_output_romp.pkl"):
        path = root / name
        if path.is_file():
            try:
                raw = joblib.load(path)
            except Exception as exc:  # a bad pickle raises anything
                problems.add(path, "", f"not a readable joblib pickle ({type(exc).__name__}: {exc})")
                return None, path
            if not isinstance(raw, dict) or len(raw) != 1 or not isinstance(next(iter(raw.values())), dict):
                problems.add(path, "", "expected {person id: {'pose': …, 'betas': …}} with one person")
                return None, path
            return next(iter(raw.values())), path
    problems.add(root / "smpl_output_optimized.pkl", "", "file is missing (nor smpl_output_romp.pkl)")
    return None, root / "smpl_output_optimized.pkl"


def read_neuman(root: str | Path, *, fps: float = 30.0, priors: Priors | None = None) -> Subject:
    """Read and validate a NeuMan scene folder (see the module docstring for the layout)."""
    root = Path(root)
    problems = Problems(root)
    cameras = read_cameras_txt(root / "sparse" / "cameras.txt", problems)
    entries = read_images_txt(root / "sparse" / "images.txt", problems)
    problems.raise_if_any()
    entries = sorted(entries, key=lambda e: e.name)  # NeuMan orders frames as a video, by name
    if not entries:
        problems.add(root / "sparse" / "images.txt", "", "lists no image")
    unknown = sorted({e.camera_id for e in entries} - set(cameras))
    if unknown:
        problems.add(root / "sparse" / "images.txt", "CAMERA_ID", f"cameras {unknown} are not in cameras.txt")
    sizes = {(c.width, c.height) for c in cameras.values()}
    if len(sizes) > 1:
        problems.add(root / "sparse" / "cameras.txt", "", f"cameras of different sizes {sorted(sizes)}")
    problems.raise_if_any()
    names = [e.name for e in entries]
    stems = [Path(n).stem for n in names]
    size = sizes.pop()
    n = len(names)
    Ks = np.stack([cameras[e.camera_id].K for e in entries])
    viewmats = np.stack([e.viewmat for e in entries])
    check_cameras(Ks, viewmats, n, problems, root / "sparse" / "images.txt")

    w, h = size
    images = np.zeros((n, h, w, 3), np.uint8)
    masks = np.zeros((n, h, w), bool)
    for i, name in enumerate(names):
        image = read_image(root / "images" / name, problems, "image", channels=3, size=size, drop_alpha=True)
        if image is not None:
            images[i] = image
        mask_path = find_file(root / "segmentations", name, (".npy",)) or root / "segmentations" / name
        mask = read_mask(mask_path, problems, "mask", size=size, invert=True)
        if mask is not None:
            if not mask.any():
                problems.add(mask_path, "mask", "no person pixel (NeuMan masks mark the person with 0)")
            masks[i] = mask

    smpl, smpl_path = _read_smpl(root, problems)
    poses: dict[str, np.ndarray] = {}
    if smpl is not None:
        try:
            frame_ids = [int(stem) for stem in stems]
        except ValueError:
            problems.add(root / "images", "", "NeuMan image names must be frame numbers (e.g. 00012.png)")
            frame_ids = []
        pose, betas = np.asarray(smpl.get("pose", []), np.float64), np.asarray(smpl.get("betas", []), np.float64)
        if pose.ndim > 2 and betas.ndim > 2:  # ROMP dumps keep a singleton person axis
            pose, betas = pose.reshape(pose.shape[0], -1), betas.reshape(betas.shape[0], -1)
        if pose.ndim != 2 or pose.shape[1] != 72 or betas.ndim != 2 or betas.shape[0] != pose.shape[0]:
            problems.add(smpl_path, "pose/betas", f"expected pose [F, 72] and betas [F, B], got "
                         f"{list(pose.shape)} and {list(betas.shape)}")  # fmt: skip
        elif frame_ids:
            missing = [i for i in frame_ids if not 0 <= i < pose.shape[0]]
            if missing:
                problems.add(
                    smpl_path, "pose", f"no parameters for frames {missing[:10]} ({pose.shape[0]} frames given)"
                )
            else:
                poses = {
                    "global_orient": pose[frame_ids, :3],
                    "body_pose": pose[frame_ids, 3:],
                    "betas": betas[frame_ids],
                }
    align_path = root / "alignments.npy"
    if not align_path.is_file():
        problems.add(align_path, "", "file is missing")
    else:
        try:
            align = np.load(align_path, allow_pickle=True).item()
        except Exception as exc:  # a bad pickle raises anything
            problems.add(align_path, "", f"expected a pickled dict of image name → [4, 3] ({exc})")
            align = None
        if isinstance(align, dict):
            transforms = np.tile(np.eye(4), (n, 1, 1))
            for i, name in enumerate(names):
                a = np.asarray(align.get(name, np.zeros(0)), np.float64)
                if a.shape != (4, 3) or not np.isfinite(a).all():
                    problems.add(align_path, name, f"expected a finite [4, 3] alignment, got shape {list(a.shape)}")
                else:
                    transforms[i, :3, :] = a.T
            poses["body_to_world"] = transforms
    if poses:
        check_poses(poses, n, problems, smpl_path)

    splits: dict[str, np.ndarray] = {}
    position = {name: i for i, name in enumerate(names)}
    for split in ("train", "val", "test"):
        path = root / f"{split}_split.txt"
        if path.is_file():
            members = _read_split(path)
            unknown = [m for m in members if m not in position]
            if unknown:
                problems.add(path, "", f"unknown images {unknown[:10]}")
            splits[split] = np.array([position[m] for m in members if m in position], np.int64)
    if not splits:
        splits["train"] = np.arange(n)
    elif set(splits.get("train", [])) & set(splits.get("test", [])):
        problems.add(root / "test_split.txt", "", "shares images with train_split.txt")

    return assemble_subject(
        name=root.name,
        source="neuman",
        root=root,
        fps=fps,
        stems=stems,
        views={"images": images, "masks": masks, "Ks": Ks, "viewmats": viewmats},
        poses=poses,
        # Without poses a problem was recorded, and assemble_subject raises it.
        body=Body("smpl", {"betas": torch.from_numpy(poses["betas"].mean(0))} if poses else {}),
        splits=splits,
        priors=priors or Priors.find(root),
        problems=problems,
        metadata={"smpl_file": smpl_path.name},
    )

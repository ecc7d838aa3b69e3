"""X-Humans (Shen et al., X-Avatar, CVPR 2023): one take (sequence) of a subject, as released.

Layout (``subject/`` holds ``gender.txt`` and ``mean_shape_smplx.npy``; a take is
``subject/{train,test}/TakeN/``)::

    render/image/color_000001.png …   frames rendered from the textured scans
    render/depth/depth_000001.tiff …  rendered depth (float); the background holds the largest value
    render/cameras.npz                intrinsic [3, 3], extrinsic [N, 4, 4] (world→camera, one per frame,
                                      in the sorted order of the images)
    SMPLX/mesh-f00001_smplx.pkl …     SMPL-X parameters per frame: global_orient (3), transl (3),
                                      body_pose (63), left/right_hand_pose (45), jaw/leye/reye_pose (3),
                                      expression (10), betas (10)

X-Humans has no mask files: the person mask is where the rendered depth is below the background
value, and the depth itself is kept as ground truth (metres). Frames and SMPL-X files are matched
by frame number. The take's folder (``train`` or ``test``) names its split; ``body.shape["betas"]``
comes from ``mean_shape_smplx.npy`` when present (the dataset's advice), else from the first frame.
"""

from __future__ import annotations

import pickle
import re
from pathlib import Path

import cv2
import numpy as np
import torch

from .assemble import assemble_subject
from .errors import Problems
from .files import read_image
from .monocloth_reader import read_npz
from .priors import Priors
from .subject import Body, Subject
from .validate import check_cameras, check_poses

SMPLX_KEYS = {
    "global_orient": 3,
    "transl": 3,
    "body_pose": 63,
    "left_hand_pose": 45,
    "right_hand_pose": 45,
    "jaw_pose": 3,
    "leye_pose": 3,
    "reye_pose": 3,
    "expression": 10,
}


def _numbered(folder: Path, pattern: str) -> dict[int, Path]:
    out = {}
    for path in folder.glob("*"):
        m = re.fullmatch(pattern, path.name)
        if m:
            out[int(m.group(1))] = path
    return out


def read_xhumans(root: str | Path, *, fps: float = 30.0, priors: Priors | None = None) -> Subject:
    """Read and validate one X-Humans take folder (see the module docstring for the layout)."""
    root = Path(root)
    problems = Problems(root)
    images_by_frame = _numbered(root / "render" / "image", r"color_(\d+)\.png")
    depth_by_frame = _numbered(root / "render" / "depth", r"depth_(\d+)\.tiff?")
    smplx_by_frame = _numbered(root / "SMPLX", r"mesh-f(\d+)_smplx\.pkl")
    cams = read_npz(root / "render" / "cameras.npz", problems, ("intrinsic", "extrinsic"))
    if not images_by_frame:
        problems.add(root / "render" / "image", "", "no color_XXXXXX.png frame found")
    problems.raise_if_any()
    numbers = sorted(images_by_frame)
    n = len(numbers)
    for name, table in (
        ("render/depth/depth_%06d.tiff", depth_by_frame),
        ("SMPLX/mesh-f%05d_smplx.pkl", smplx_by_frame),
    ):
        missing = [k for k in numbers if k not in table]
        if missing:
            problems.add(root / (name % missing[0]), "", f"missing for {len(missing)} frame(s), first {missing[:5]}")
    extrinsic = cams["extrinsic"].astype(np.float64)
    Ks = (
        np.tile(cams["intrinsic"].astype(np.float64), (n, 1, 1))
        if cams["intrinsic"].shape == (3, 3)
        else cams["intrinsic"]
    )
    check_cameras(Ks, extrinsic, n, problems, root / "render" / "cameras.npz")
    problems.raise_if_any()

    first = read_image(images_by_frame[numbers[0]], problems, "image", channels=3, drop_alpha=True)
    problems.raise_if_any()
    h, w = first.shape[:2]
    images = np.zeros((n, h, w, 3), np.uint8)
    masks = np.zeros((n, h, w), bool)
    depths = np.zeros((n, h, w), np.float32)
    poses = {k: np.zeros((n, d), np.float64) for k, d in SMPLX_KEYS.items()}
    first_betas = None
    for i, number in enumerate(numbers):
        image = read_image(images_by_frame[number], problems, "image", channels=3, size=(w, h), drop_alpha=True)
        if image is not None:
            images[i] = image
        depth_path = depth_by_frame[number]
        depth = cv2.imread(str(depth_path), cv2.IMREAD_UNCHANGED)
        if depth is None or depth.ndim != 2 or depth.shape != (h, w) or not np.issubdtype(depth.dtype, np.floating):
            problems.add(depth_path, "depth", f"expected a readable {w}×{h} float depth image")
        else:
            person = np.isfinite(depth) & (depth > 0) & (depth < depth[np.isfinite(depth)].max())
            masks[i] = person
            depths[i] = np.where(person, depth, 0.0)
        path = smplx_by_frame[number]
        try:
            with open(path, "rb") as f:
                params = pickle.load(f, encoding="latin1")
        except Exception as exc:  # a bad pickle raises anything
            problems.add(path, "", f"not a readable pickle ({type(exc).__name__}: {exc})")
            continue
        for key, d in SMPLX_KEYS.items():
            value = (
                np.asarray(params.get(key, np.zeros(0)), np.float64).reshape(-1) if isinstance(params, dict) else None
            )
            if value is None or value.size != d:
                problems.add(path, key, f"expected {d} values, got {0 if value is None else value.size}")
            else:
                poses[key][i] = value
        if first_betas is None and isinstance(params, dict) and "betas" in params:
            first_betas = np.asarray(params["betas"], np.float64).reshape(-1)
    check_poses(poses, n, problems, root / "SMPLX")

    subject_dir = root.parent.parent
    mean_shape = subject_dir / "mean_shape_smplx.npy"
    betas = np.load(mean_shape).astype(np.float64).reshape(-1) if mean_shape.is_file() else first_betas
    if betas is None or not np.isfinite(betas).all():
        problems.add(mean_shape, "betas", "no finite SMPL-X betas (neither mean_shape_smplx.npy nor in the pickles)")
    gender_file = subject_dir / "gender.txt"
    gender = gender_file.read_text().strip() if gender_file.is_file() else "neutral"
    stems = [images_by_frame[k].stem for k in numbers]
    split = root.parent.name if root.parent.name in ("train", "test") else "train"
    return assemble_subject(
        name=f"{subject_dir.name}-{root.name}",
        source="xhumans",
        root=root,
        fps=fps,
        stems=stems,
        views={"images": images, "masks": masks, "Ks": Ks, "viewmats": extrinsic},
        poses=poses,
        # Without finite betas a problem was recorded, and assemble_subject raises it.
        body=Body(
            "smplx",
            {} if betas is None else {"betas": torch.from_numpy(betas)},
            gender=gender if gender in ("male", "female") else "neutral",
        ),
        splits={split: np.arange(n)},
        priors=priors or Priors.find(root),
        problems=problems,
        ground_truth={"depths": (depths, "ground truth (rendered from the X-Humans scan)")},
    )

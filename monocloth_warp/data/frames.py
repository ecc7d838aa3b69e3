"""A plain folder of the user's own frames, masks and (optionally) poses and cameras.

Layout::

    images/<stem>.png|jpg|jpeg   frames, sorted by name (all of one size)
    masks/<stem>.png|npy         person masks (white / 1 = person), one per frame
    poses.npz                    optional: per-frame body parameters, every array [N, ...] float;
                                 an optional string array ``body_model`` names the model ("smpl", …)
    cameras.npz                  optional: K [3, 3] or [N, 3, 3], viewmats [4, 4] or [N, 4, 4]
                                 (world→camera, OpenCV); without it pass ``fov_deg`` (vertical field
                                 of view, degrees) or ``focal_px`` (focal length, pixels): a centred
                                 camera with square pixels at the world origin, looking down +z
    splits.json                  optional: {"train": [stems], "test": [stems], …}; default all train
    priors/{depth,normals,parsing}/   optional estimator outputs (see ``monocloth_warp.data.priors``)
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .assemble import assemble_subject
from .cameras import intrinsics_from_focal, intrinsics_from_fov
from .errors import Problems
from .files import find_file, read_image, read_mask
from .monocloth_reader import read_npz
from .priors import Priors
from .subject import Body, Subject
from .validate import check_cameras, check_poses, split_indices

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg")


def read_frames(
    root: str | Path,
    *,
    fps: float = 30.0,
    fov_deg: float | None = None,
    focal_px: float | None = None,
    priors: Priors | None = None,
) -> Subject:
    """Read and validate a folder of user frames (see the module docstring for the layout).

    ``fov_deg`` or ``focal_px`` (one of them) gives the camera of a folder without cameras.npz.
    """
    root = Path(root)
    problems = Problems(root)
    paths = sorted(p for p in (root / "images").glob("*") if p.suffix.lower() in IMAGE_EXTENSIONS)
    if not paths:
        problems.add(root / "images", "", f"no frame found (expected {', '.join(IMAGE_EXTENSIONS)} files)")
    problems.raise_if_any()
    n = len(paths)
    stems = [p.stem for p in paths]
    if len(set(stems)) != n:
        problems.add(root / "images", "", "two frames share a name stem (e.g. a.png and a.jpg)")
    first = read_image(paths[0], problems, "image", channels=3, drop_alpha=True)
    problems.raise_if_any()
    h, w = first.shape[:2]

    cam_file = root / "cameras.npz"
    if cam_file.is_file():
        cams = read_npz(cam_file, problems, ("K",)) or {}
        K = np.asarray(cams.get("K", np.eye(3)), np.float64)
        viewmats = np.asarray(cams.get("viewmats", np.eye(4)), np.float64)
    elif fov_deg is not None or focal_px is not None:
        K = intrinsics_from_fov(fov_deg, w, h) if focal_px is None else intrinsics_from_focal(focal_px, w, h)
        K, viewmats = K.numpy(), np.eye(4)
    else:
        problems.add(cam_file, "", "file is missing: give cameras.npz or pass fov_deg or focal_px (--fov, --focal)")
        problems.raise_if_any()
    Ks = np.tile(K, (n, 1, 1)) if K.shape == (3, 3) else K
    viewmats = np.tile(viewmats, (n, 1, 1)) if viewmats.shape == (4, 4) else viewmats
    check_cameras(Ks, viewmats, n, problems, cam_file)

    images = np.zeros((n, h, w, 3), np.uint8)
    masks = np.zeros((n, h, w), bool)
    for i, (path, stem) in enumerate(zip(paths, stems, strict=True)):
        image = read_image(path, problems, "image", channels=3, size=(w, h), drop_alpha=True)
        if image is not None:
            images[i] = image
        mask_path = find_file(root / "masks", stem, (".png", ".npy"))
        if mask_path is None:
            problems.add(root / "masks" / f"{stem}.png", "mask", "file is missing (looked for .png and .npy)")
            continue
        mask = read_mask(mask_path, problems, "mask", size=(w, h))
        if mask is not None:
            masks[i] = mask

    poses: dict[str, np.ndarray] = {}
    model = "unknown"
    if (root / "poses.npz").is_file():
        poses = read_npz(root / "poses.npz", problems) or {}
        if "body_model" in poses:
            model = str(poses.pop("body_model").reshape(-1)[0])
        check_poses(poses, n, problems, root / "poses.npz")
    splits_doc = {"train": stems}
    if (root / "splits.json").is_file():
        try:
            splits_doc = json.loads((root / "splits.json").read_text())
            if not isinstance(splits_doc, dict) or not all(isinstance(v, list) for v in splits_doc.values()):
                raise ValueError("expected an object of split name → list of frame stems")
        except ValueError as exc:
            problems.add(root / "splits.json", "", str(exc))
            splits_doc = {}
    splits = split_indices(splits_doc, stems, problems, root / "splits.json")

    return assemble_subject(
        name=root.name,
        source="frames",
        root=root,
        fps=fps,
        stems=stems,
        views={"images": images, "masks": masks, "Ks": Ks, "viewmats": viewmats},
        poses={k: np.asarray(v, np.float64) for k, v in poses.items()},
        body=Body(model),
        splits=splits,
        priors=priors or Priors.find(root),
        problems=problems,
    )

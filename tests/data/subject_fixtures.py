"""Tiny datasets in every supported layout, written into temporary folders by the tests."""

from __future__ import annotations

import pickle
from pathlib import Path

import cv2
import joblib
import numpy as np
import torch

from monocloth_warp.data import Body, MeshSequence, Subject, Views

W, H = 24, 16


def png(path: Path, image: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    if image.ndim == 3:
        image = image[:, :, ::-1]
    assert cv2.imwrite(str(path), np.ascontiguousarray(image))


def person(rng: np.random.Generator) -> np.ndarray:
    """[H, W] bool: a random box, never empty."""
    mask = np.zeros((H, W), bool)
    y0, x0 = rng.integers(0, H // 2), rng.integers(0, W // 2)
    mask[y0 : y0 + H // 2, x0 : x0 + W // 2] = True
    return mask


def memory_subject(n: int = 4, seed: int = 0, novel: bool = True, meshes: bool = True) -> Subject:
    """An in-memory subject with every channel, novel views and meshes."""
    g = torch.Generator().manual_seed(seed)
    rng = np.random.default_rng(seed)
    masks = torch.from_numpy(np.stack([person(rng) for _ in range(n)]))
    normals = torch.randn(n, H, W, 3, generator=g)
    normals = normals / normals.norm(dim=-1, keepdim=True) * masks[..., None]
    depths = (1.0 + 2.0 * torch.rand(n, H, W, generator=g)) * masks
    labels = (torch.randint(1, 5, (n, H, W), generator=g) * masks).to(torch.uint8)
    Ks = torch.tensor([[20.0, 0, W / 2], [0, 21.0, H / 2], [0, 0, 1]], dtype=torch.float64).repeat(n, 1, 1)
    viewmats = torch.eye(4, dtype=torch.float64).repeat(n, 1, 1)
    viewmats[:, 2, 3] = 3.0
    viewmats[:, 0, 3] = torch.linspace(-0.2, 0.2, n, dtype=torch.float64)
    frames = Views(
        names=tuple(f"{i:04d}" for i in range(n)),
        frame_index=torch.arange(n),
        images=torch.randint(0, 256, (n, H, W, 3), dtype=torch.uint8, generator=g),
        masks=masks,
        Ks=Ks,
        viewmats=viewmats,
        labels=labels,
        normals=normals.float(),
        depths=depths.float(),
    )
    novel_views = None
    if novel:
        pick = [n - 1, n - 1, n - 1, n - 1]
        nv = frames.select(list(range(4)))
        novel_views = Views(
            names=tuple(f"{n - 1:04d}_v{k:02d}" for k in range(4)),
            frame_index=torch.tensor(pick),
            images=nv.images,
            masks=nv.masks,
            Ks=nv.Ks,
            viewmats=nv.viewmats,
            labels=nv.labels,
            normals=nv.normals,
            depths=nv.depths,
        )
    mesh_seq = {}
    if meshes:
        faces = torch.tensor([[0, 1, 2], [0, 2, 3]])
        mesh_seq = {
            "body": MeshSequence("body", torch.randn(n, 4, 3, generator=g), faces),
            "garment": MeshSequence("full_garment", torch.randn(n, 4, 3, generator=g), faces),
        }
    return Subject(
        name="memory",
        source="memory",
        root=None,
        fps=25.0,
        frames=frames,
        poses={
            "global_orient": torch.randn(n, 3, dtype=torch.float64, generator=g),
            "body_pose": torch.randn(n, 5, 3, dtype=torch.float64, generator=g),
        },
        body=Body("smpl", {"betas": torch.linspace(-1, 1, 10, dtype=torch.float64)}, gender="female"),
        splits={"train": torch.arange(n - 1), "test": torch.tensor([n - 1])},
        novel_views=novel_views,
        meshes=mesh_seq,
        metadata={"note": "fixture"},
    )


def quat_wxyz(rot: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(rot).as_quat()
    return np.array([w, x, y, z])


def neuman_scene(root: Path, n: int = 5, seed: int = 0) -> dict:
    """A NeuMan scene: images, inverted segmentations, COLMAP text, SMPL pickle, alignments, splits."""
    rng = np.random.default_rng(seed)
    names = [f"{i:05d}.png" for i in range(n)]
    masks = []
    for name in names:
        png(root / "images" / name, rng.integers(0, 256, (H, W, 3), dtype=np.uint8))
        mask = person(rng)
        masks.append(mask)
        png(root / "segmentations" / name, np.where(mask, 0, 255).astype(np.uint8))
    (root / "sparse").mkdir(parents=True, exist_ok=True)
    (root / "sparse" / "cameras.txt").write_text(f"# Camera list\n1 PINHOLE {W} {H} 30.0 31.0 12.5 8.25\n")
    viewmats = []
    lines = ["# Image list with two lines of data per image:"]
    for i, name in enumerate(reversed(names)):  # out of order: the reader sorts by name
        angle = 0.1 * (n - 1 - i)
        rot = np.array([[np.cos(angle), 0, np.sin(angle)], [0, 1, 0], [-np.sin(angle), 0, np.cos(angle)]])
        t = np.array([0.1, -0.2, 3.0 + i])
        q = quat_wxyz(rot)
        lines.append(f"{i + 1} {' '.join(map(str, q))} {' '.join(map(str, t))} 1 {name}")
        lines.append("" if i % 2 else "10.0 12.0 -1 11.0 3.0 -1")
        vm = np.eye(4)
        vm[:3, :3], vm[:3, 3] = rot, t
        viewmats.append(vm)
    (root / "sparse" / "images.txt").write_text("\n".join(lines) + "\n")
    pose = rng.normal(size=(n, 72)).astype(np.float32)
    betas = rng.normal(size=(n, 10)).astype(np.float32)
    joblib.dump({1: {"pose": list(pose), "betas": list(betas)}}, root / "smpl_output_optimized.pkl")
    align = {name: rng.normal(size=(4, 3)) for name in names}
    np.save(root / "alignments.npy", align, allow_pickle=True)
    (root / "train_split.txt").write_text("\n".join(names[:3]) + "\n")
    (root / "val_split.txt").write_text(names[3] + "\n")
    (root / "test_split.txt").write_text(names[4] + "\n")
    return {"names": names, "masks": np.stack(masks), "viewmats": np.stack(viewmats[::-1]), "pose": pose,
            "betas": betas, "align": align}  # fmt: skip


def peoplesnapshot_subject(root: Path, n: int = 6, seed: int = 0, thetas: bool = True) -> dict:
    """A PeopleSnapshot subject in InstantAvatar's layout."""
    rng = np.random.default_rng(seed)
    K = np.array([[30.0, 0, 12.0], [0, 30.0, 8.0], [0, 0, 1]])
    ext = np.eye(4)
    ext[:3, 3] = (0.0, 0.3, 2.5)
    root.mkdir(parents=True, exist_ok=True)
    np.savez(root / "cameras.npz", intrinsic=K, extrinsic=ext, height=H, width=W)
    masks = []
    for i in range(n):
        png(root / "images" / f"image_{i:04d}.png", rng.integers(0, 256, (H, W, 3), dtype=np.uint8))
        mask = person(rng)
        masks.append(mask)
        (root / "masks").mkdir(exist_ok=True)
        np.save(root / "masks" / f"mask_{i:04d}.npy", mask.astype(np.uint8))
    poses = {"betas": rng.normal(size=(1, 10)).astype(np.float32), "transl": rng.normal(size=(n, 3)).astype(np.float32)}
    full = rng.normal(size=(n, 72)).astype(np.float32)
    if thetas:
        poses["thetas"] = full
    else:
        poses["global_orient"], poses["body_pose"] = full[:, :3], full[:, 3:]
    np.savez(root / "poses.npz", **poses)
    return {"K": K, "ext": ext, "masks": np.stack(masks), "thetas": full, **poses}


def xhumans_take(subject_dir: Path, n: int = 4, seed: int = 0) -> tuple[Path, dict]:
    """An X-Humans take ``subject_dir/train/Take1`` with images, depth TIFFs, cameras and SMPL-X pickles."""
    rng = np.random.default_rng(seed)
    take = subject_dir / "train" / "Take1"
    subject_dir.mkdir(parents=True, exist_ok=True)
    (subject_dir / "gender.txt").write_text("female\n")
    mean_shape = rng.normal(size=10)
    np.save(subject_dir / "mean_shape_smplx.npy", mean_shape)
    extrinsic = np.tile(np.eye(4), (n, 1, 1))
    extrinsic[:, 2, 3] = np.linspace(2.0, 2.5, n)
    (take / "render" / "depth").mkdir(parents=True, exist_ok=True)
    (take / "SMPLX").mkdir(parents=True, exist_ok=True)
    intrinsic = np.array([[30.0, 0, 12], [0, 30, 8], [0, 0, 1]])
    np.savez(take / "render" / "cameras.npz", intrinsic=intrinsic, extrinsic=extrinsic)
    masks, params = [], []
    for i in range(1, n + 1):
        png(take / "render" / "image" / f"color_{i:06d}.png", rng.integers(0, 256, (H, W, 3), dtype=np.uint8))
        mask = person(rng)
        masks.append(mask)
        depth = np.where(mask, 2.0 + rng.uniform(0, 0.3, (H, W)), 10.0).astype(np.float32)
        assert cv2.imwrite(str(take / "render" / "depth" / f"depth_{i:06d}.tiff"), depth)
        p = {k: rng.normal(size=(1, d)).astype(np.float32) for k, d in
             (("global_orient", 3), ("transl", 3), ("body_pose", 63), ("left_hand_pose", 45), ("right_hand_pose", 45),
              ("jaw_pose", 3), ("leye_pose", 3), ("reye_pose", 3), ("expression", 10), ("betas", 10))}  # fmt: skip
        params.append(p)
        with open(take / "SMPLX" / f"mesh-f{i:05d}_smplx.pkl", "wb") as f:
            pickle.dump(p, f)
    return take, {"masks": np.stack(masks), "params": params, "mean_shape": mean_shape, "extrinsic": extrinsic}


def frames_folder(root: Path, n: int = 3, seed: int = 0, jpg: bool = False) -> dict:
    """A plain folder of frames, masks and poses (no cameras: pass fov_deg)."""
    rng = np.random.default_rng(seed)
    masks = []
    for i in range(n):
        image = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
        if jpg:
            (root / "images").mkdir(parents=True, exist_ok=True)
            assert cv2.imwrite(str(root / "images" / f"f{i:03d}.jpg"), image)
        else:
            png(root / "images" / f"f{i:03d}.png", image)
        mask = person(rng)
        masks.append(mask)
        png(root / "masks" / f"f{i:03d}.png", np.where(mask, 255, 0).astype(np.uint8))
    np.savez(root / "poses.npz", body_pose=rng.normal(size=(n, 69)), body_model=np.array("smpl"))
    return {"masks": np.stack(masks), "stems": [f"f{i:03d}" for i in range(n)]}


def peoplesnapshot_original(
    root: Path,
    n: int = 6,
    seed: int = 0,
    *,
    distortion: tuple[float, ...] = (0.0,) * 5,
    counts: tuple[int, int, int] | None = None,
    consensus: bool = True,
) -> dict:
    """A subject of PeopleSnapshot's original release: ``<name>.mp4`` (written with imageio), masks.hdf5 and
    reconstructed_poses.hdf5 (h5py), camera.pkl and consensus.pkl (protocol-2 pickles, read with latin1).
    ``counts`` gives the video's, the masks' and the poses' frame counts where they should differ from ``n``."""
    import h5py
    import imageio.v2 as imageio

    rng = np.random.default_rng(seed)
    video_n, mask_n, pose_n = counts or (n, n, n)
    root.mkdir(parents=True, exist_ok=True)
    yy, xx = np.mgrid[0:H, 0:W]
    frames = [  # smooth, so that H.264 keeps them close and undistortion has something to move
        np.stack([(xx * 10 + 20 * i) % 256, yy * 15, (xx + yy) * 6], -1).astype(np.uint8) for i in range(video_n)
    ]
    imageio.mimwrite(root / f"{root.name}.mp4", frames, fps=25, macro_block_size=1, quality=10)
    masks = np.stack([person(rng) for _ in range(mask_n)]).astype(np.uint8)
    with h5py.File(root / "masks.hdf5", "w") as f:
        f.create_dataset("masks", data=masks)
    pose = rng.normal(size=(pose_n, 72))
    trans = rng.normal(size=(pose_n, 3))
    betas = rng.normal(size=10)
    with h5py.File(root / "reconstructed_poses.hdf5", "w") as f:
        f.create_dataset("pose", data=pose)
        f.create_dataset("trans", data=trans)
        f.create_dataset("betas", data=betas)
    camera = {
        "camera_f": np.array([30.0, 31.0]),
        "camera_c": np.array([12.2, 7.9]),
        "camera_k": np.array(distortion, np.float64),
        "camera_rt": np.array([0.05, -0.1, 0.02]),
        "camera_t": np.array([0.1, 0.2, 2.5]),
        "width": W,
        "height": H,
    }
    with open(root / "camera.pkl", "wb") as f:
        pickle.dump(camera, f, protocol=2)
    consensus_betas = rng.normal(size=10)
    if consensus:
        with open(root / "consensus.pkl", "wb") as f:
            pickle.dump({"betas": consensus_betas, "v_personal": np.zeros((6890, 3))}, f, protocol=2)
    return {"masks": masks, "pose": pose, "trans": trans, "betas": betas, "camera": camera,
            "consensus_betas": consensus_betas}  # fmt: skip

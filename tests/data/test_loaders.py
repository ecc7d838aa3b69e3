"""Loaders of public dataset layouts and user folders, on tiny fixtures, with their bad inputs."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import torch
from subject_fixtures import H, W, frames_folder, neuman_scene, peoplesnapshot_subject, png, xhumans_take

from monocloth_warp.data import Priors, SubjectError, detect_format, load_subject


def _problems(path, **kw) -> list[str]:
    with pytest.raises(SubjectError) as info:
        load_subject(path, **kw)
    return [str(p) for p in info.value.problems]


# --- NeuMan -----------------------------------------------------------------------------------


def test_neuman(tmp_path):
    truth = neuman_scene(tmp_path / "bike")
    assert detect_format(tmp_path / "bike") == "neuman"
    s = load_subject(tmp_path / "bike")
    assert s.source == "neuman" and s.frame_names == tuple(n[:-4] for n in truth["names"])
    assert torch.equal(s.frames.masks, torch.from_numpy(truth["masks"]))  # human = 0 inverted back
    assert torch.allclose(s.frames.viewmats, torch.from_numpy(truth["viewmats"]), atol=1e-9)
    K = torch.tensor([[30.0, 0, 12.5], [0, 31.0, 8.25], [0, 0, 1]], dtype=torch.float64)
    assert torch.allclose(s.frames.Ks[0], K)
    assert torch.allclose(s.poses["body_pose"], torch.from_numpy(truth["pose"][:, 3:]).double())
    assert torch.allclose(s.poses["global_orient"], torch.from_numpy(truth["pose"][:, :3]).double())
    align = truth["align"]["00002.png"]
    assert torch.allclose(s.poses["body_to_world"][2, :3], torch.from_numpy(align.T))
    assert torch.allclose(s.body.shape["betas"], torch.from_numpy(truth["betas"]).double().mean(0))
    assert {k: v.tolist() for k, v in s.splits.items()} == {"train": [0, 1, 2], "val": [3], "test": [4]}


def test_neuman_bad_inputs(tmp_path):
    root = tmp_path / "bike"
    neuman_scene(root)
    (root / "segmentations" / "00001.png").unlink()
    png(root / "segmentations" / "00003.png", np.full((H, W), 255, np.uint8))
    import joblib

    raw = joblib.load(root / "smpl_output_optimized.pkl")
    raw[1]["pose"][2][5] = np.nan
    joblib.dump(raw, root / "smpl_output_optimized.pkl")
    found = _problems(root)
    assert "segmentations/00001.png [mask]: file is missing" in found
    assert "segmentations/00003.png [mask]: no person pixel (NeuMan masks mark the person with 0)" in found
    assert "smpl_output_optimized.pkl [body_pose]: NaN or infinite values in frames [2]" in found


def test_neuman_distorted_camera(tmp_path):
    root = tmp_path / "bike"
    neuman_scene(root)
    (root / "sparse" / "cameras.txt").write_text(f"1 OPENCV {W} {H} 30 30 12 8 0.1 0 0 0\n")
    want = "sparse/cameras.txt [camera line 1]: OPENCV camera with non-zero distortion: undistort the images first"
    assert want in _problems(root)


# --- PeopleSnapshot ---------------------------------------------------------------------------


@pytest.mark.parametrize("thetas", [True, False])
def test_peoplesnapshot(tmp_path, thetas):
    truth = peoplesnapshot_subject(tmp_path / "someone", thetas=thetas)
    s = load_subject(tmp_path / "someone", format="peoplesnapshot")
    assert s.source == "peoplesnapshot" and len(s) == 6
    assert torch.equal(s.frames.masks, torch.from_numpy(truth["masks"]))
    assert torch.equal(s.frames.Ks[3], torch.from_numpy(truth["K"]))
    assert torch.equal(s.frames.viewmats[5], torch.from_numpy(truth["ext"]))
    assert torch.allclose(s.poses["global_orient"], torch.from_numpy(truth["thetas"][:, :3]).double())
    assert torch.allclose(s.poses["body_pose"], torch.from_numpy(truth["thetas"][:, 3:]).double())
    assert torch.allclose(s.poses["transl"], torch.from_numpy(truth["transl"]).double())
    assert s.body.shape["betas"].shape == (10,) and s.splits["train"].tolist() == list(range(6))


def test_peoplesnapshot_standard_split_and_refined_poses(tmp_path):
    root = tmp_path / "female-4-casual"
    peoplesnapshot_subject(root, n=12)
    refined = np.full((3, 72), 0.5, np.float32)  # train frames 0, 4, 8
    (root / "poses").mkdir()
    np.savez(root / "poses" / "anim_nerf_train.npz", thetas=refined, transl=np.zeros((3, 3)), betas=np.zeros((1, 10)))
    s = load_subject(root)
    assert s.splits["train"].tolist() == [0, 4, 8] and s.splits["test"].tolist() == []
    assert s.body.gender == "female"
    assert torch.all(s.poses["body_pose"][[0, 4, 8]] == 0.5) and not torch.all(s.poses["body_pose"][1] == 0.5)


def test_peoplesnapshot_bad_inputs(tmp_path):
    root = tmp_path / "p"
    peoplesnapshot_subject(root)
    (root / "masks" / "mask_0002.npy").unlink()
    poses = dict(np.load(root / "poses.npz"))
    poses["transl"] = poses["transl"][:5]
    np.savez(root / "poses.npz", **poses)
    found = _problems(root)
    assert "masks: 5 masks for 6 frames" in found
    assert "masks/mask_0002.npy [mask]: no mask for image_0002.png" in found
    assert "poses.npz [transl]: expected one entry per frame (6), got shape [5, 3]" in found


# --- X-Humans ---------------------------------------------------------------------------------


def test_xhumans(tmp_path):
    take, truth = xhumans_take(tmp_path / "00036")
    assert detect_format(take) == "xhumans"
    s = load_subject(take)
    assert s.name == "00036-Take1" and s.body.model == "smplx" and s.body.gender == "female"
    assert torch.equal(s.frames.masks, torch.from_numpy(truth["masks"]))
    assert torch.allclose(s.body.shape["betas"], torch.from_numpy(truth["mean_shape"]))
    hand = torch.from_numpy(truth["params"][1]["left_hand_pose"][0]).double()
    assert torch.allclose(s.poses["left_hand_pose"][1], hand)
    assert s.poses["expression"].shape == (4, 10) and s.splits == {"train": s.splits["train"]}
    assert (s.frames.depths[~s.frames.masks] == 0).all() and (s.frames.depths[s.frames.masks] >= 2.0).all()
    assert torch.equal(s.frames.viewmats, torch.from_numpy(truth["extrinsic"]))


def test_xhumans_bad_inputs(tmp_path):
    take, _ = xhumans_take(tmp_path / "00036")
    (take / "SMPLX" / "mesh-f00002_smplx.pkl").unlink()
    (take / "SMPLX" / "mesh-f00003_smplx.pkl").write_bytes(b"garbage")
    found = _problems(take)
    assert "SMPLX/mesh-f00002_smplx.pkl: missing for 1 frame(s), first [2]" in found
    np.savez(take / "render" / "cameras.npz", intrinsic=np.eye(3), extrinsic=np.tile(np.eye(4), (3, 1, 1)))
    assert any("[viewmats]: expected shape [4, 4, 4] (one per frame), got [3, 4, 4]" in p for p in _problems(take))


# --- a folder of frames, with priors ----------------------------------------------------------


def test_frames_folder_with_priors(tmp_path):
    root = tmp_path / "mine"
    truth = frames_folder(root, jpg=True)
    rng = np.random.default_rng(1)
    (root / "priors" / "depth").mkdir(parents=True)
    depth = rng.uniform(0.5, 2, (3, H, W)).astype(np.float32)
    for stem, d in zip(truth["stems"], depth, strict=True):
        np.save(root / "priors" / "depth" / f"{stem}.npy", d)
    normal_gl = np.zeros((H, W, 3))
    normal_gl[..., 2] = 1.0  # OpenGL: facing the camera is +z
    for stem in truth["stems"]:
        png(root / "priors" / "normals" / f"{stem}.png", np.round((normal_gl + 1) / 2 * 255).astype(np.uint8))
    lip = np.zeros((H, W), np.uint8)
    lip[:4], lip[4:8], lip[8:12] = 5, 9, 13  # upper clothes, pants, face
    for stem in truth["stems"]:
        png(root / "priors" / "parsing" / f"{stem}.png", lip)

    with pytest.raises(SubjectError, match="without a label mapping"):
        load_subject(root, fov_deg=50)
    priors = Priors.find(root, parsing_map="lip", normal_convention="opengl", depth_kind="relative")
    s = load_subject(root, fov_deg=50, priors=priors)
    assert s.source == "frames" and s.body.model == "smpl" and s.poses["body_pose"].shape == (3, 69)
    assert torch.equal(s.frames.masks, torch.from_numpy(truth["masks"]))
    assert torch.allclose(s.frames.Ks[0, 1, 1], torch.tensor(0.5 * H / np.tan(np.radians(25)), dtype=torch.float64))
    assert torch.allclose(s.frames.depths, torch.from_numpy(depth))
    assert torch.allclose(s.frames.normals[0, 3, 3], torch.tensor([0.0, 0.0, -1.0]), atol=1e-2)  # OpenCV: toward -z
    assert s.frames.labels[0, 0, 0] == s.label_map["upper_garment"]
    assert s.frames.labels[0, 5, 0] == s.label_map["lower_garment"]
    assert s.frames.labels[0, 9, 0] == s.label_map["body"] and s.frames.labels[0, 14, 0] == 0
    assert s.channel_sources["depths"].startswith("relative depth prior")


def test_frames_folder_bad_inputs(tmp_path):
    root = tmp_path / "mine"
    truth = frames_folder(root)
    found = _problems(root)
    assert found == ["cameras.npz: file is missing: give cameras.npz or pass fov_deg or focal_px (--fov, --focal)"]
    parsing = np.full((H, W), 42, np.uint8)
    png(root / "priors" / "parsing" / f"{truth['stems'][0]}.png", parsing)
    (root / "priors" / "parsing" / "labels.json").write_text(json.dumps({"0": "background", "1": "body"}))
    (root / "masks" / "f001.png").unlink()
    cv2.imwrite(str(root / "images" / "f002.png"), np.zeros((H, W + 2, 3), np.uint8))
    (root / "splits.json").write_text(json.dumps({"train": ["f000"], "test": ["f000", "f009"]}))
    found = _problems(root, fov_deg=40)
    assert "priors/parsing/f000.png [parsing]: unknown labels [42] (the mapping names [0, 1])" in found
    assert "priors/parsing/f001.png [parsing]: file is missing (looked for .png and .npy)" in found
    assert "masks/f001.png [mask]: file is missing (looked for .png and .npy)" in found
    assert f"images/f002.png [image]: expected {W}×{H} (width×height), got {W + 2}×{H}" in found
    assert "splits.json [splits.test]: unknown frames ['f009']" in found
    assert "splits.json [splits]: frames ['f000'] are in both train and test" in found


def test_frames_with_cameras_file(tmp_path):
    root = tmp_path / "mine"
    frames_folder(root)
    K = np.array([[25.0, 0, 12], [0, 25, 8], [0, 0, 1]])
    viewmats = np.tile(np.eye(4), (3, 1, 1))
    viewmats[:, 2, 3] = [1.0, 2.0, 3.0]
    np.savez(root / "cameras.npz", K=K, viewmats=viewmats)
    s = load_subject(root, format="frames", fps=24)
    assert s.fps == 24 and torch.equal(s.frames.viewmats[:, 2, 3], torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64))


def test_priors_from_npy_and_png16(tmp_path):
    root = tmp_path / "mine"
    truth = frames_folder(root)
    stems = truth["stems"]
    sapiens = np.zeros((H, W), np.int64)
    sapiens[:4], sapiens[4:8], sapiens[8:12], sapiens[12:] = 22, 12, 3, 2  # upper, lower clothing, hair, face
    normal = np.zeros((H, W, 3), np.float32)
    normal[..., 1] = 2.0  # not unit: renormalised
    for i, stem in enumerate(stems):
        (root / "elsewhere" / "seg").mkdir(parents=True, exist_ok=True)
        np.save(root / "elsewhere" / "seg" / f"{stem}.npy", sapiens)
        (root / "elsewhere" / "normal").mkdir(parents=True, exist_ok=True)
        np.save(root / "elsewhere" / "normal" / f"{stem}.npy", normal)
        png(root / "elsewhere" / "depth" / f"{stem}.png", np.full((H, W), 1000 * (i + 1), np.uint16))
    priors = Priors(
        depth=root / "elsewhere" / "depth",
        depth_scale=1e-3,
        normals=root / "elsewhere" / "normal",
        normal_convention="+-+",
        parsing=root / "elsewhere" / "seg",
        parsing_map="sapiens",
    )
    s = load_subject(root, fov_deg=40, priors=priors)
    lm = s.label_map
    assert s.frames.labels[1, 0, 0] == lm["upper_garment"] and s.frames.labels[1, 5, 0] == lm["lower_garment"]
    assert s.frames.labels[1, 9, 0] == lm["hair"] and s.frames.labels[1, 13, 0] == lm["body"]
    assert torch.allclose(s.frames.normals[0, 0, 0], torch.tensor([0.0, -1.0, 0.0]))
    assert torch.allclose(s.frames.depths[:, 0, 0], torch.tensor([1.0, 2.0, 3.0]))
    assert s.cloth_mask(s.frames.labels)[0, :8].all() and not s.cloth_mask(s.frames.labels)[0, 8:].any()
    with pytest.raises(ValueError, match="unknown preset"):
        load_subject(root, fov_deg=40, priors=Priors(parsing=root / "elsewhere" / "seg", parsing_map="coco"))

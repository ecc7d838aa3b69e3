"""PeopleSnapshot's original release (video, HDF5, Python-2 pickles), its options, and format detection."""

from __future__ import annotations

import pickle

import cv2
import h5py
import imageio.v2 as imageio
import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation
from subject_fixtures import H, W, frames_folder, peoplesnapshot_original, peoplesnapshot_subject

from monocloth_warp.data import SubjectError, detect_format, load_subject

DISTORTION = (0.25, -0.1, 0.01, -0.008, 0.05)


def _problems(path, **kw) -> list[str]:
    with pytest.raises(SubjectError) as info:
        load_subject(path, **kw)
    return [str(p) for p in info.value.problems]


def _video(root):
    return np.stack(imageio.mimread(root / f"{root.name}.mp4"))


def test_original_release(tmp_path):
    root = tmp_path / "male-9-casual"
    truth = peoplesnapshot_original(root)
    assert detect_format(root) == "peoplesnapshot"
    s = load_subject(root)
    assert s.source == "peoplesnapshot" and s.metadata["layout"] == "original" and len(s) == 6
    assert s.frame_names == tuple(f"image_{i:04d}" for i in range(6))  # as InstantAvatar's preprocessing names them
    assert torch.equal(s.frames.images, torch.from_numpy(_video(root)))  # no distortion: the decoded frames
    assert torch.equal(s.frames.masks, torch.from_numpy(truth["masks"].astype(bool)))
    cam = truth["camera"]
    K = torch.tensor([[30.0, 0, 12.2], [0, 31.0, 7.9], [0, 0, 1]], dtype=torch.float64)
    assert torch.equal(s.frames.Ks, K.expand(6, 3, 3))
    viewmat = np.eye(4)
    viewmat[:3, :3] = Rotation.from_rotvec(cam["camera_rt"]).as_matrix()
    viewmat[:3, 3] = cam["camera_t"]
    assert torch.allclose(s.frames.viewmats, torch.from_numpy(viewmat).expand(6, 4, 4), atol=1e-12)
    assert torch.equal(s.poses["global_orient"], torch.from_numpy(truth["pose"][:, :3]))
    assert torch.equal(s.poses["body_pose"], torch.from_numpy(truth["pose"][:, 3:]))
    assert torch.equal(s.poses["transl"], torch.from_numpy(truth["trans"]))
    assert s.body.model == "smpl" and s.body.gender == "male"
    assert torch.equal(s.body.shape["betas"], torch.from_numpy(truth["betas"]))
    assert s.metadata["consensus_betas"] == truth["consensus_betas"].tolist()
    assert s.fps == 25.0 and {k: v.tolist() for k, v in s.splits.items()} == {"train": list(range(6))}
    assert "note" not in s.metadata


def test_original_undistorts_frames_and_masks(tmp_path):
    root = tmp_path / "female-9-casual"
    truth = peoplesnapshot_original(root, distortion=DISTORTION)
    s = load_subject(root)
    K = s.frames.Ks[0].numpy()
    decoded = _video(root)
    want = np.stack([cv2.undistort(frame, K, np.array(DISTORTION)) for frame in decoded])
    assert (want != decoded).mean() > 0.3, "the distortion must move the pixels for the test to mean anything"
    assert torch.equal(s.frames.images, torch.from_numpy(want))
    # Masks by the nearest source pixel: each output pixel's ray, distorted by OpenCV's model, lands there.
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1).reshape(-1, 1, 3)
    source = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), K, np.array(DISTORTION))[0].reshape(H, W, 2)
    x, y = np.rint(source[..., 0]).astype(int), np.rint(source[..., 1]).astype(int)
    inside = (x >= 0) & (x < W) & (y >= 0) & (y < H)
    for i, mask in enumerate(truth["masks"].astype(bool)):
        want_mask = np.where(inside, mask[y.clip(0, H - 1), x.clip(0, W - 1)], False)
        assert (s.frames.masks[i].numpy() != want_mask).sum() <= 2  # ties at exactly half a pixel may round apart
    assert s.frame(0).mask.dtype == torch.bool and not torch.equal(s.frames.masks, torch.from_numpy(truth["masks"] > 0))


def test_original_frame_counts(tmp_path):
    root = tmp_path / "male-9-casual"
    truth = peoplesnapshot_original(root, counts=(7, 6, 8))
    s = load_subject(root)
    assert len(s) == 6 and s.metadata["frame_counts"] == {
        "male-9-casual.mp4": 7,
        "masks.hdf5": 6,
        "reconstructed_poses.hdf5": 8,
    }
    assert "the first 6 frames, common to all three, are used" in s.metadata["note"]
    assert torch.equal(s.poses["transl"], torch.from_numpy(truth["trans"][:6]))

    far = tmp_path / "female-9-casual"
    peoplesnapshot_original(far, counts=(9, 6, 6))
    assert _problems(far) == [
        ". [frames]: the video, masks and poses differ by more than 2 frames (female-9-casual.mp4 9, masks.hdf5 6, "
        "reconstructed_poses.hdf5 6): not the same recording"
    ]


def test_original_bad_files(tmp_path):
    root = tmp_path / "male-9-casual"
    peoplesnapshot_original(root)
    with open(root / "camera.pkl", "rb") as f:
        camera = pickle.load(f, encoding="latin1")
    del camera["camera_k"]
    camera["camera_f"] = np.array([30.0, np.nan])
    with open(root / "camera.pkl", "wb") as f:
        pickle.dump(camera, f, protocol=2)
    with h5py.File(root / "reconstructed_poses.hdf5", "r+") as f:
        del f["pose"]
        f.create_dataset("pose", data=np.zeros((6, 70)))
    (root / "consensus.pkl").write_bytes(b"not a pickle")
    found = _problems(root)
    assert "camera.pkl [camera_f]: NaN or infinite values" in found
    assert "camera.pkl [camera_k]: field is missing" in found
    assert "reconstructed_poses.hdf5 [pose]: expected [N, 72], got [6, 70]" in found
    assert any(p.startswith("consensus.pkl: not a readable pickle (UnpicklingError") for p in found)

    (root / "masks.hdf5").write_bytes(b"garbage")
    (root / "male-9-casual.mp4").rename(root / "other.mp4")
    (root / "second.mp4").write_bytes(b"")
    found = _problems(root)
    assert any(p.startswith("masks.hdf5: not a readable HDF5 file") for p in found)
    assert "male-9-casual.mp4: several videos (other.mp4, second.mp4) and none named after the folder" in found

    (root / "second.mp4").unlink()
    (root / "other.mp4").write_bytes(b"no video")
    peoplesnapshot_original(tmp_path / "spare")
    (tmp_path / "spare" / "masks.hdf5").rename(root / "masks.hdf5")
    (tmp_path / "spare" / "camera.pkl").rename(root / "camera.pkl")
    (tmp_path / "spare" / "reconstructed_poses.hdf5").rename(root / "reconstructed_poses.hdf5")
    with h5py.File(root / "masks.hdf5", "r+") as f:
        del f["masks"]
    found = _problems(root)
    assert "masks.hdf5 [masks]: dataset is missing" in found


def test_original_unreadable_video(tmp_path):
    root = tmp_path / "male-9-casual"
    peoplesnapshot_original(root, consensus=False)
    (root / "male-9-casual.mp4").write_bytes(b"no video")
    (found,) = _problems(root)
    assert found.startswith("male-9-casual.mp4: not a readable video")


def test_original_stride_max_frames_and_standard_splits(tmp_path):
    root = tmp_path / "male-3-casual"  # Anim-NeRF's split: train 0, 4, 8, … (< 456), test from 456
    truth = peoplesnapshot_original(root, n=10)
    s = load_subject(root)
    assert s.splits["train"].tolist() == [0, 4, 8] and s.splits["test"].tolist() == []
    assert s.metadata["split_frames_left_out"] == {"train": 111, "test": 55}
    half = load_subject(root, stride=2)
    assert half.fps == 12.5 and half.frame_names == tuple(f"image_{i:04d}" for i in (0, 2, 4, 6, 8))
    assert half.splits["train"].tolist() == [0, 2, 4]
    assert torch.equal(half.frames.images, s.frames.images[::2])
    assert torch.equal(half.poses["body_pose"], torch.from_numpy(truth["pose"][::2, 3:]))
    short = load_subject(root, stride=2, max_frames=2)
    assert short.frame_names == ("image_0000", "image_0002") and short.splits["train"].tolist() == [0]
    assert _problems(root, stride=3) == [
        ". [splits.train]: frames [4, 8] are skipped by stride 3: pick a stride that divides the split's frame "
        "numbers, or pass splits"
    ]
    mine = load_subject(root, stride=3, splits={"train": [0, 3], "test": [6, 9]})
    assert {k: v.tolist() for k, v in mine.splits.items()} == {"train": [0, 1], "test": [2, 3]}
    with pytest.raises(ValueError, match="stride: expected an integer ≥ 1, got 0"):
        load_subject(root, stride=0)


def test_original_downscale(tmp_path):
    root = tmp_path / "male-9-casual"
    peoplesnapshot_original(root, distortion=DISTORTION)
    s = load_subject(root, downscale=2)
    assert (s.frames.width, s.frames.height) == (W // 2, H // 2)
    K = torch.tensor([[15.0, 0, 6.1], [0, 15.5, 3.95], [0, 0, 1]], dtype=torch.float64)
    assert torch.allclose(s.frames.Ks[0], K) and s.metadata["downscale"] == 2


def test_instantavatar_stride(tmp_path):
    truth = peoplesnapshot_subject(tmp_path / "someone", n=6)
    s = load_subject(tmp_path / "someone", stride=2)
    assert s.fps == 15.0 and s.frame_names == ("image_0000", "image_0002", "image_0004")
    assert torch.equal(s.frames.masks, torch.from_numpy(truth["masks"][::2]))
    assert torch.allclose(s.poses["body_pose"], torch.from_numpy(truth["thetas"][::2, 3:]).double())
    assert s.metadata["layout"] == "instantavatar"


def test_both_layouts_in_one_folder_refused(tmp_path):
    root = tmp_path / "male-9-casual"
    peoplesnapshot_subject(root)
    peoplesnapshot_original(root)
    (found,) = _problems(root)
    assert found.startswith(". [format]: holds both PeopleSnapshot's original release")


# --- detect_format ----------------------------------------------------------------------------


def _frames_with_cameras(root, **arrays):
    frames_folder(root)
    np.savez(root / "cameras.npz", **arrays)
    return root


def test_detect_frames_folder_with_cameras_and_poses(tmp_path):
    # images/<stem>.png, masks/<stem>.png, poses.npz and cameras.npz (K, viewmats): a folder of frames
    root = _frames_with_cameras(tmp_path / "mine", K=np.array([[25.0, 0, 12], [0, 25, 8], [0, 0, 1]]),
                                viewmats=np.eye(4))  # fmt: skip
    assert detect_format(root) == "frames"
    assert load_subject(root).source == "frames"
    frames_folder(tmp_path / "plain")
    assert detect_format(tmp_path / "plain") == "frames"


def test_detect_instantavatar_and_original(tmp_path):
    peoplesnapshot_subject(tmp_path / "ia")
    assert detect_format(tmp_path / "ia") == "peoplesnapshot"
    np.savez(tmp_path / "ia" / "cameras.npz", other=np.zeros(1))  # cameras.npz tells nothing: the names do
    assert detect_format(tmp_path / "ia") == "peoplesnapshot"
    peoplesnapshot_original(tmp_path / "release")
    assert detect_format(tmp_path / "release") == "peoplesnapshot"
    (tmp_path / "partial").mkdir()
    (tmp_path / "release" / "camera.pkl").rename(tmp_path / "partial" / "camera.pkl")
    assert detect_format(tmp_path / "partial") == "peoplesnapshot"  # the reader names the missing files
    found = _problems(tmp_path / "partial")
    assert "masks.hdf5: file is missing" in found and "reconstructed_poses.hdf5: file is missing" in found
    assert "partial.mp4: file is missing (expected the subject's .mp4 video)" in found


@pytest.mark.parametrize(
    ("arrays", "names"),
    [
        ({"K": np.eye(3), "intrinsic": np.eye(3), "extrinsic": np.eye(4)}, "neither layout's"),  # both kinds
        ({"intrinsic": np.eye(3), "extrinsic": np.eye(4), "height": H, "width": W}, "a frames folder's"),  # clash
        ({"viewmats": np.eye(4)}, "neither layout's"),  # neither kind, and names of neither
    ],
)
def test_detect_ambiguous(tmp_path, arrays, names):
    root = _frames_with_cameras(tmp_path / "mine", **arrays)
    if names == "neither layout's":
        (root / "masks" / "f001.png").unlink()  # names that decide nothing
    with pytest.raises(SubjectError) as info:
        detect_format(root)
    (problem,) = info.value.problems
    assert str(problem).startswith("cameras.npz [format]: ambiguous layout: cameras.npz holds")
    assert f"the file names are {names}" in str(problem) and "pass format='peoplesnapshot' or 'frames'" in str(problem)


def test_detect_names_break_a_tie_of_cameras(tmp_path):
    both = {"K": np.array([[25.0, 0, 12], [0, 25, 8], [0, 0, 1]]), "intrinsic": np.eye(3), "extrinsic": np.eye(4)}
    root = _frames_with_cameras(tmp_path / "mine", **both)
    assert detect_format(root) == "frames"
    (root / "masks" / "f001.png").unlink()
    with pytest.raises(SubjectError, match="ambiguous layout"):
        load_subject(root)
    assert _problems(root, format="frames") == ["masks/f001.png [mask]: file is missing (looked for .png and .npy)"]

"""``prepare_subject`` with every detection stage replaced by the user's files (no MediaPipe), the
subject it writes, and ``monocloth fit`` on it."""

from __future__ import annotations

import json

import imageio.v3 as iio
import numpy as np
import pytest

from monocloth_warp.errors import UserError
from monocloth_warp.prepare import PrepareOptions, prepare_subject


@pytest.fixture(scope="module")
def user_files(tiny_clip, tiny_subject, tmp_path_factory):
    """Masks, labels, poses and cameras of the tiny subject, as a user would supply them."""
    root = tmp_path_factory.mktemp("user")
    _, images, masks = tiny_clip
    (root / "masks").mkdir()
    (root / "labels").mkdir()
    for i in range(len(tiny_subject)):
        iio.imwrite(root / "masks" / f"{i:06d}.png", masks[i].astype(np.uint8) * 255)
        iio.imwrite(root / "labels" / f"{i:06d}.png", tiny_subject.frames.labels[i].numpy())
    poses = tiny_subject.poses
    np.savez(root / "poses.npz", pose=poses["pose"].numpy(), transl=poses["transl"].numpy(), phenotype=np.full(6, 0.5))
    K = tiny_subject.frames.Ks.numpy().copy()
    K[:, :2] *= images.shape[1] / tiny_subject.frames.width
    np.savez(root / "cameras.npz", K=K, viewmats=tiny_subject.frames.viewmats.numpy())
    return root


def _options(root, **kw):
    base = dict(masks_dir=root / "masks", labels_dir=root / "labels", poses_file=root / "poses.npz",
                cameras_file=root / "cameras.npz", size=None)  # fmt: skip
    return PrepareOptions(**{**base, **kw})


def test_every_stage_from_user_files(tiny_clip, tiny_subject, user_files, tmp_path):
    from monocloth_warp.data import load_subject

    out = prepare_subject(tiny_clip[0], tmp_path / "s", _options(user_files))
    subject = load_subject(out)
    assert len(subject) == len(tiny_subject) and subject.splits["test"].tolist() == [8, 9]
    np.testing.assert_array_equal(subject.frames.masks.numpy(), tiny_clip[2])
    np.testing.assert_allclose(subject.poses["pose"].numpy(), tiny_subject.poses["pose"].numpy(), atol=1e-6)
    doc = json.loads((out / "subject.json").read_text())
    assert doc["metadata"]["stages"]["masks"] == "user files" and doc["metadata"]["stages"]["body"] == "user file"
    assert doc["body"]["shape"]["phenotype"] == [0.5] * 6
    assert (out / "prepare" / "contact_sheet.png").is_file()


def test_geometry_priors_follow_the_body_and_can_be_left_out(tiny_clip, tiny_subject, user_files, tmp_path):
    import cv2

    from monocloth_warp.data import load_subject
    from monocloth_warp.data.geometry_priors import SOURCE

    subject = load_subject(prepare_subject(tiny_clip[0], tmp_path / "s", _options(user_files)))
    assert subject.channel_sources["normals"] == subject.channel_sources["depths"] == f"monocloth prepare: {SOURCE}"
    views = subject.frames
    masks, normals, depths = views.masks.numpy(), views.normals.numpy(), views.depths.numpy()
    length = np.linalg.norm(normals, axis=-1)
    assert np.allclose(length[masks], 1.0, atol=1e-3) and np.all(length[~masks] == 0.0)
    # Facing the camera (the body's interpolated normals may graze past 90° at its outline).
    assert np.mean(normals[masks][:, 2] < 0.0) > 0.99 and np.all(normals[masks][:, 2] < 0.2)
    cloth = np.isin(views.labels.numpy(), [subject.label_map[c] for c in subject.cloth_classes])
    assert np.all(depths[cloth] == 0.0) and np.all(depths[~masks] == 0.0)
    skin = (depths > 0) & masks
    assert skin.sum() > 0.1 * (masks & ~cloth).sum()
    # On the skin the prior is the fitted body's surface: the tiny subject's own normals there (the
    # same poses; another phenotype, frames scaled up from 48²).
    truth = np.stack([cv2.resize(n, masks.shape[2:0:-1], interpolation=cv2.INTER_NEAREST)
                      for n in tiny_subject.frames.normals.numpy()])  # fmt: skip
    cos = (normals * truth).sum(-1)[skin & (np.linalg.norm(truth, axis=-1) > 0.5)]
    assert np.median(cos) > 0.9
    bare = load_subject(prepare_subject(tiny_clip[0], tmp_path / "t", _options(user_files, geometry_priors=False)))
    assert bare.frames.normals is None and bare.frames.depths is None and "normals" not in bare.channel_sources


def test_fit_runs_on_the_prepared_subject(tiny_clip, user_files, tmp_path):
    from monocloth_warp.cli import main

    out = prepare_subject(tiny_clip[0], tmp_path / "s", _options(user_files))
    args = ["fit", str(out), "--preset", "fast", "--steps", "2", "--out", str(tmp_path / "run"), "-q", "--no-eval"]
    assert main(args) == 0
    assert (tmp_path / "run" / "avatar.pt").is_file()


def test_bad_user_files(tiny_clip, user_files, tmp_path):
    np.savez(tmp_path / "poses.npz", pose=np.zeros((3, 104, 3, 3)))
    with pytest.raises(UserError, match=r"--poses .*pose has shape \[3, 104, 3, 3\], expected \[10, 104, 3, 3\]"):
        prepare_subject(tiny_clip[0], tmp_path / "a", _options(user_files, poses_file=tmp_path / "poses.npz"))
    (tmp_path / "labels").mkdir()
    iio.imwrite(tmp_path / "labels" / "000000.png", np.full((8, 8), 99, np.uint8))
    with pytest.raises(UserError, match="--labels"):
        prepare_subject(tiny_clip[0], tmp_path / "b", _options(user_files, labels_dir=tmp_path / "labels"))
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
    prepare_subject(tiny_clip[0], tmp_path / "c", _options(user_files))
    with pytest.raises(FileExistsError, match="--overwrite"):
        prepare_subject(tiny_clip[0], tmp_path / "c", _options(user_files))

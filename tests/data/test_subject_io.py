"""The monocloth subject format: round trips, atomic writes and every class of bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from subject_fixtures import H, W, memory_subject, png

from monocloth_warp.data import Body, SubjectError, SubjectWriter, load_subject, write_subject
from monocloth_warp.data.files import decode_depth, decode_normals, encode_depth, encode_normals


def _same_views(a, b, depth_tol):
    assert a.names == b.names
    assert torch.equal(a.frame_index, b.frame_index)
    assert torch.equal(a.images, b.images)
    assert torch.equal(a.masks, b.masks)
    assert torch.equal(a.labels, b.labels)
    assert torch.equal(a.Ks, b.Ks) and torch.equal(a.viewmats, b.viewmats)
    assert torch.allclose(a.normals, b.normals, atol=5e-5)
    assert torch.allclose(a.depths, b.depths, atol=depth_tol)


@pytest.mark.parametrize("encoding", ["png16", "npy"])
def test_round_trip_every_field(tmp_path, encoding):
    s = memory_subject()
    write_subject(s, tmp_path / "s", encoding=encoding)
    r = load_subject(tmp_path / "s")
    assert r.source == "monocloth" and r.name == "memory" and r.fps == 25.0
    tol = 0.0 if encoding == "npy" else 0.5 * 1e-4 + 1e-6
    _same_views(r.frames, s.frames, tol)
    _same_views(r.novel_views, s.novel_views, tol)
    assert set(r.poses) == set(s.poses)
    for k in s.poses:
        assert torch.equal(r.poses[k], s.poses[k])
    assert r.body.model == "smpl" and r.body.gender == "female"
    assert torch.equal(r.body.shape["betas"], s.body.shape["betas"])
    assert {k: v.tolist() for k, v in r.splits.items()} == {k: v.tolist() for k, v in s.splits.items()}
    assert r.label_map == s.label_map and r.cloth_classes == s.cloth_classes
    assert r.channel_sources == {"labels": "ground truth", "normals": "ground truth", "depths": "ground truth"}
    for k, m in s.meshes.items():
        assert r.meshes[k].label == m.label
        assert torch.equal(r.meshes[k].verts, m.verts) and torch.equal(r.meshes[k].faces, m.faces)
    assert r.metadata == {"note": "fixture"}
    f = r.frame(2)
    assert f.name == "0002" and f.pose["body_pose"].shape == (5, 3) and f.image.shape == (H, W, 3)
    assert r.split("test").names == ("0003",) and len(r.split("train")) == 3
    assert r.cloth_mask(r.frames.labels).sum() == ((s.frames.labels >= 2) & (s.frames.labels <= 4)).sum()


def test_subject_without_optional_parts(tmp_path):
    s = memory_subject(novel=False, meshes=False)
    v = s.frames
    bare = type(v)(v.names, v.frame_index, v.images, v.masks, v.Ks, v.viewmats)
    s = type(s)(s.name, s.source, None, s.fps, bare, s.poses, s.body, s.splits)
    write_subject(s, tmp_path / "s")
    r = load_subject(tmp_path / "s", format="monocloth")
    assert r.frames.labels is None and r.frames.normals is None and r.frames.depths is None
    assert r.novel_views is None and r.meshes == {} and r.channel_sources == {}


def test_encodings_round_trip():
    rng = np.random.default_rng(0)
    n = rng.normal(size=(5, 7, 3))
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    n[0, 0] = 0
    back = decode_normals(encode_normals(n))
    assert np.abs(back - n).max() < 5e-5 and not back[0, 0].any()
    d = rng.uniform(0, 6, (5, 7))
    assert np.abs(decode_depth(encode_depth(d, 1e-4), 1e-4) - d).max() <= 0.5e-4 + 1e-7
    with pytest.raises(ValueError, match="does not fit 16 bits"):
        encode_depth(np.full((2, 2), 7.0), 1e-4)


def test_writes_are_atomic(tmp_path):
    s = memory_subject()
    target = tmp_path / "s"
    with pytest.raises(RuntimeError, match="boom"):
        with SubjectWriter(target, width=W, height=H, fps=30, body=Body("smpl"), channels=()) as writer:
            writer.add_frame("0000", s.frames.images[0], s.frames.masks[0], s.frames.Ks[0], s.frames.viewmats[0])
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []  # neither the subject nor its temporary folder
    write_subject(s, target)
    with pytest.raises(FileExistsError):
        write_subject(s, target)
    replacement = memory_subject(seed=1)
    write_subject(replacement, target, overwrite=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s"]  # the old copy and the temporary are gone
    assert torch.equal(load_subject(target).frames.images, replacement.frames.images)


def test_writer_rejects_bad_frames(tmp_path):
    s = memory_subject()
    with SubjectWriter(tmp_path / "s", width=W, height=H, fps=30, body=Body("smpl"), channels=("labels",)) as w:
        args = (s.frames.images[0], s.frames.masks[0], s.frames.Ks[0], s.frames.viewmats[0])
        with pytest.raises(ValueError, match="labels missing"):
            w.add_frame("0000", *args)
        with pytest.raises(ValueError, match="not in the label map"):
            w.add_frame("0000", *args, labels=np.full((H, W), 9, np.uint8))
        with pytest.raises(ValueError, match="image must be uint8"):
            w.add_frame("0000", np.zeros((H, W + 1, 3), np.uint8), *args[1:], labels=np.zeros((H, W), np.uint8))
        with pytest.raises(ValueError, match="frame name"):
            w.add_frame("a/b", *args, labels=np.zeros((H, W), np.uint8))
        w.add_frame("0000", *args, labels=np.zeros((H, W), np.uint8))
        with pytest.raises(ValueError, match="NaN"):
            w.finish({"p": np.full((1, 3), np.nan)}, {"train": ["0000"]})
        with pytest.raises(ValueError, match="unknown frames"):
            w.finish({}, {"train": ["0001"]})


@pytest.fixture
def written(tmp_path):
    path = tmp_path / "s"
    write_subject(memory_subject(), path)
    return path


def _problems(path) -> list[str]:
    with pytest.raises(SubjectError) as info:
        load_subject(path)
    return [str(p) for p in info.value.problems]


def test_missing_files_are_named(written):
    (written / "masks" / "0001.png").unlink()
    (written / "meshes" / "garment" / "0003.ply").unlink()
    (written / "novel" / "depth" / "0003_v02.png").unlink()
    found = _problems(written)
    assert "masks/0001.png [mask]: file is missing" in found
    assert "meshes/garment/0003.ply [mesh]: file is missing" in found
    assert "novel/depth/0003_v02.png [depth]: file is missing" in found


def test_mismatched_counts(written):
    cams = dict(np.load(written / "cameras.npz"))
    np.savez(written / "cameras.npz", K=cams["K"][:3], viewmats=cams["viewmats"])
    found = _problems(written)
    assert any("cameras.npz [K]: expected shape [4, 3, 3] (one per frame), got [3, 3, 3]" in p for p in found)


def test_wrong_image_size_and_bit_depth(written):
    png(written / "images" / "0002.png", np.zeros((H + 2, W, 3), np.uint8))
    png(written / "depth" / "0001.png", np.zeros((H, W), np.uint8))
    found = _problems(written)
    assert f"images/0002.png [image]: expected {W}×{H} (width×height), got {W}×{H + 2}" in found
    assert "depth/0001.png [depth]: expected 16-bit samples, got uint8" in found


def test_corrupt_png(written):
    data = (written / "images" / "0001.png").read_bytes()
    (written / "images" / "0001.png").write_bytes(data[: len(data) // 2])
    (written / "labels" / "0000.png").write_bytes(b"not a png at all")
    found = _problems(written)
    assert any(p.startswith("images/0001.png [image]: not a readable image") for p in found)
    assert any(p.startswith("labels/0000.png [labels]: not a readable image") for p in found)


def test_nan_poses_and_undeclared_shapes(written):
    poses = dict(np.load(written / "poses.npz"))
    poses["global_orient"][2, 1] = np.nan
    poses["body_pose"] = poses["body_pose"].reshape(4, 15)
    poses["extra"] = np.zeros((4, 2))
    np.savez(written / "poses.npz", **poses)
    found = _problems(written)
    assert "poses.npz [global_orient]: NaN or infinite values in frames [2]" in found
    assert "poses.npz [body_pose]: expected shape [4, 5, 3], got [4, 15]" in found
    assert any(p.startswith("poses.npz [extra]: not declared in subject.json") for p in found)


def test_unknown_labels(written):
    labels = np.zeros((H, W), np.uint8)
    labels[3, 4], labels[5, 6] = 7, 200
    png(written / "labels" / "0002.png", labels)
    found = _problems(written)
    assert "labels/0002.png [labels]: unknown labels [7, 200] (allowed: [0, 1, 2, 3, 4, 5, 6])" in found


def test_bad_cameras_and_normals(written):
    cams = dict(np.load(written / "cameras.npz"))
    cams["viewmats"][1, :3, :3] *= 2.0
    cams["K"][3, 0, 0] = -1.0
    np.savez(written / "cameras.npz", **cams)
    found = _problems(written)
    assert any(p.startswith("cameras.npz [viewmats]: entries [1] are not rigid") for p in found)
    assert any(p.startswith("cameras.npz [K]: entries [3] are not pinhole intrinsics") for p in found)


def test_not_normal_vectors(written):
    png(written / "normals" / "0000.png", np.full((H, W, 3), 40000, np.uint16))
    want = "normals/0000.png [normals]: encoded vectors are not unit length (is this a normal map?)"
    assert want in _problems(written)


def test_bad_json(written):
    doc = json.loads((written / "subject.json").read_text())
    doc["splits"]["test"].append("0000")
    doc["splits"]["val"] = ["nope"]
    del doc["fps"]
    (written / "subject.json").write_text(json.dumps(doc))
    assert "subject.json [fps]: required field is missing" in _problems(written)
    doc["fps"] = 30
    (written / "subject.json").write_text(json.dumps(doc))
    found = _problems(written)
    assert "subject.json [splits.val]: unknown frames ['nope']" in found
    assert "subject.json [splits]: frames ['0000'] are in both train and test" in found
    (written / "subject.json").write_text("{ not json")
    assert _problems(written)[0].startswith("subject.json: not valid JSON")


def test_every_problem_reported_at_once(written):
    (written / "images" / "0000.png").unlink()
    (written / "images" / "0003.png").write_bytes(b"")
    png(written / "masks" / "0002.png", np.zeros((H, W + 1), np.uint8))
    with pytest.raises(SubjectError) as info:
        load_subject(written)
    assert len(info.value.problems) == 3
    assert "3 problem(s)" in str(info.value) and "masks/0002.png" in str(info.value)


def test_load_subject_arguments(tmp_path, written):
    with pytest.raises(ValueError, match="format: expected"):
        load_subject(written, format="colmap")
    with pytest.raises(ValueError, match="do not apply"):
        load_subject(written, fps=30)
    with pytest.raises(FileNotFoundError, match="missing: no such subject folder"):
        load_subject(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(SubjectError, match="no known layout"):
        load_subject(tmp_path / "empty")


def test_downscale_on_load(written):
    full = load_subject(written)
    half = load_subject(written, downscale=2)
    assert half.frames.images.shape == (4, H // 2, W // 2, 3) and half.novel_views.images.shape[1:3] == (H // 2, W // 2)
    assert torch.allclose(half.frames.Ks[:, :2], full.frames.Ks[:, :2] / 2)
    # A point projects to the same place relative to the image size.
    p = torch.tensor([0.3, -0.2, 2.5], dtype=torch.float64)
    uv_full = full.frames.Ks[0] @ p / p[2]
    uv_half = half.frames.Ks[0] @ p / p[2]
    assert torch.allclose(uv_half[:2], uv_full[:2] / 2)
    labels = set(half.frames.labels.unique().tolist())
    assert labels <= set(full.frames.labels.unique().tolist())  # no label invented between classes
    valid = half.frames.normals.norm(dim=-1) > 0
    assert torch.allclose(half.frames.normals[valid].norm(dim=-1), torch.ones(()), atol=1e-4)
    assert half.metadata["downscale"] == 2
    with pytest.raises(ValueError, match="positive factor"):
        load_subject(written, downscale=0)


def test_names_and_shapes_in_json_are_checked(written):
    doc = json.loads((written / "subject.json").read_text())
    doc["frames"][1] = "../escape"
    doc["body"]["shape"] = {"betas": ["a", "b"]}
    doc["splits"]["train"] = "0000"
    (written / "subject.json").write_text(json.dumps(doc))
    found = _problems(written)
    assert "subject.json [frames]: expected a non-empty list of unique frame names (letters, digits, -_.)" in found
    assert any(p.startswith("subject.json [body.shape]: expected an object") for p in found)
    assert "subject.json [splits.train]: expected a list of frame names" in found


def test_writer_refuses_bad_cameras(tmp_path):
    s = memory_subject()
    with SubjectWriter(tmp_path / "s", width=W, height=H, fps=30, body=Body("smpl"), channels=()) as w:
        bad = s.frames.viewmats[0].clone()
        bad[:3, :3] *= 3.0
        w.add_frame("0000", s.frames.images[0], s.frames.masks[0], s.frames.Ks[0], bad)
        with pytest.raises(SubjectError, match=r"cameras.npz \[viewmats\]: entries \[0\] are not rigid"):
            w.finish({}, {"train": ["0000"]})
    assert not (tmp_path / "s").exists()

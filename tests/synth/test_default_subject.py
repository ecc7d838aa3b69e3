"""The default-subject generator on a tiny configuration: end to end, determinism, pose-noise
semantics, the cache (hits, atomic builds) and config validation. Also the pieces it is made of:
Anny's repacked UVs, the choreography and the garment's weights.

The full-size default subject is never generated here (it takes minutes); the tiny one takes seconds.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest
import torch

from monocloth_warp.body import anny_model, cache, load_body_model
from monocloth_warp.data import load_subject
from monocloth_warp.kernels import body_signed_distance
from monocloth_warp.synth import DefaultSubjectConfig, default_subject_path, make_default_subject
from monocloth_warp.synth.anny_appearance import anny_appearance, fingertips, head_frame
from monocloth_warp.synth.choreography import SEQUENCES, Segment, compose, motion_names, named_motion
from monocloth_warp.synth.default_subject import (
    GARMENT_LABELS,
    GENERATOR_VERSION,
    SUBJECT_PRESETS,
    _noisy,
    subject_preset,
)
from monocloth_warp.synth.dressing import dress

TINY = DefaultSubjectConfig(
    width=64,
    height=64,
    frames=8,
    garment_spacing=0.06,
    substeps=3,
    settle_seconds=0.5,
    supersample=1,
    shadow_samples=0,
    texture_size=128,
    novel_views=4,
    test_fraction=0.25,
)
NOISY = dataclasses.replace(TINY, pose_noise=0.05, transl_noise=0.02)


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory):
    folder = tmp_path_factory.mktemp("monocloth-cache")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("MONOCLOTH_CACHE_DIR", str(folder))
        yield folder


@pytest.fixture(scope="module")
def body(cache_dir):
    return load_body_model("anny", phenotype=dict(TINY.phenotype))


@pytest.fixture(scope="module")
def interrupted(cache_dir):
    """A generation of TINY stopped while it renders: what it leaves behind."""

    def stop(line: str) -> None:
        if line.startswith("render: 3/"):
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        make_default_subject(config=TINY, log=stop)
    return sorted((cache_dir / "subjects").iterdir())


@pytest.fixture(scope="module")
def clean(interrupted):
    return make_default_subject(config=TINY)


@pytest.fixture(scope="module")
def noisy(clean, tmp_path_factory):
    return make_default_subject(tmp_path_factory.mktemp("noisy") / "subject", NOISY)


def test_interrupted_build_leaves_nothing(interrupted, cache_dir):
    assert interrupted == []
    assert not default_subject_path(TINY).exists()


def test_tiny_subject_loads_with_every_channel(clean, body):
    subject = load_subject(clean)
    assert clean == default_subject_path(TINY)
    assert len(subject) == TINY.frames and subject.frames.width == 64
    assert set(subject.channel_sources) == {"labels", "normals", "depths"}
    assert set(subject.poses) == {"pose", "transl", "pose_gt", "transl_gt"}
    assert subject.poses["pose"].shape == (TINY.frames, body.num_joints, 3, 3)
    assert subject.body.model == "anny"
    torch.testing.assert_close(
        subject.body.shape["phenotype"], torch.tensor([v for _, v in TINY.phenotype], dtype=torch.float64)
    )
    train, test = subject.splits["train"].tolist(), subject.splits["test"].tolist()
    assert len(test) == 2 and set(train).isdisjoint(test) and max(train) < min(test)  # held-out poses at the end
    assert len(subject.novel_views) == TINY.novel_views * len(test)
    (garment,) = (subject.label_map[name] for name in GARMENT_LABELS[TINY.garment])
    for i in range(len(subject)):
        labels = subject.frames.labels[i]
        assert bool((labels == garment).any()) and bool((labels == subject.label_map["body"]).any())
        assert torch.equal(subject.frames.masks[i], labels > 0)  # masks and labels agree pixel for pixel
    assert set(subject.meshes) == {"body", "garment"}


def test_poses_drive_the_body_model_to_the_gt_mesh(clean, body):
    """The stored poses are the body module's parameterisation: forward() reproduces the GT body mesh."""
    subject = load_subject(clean)
    doc = subject.metadata["body_model"]
    assert tuple(doc["joint_names"]) == body.joint_names
    pose, transl = subject.poses["pose"].to(body.dtype), subject.poses["transl"].to(body.dtype)
    verts = body.forward(pose, transl=transl)[1]
    torch.testing.assert_close(verts, subject.meshes["body"].verts.to(body.dtype), atol=1e-5, rtol=0)


def test_garment_stays_outside_the_body(clean, body):
    meshes = load_subject(clean).meshes
    garment, _ = dress(body, TINY.garment, TINY.garment_spacing)
    free = torch.ones(garment.verts.shape[0], dtype=torch.bool)
    free[garment.pinned] = False
    depth = -body_signed_distance(
        meshes["garment"].verts[:, free].float(), meshes["body"].verts.float(), body.template.faces
    )
    assert float(depth.max()) < 0.002


def test_same_config_gives_the_same_images_and_noise_leaves_them_alone(clean, noisy):
    """NOISY differs from TINY only in pose noise: it renders the clean poses (identical
    images, from an independent run: the pipeline is deterministic), stores perturbed ones, and
    keeps the clean ones under *_gt."""
    a, b = load_subject(clean), load_subject(noisy)
    assert torch.equal(a.frames.images, b.frames.images) and torch.equal(a.novel_views.images, b.novel_views.images)
    assert torch.equal(a.frames.depths, b.frames.depths) and torch.equal(
        a.meshes["garment"].verts, b.meshes["garment"].verts
    )
    torch.testing.assert_close(b.poses["pose_gt"], a.poses["pose"], atol=0, rtol=0)
    torch.testing.assert_close(b.poses["transl_gt"], a.poses["transl"], atol=0, rtol=0)
    torch.testing.assert_close(a.poses["pose"], a.poses["pose_gt"], atol=0, rtol=0)  # no noise: equal
    assert not torch.equal(b.poses["pose"], b.poses["pose_gt"])


def test_pose_noise_statistics(body):
    """Axis-angle noise of σ on the 22 semantic joints only (rotations stay rotations), σ on transl, seeded."""
    config = dataclasses.replace(TINY, pose_noise=0.1, transl_noise=0.03, seed=7)
    motion = named_motion("walk_turn", body, 30.0, 2.0)
    pose, transl = _noisy(body, motion.poses, motion.transl, config)
    again = _noisy(body, motion.poses, motion.transl, config)
    assert torch.equal(pose, again[0]) and torch.equal(transl, again[1])
    delta = motion.poses.transpose(-1, -2) @ pose
    angle = torch.arccos(((delta.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2).clamp(-1, 1))
    moved = angle.amax(0) > 1e-6
    assert int(moved.sum()) == 22
    assert moved[body.data.bone("pelvis")] and moved[body.data.bone("left_knee")]
    assert not moved[body.joint_index("finger2-3.L")]
    # The angle of a 3-D Gaussian rotation vector is Maxwell distributed: mean 2σ√(2/π).
    assert abs(float(angle[:, moved].mean()) - 0.1 * 2 * np.sqrt(2 / np.pi)) < 0.01
    assert abs(float((transl - motion.transl).std()) - 0.03) < 0.005
    torch.testing.assert_close(pose @ pose.transpose(-1, -2), torch.eye(3).expand_as(pose), atol=1e-5, rtol=0)
    other = _noisy(body, motion.poses, motion.transl, dataclasses.replace(config, seed=8))[0]
    assert not torch.equal(pose, other)


def test_devices_agree(clean, device, tmp_path):
    """The same subject simulated and ray-cast on another device: the same geometry up to round-off."""
    if device.type == "cpu":
        pytest.skip("the CPU subject is the reference")
    other = load_subject(make_default_subject(tmp_path / "subject", TINY, device=device))
    reference = load_subject(clean)
    for name in ("body", "garment"):
        diff = (other.meshes[name].verts - reference.meshes[name].verts).abs().max()
        assert float(diff) < 0.01, name
    agree = (other.frames.masks == reference.frames.masks).double().mean()
    assert float(agree) > 0.98


def test_second_call_is_a_cache_hit(clean):
    stamp = (clean / "subject.json").stat().st_mtime_ns
    start = time.perf_counter()
    again = make_default_subject(config=TINY)
    assert time.perf_counter() - start < 0.5
    assert again == clean and (clean / "subject.json").stat().st_mtime_ns == stamp


def test_out_dir_holding_another_subject_is_not_replaced(noisy):
    assert make_default_subject(noisy, NOISY) == noisy  # the same config: returned as it is
    with pytest.raises(FileExistsError, match="overwrite"):
        make_default_subject(noisy, TINY)


def test_cache_key_follows_the_config():
    assert TINY.key() == dataclasses.replace(TINY).key()
    assert TINY.key() != NOISY.key()
    # A phenotype is spelled one way whatever the input order, so the key does not depend on it.
    shuffled = dataclasses.replace(TINY, phenotype=tuple(reversed(TINY.phenotype)))
    assert shuffled.phenotype == TINY.phenotype and shuffled.key() == TINY.key()
    assert DefaultSubjectConfig(phenotype={"gender": 0.9}).phenotype[0] == ("gender", 0.9)


# The fields of the first GENERATOR_VERSION: every config spelled with these alone keeps its cache key.
FIRST_FIELDS = (
    "width", "height", "frames", "fps", "motion", "phenotype", "skin_tone", "garment", "fabric", "garment_spacing",
    "substeps", "settle_seconds", "camera", "camera_distance", "camera_elevation", "fov_y_deg", "pose_noise",
    "transl_noise", "seed", "supersample", "shadow_samples", "light_radius_deg", "texture_size", "test_fraction",
    "novel_views",
)  # fmt: skip


def test_fields_added_later_leave_the_earlier_keys_alone():
    """The default subject's cache (and every earlier config's) stays valid: its key hashes the first
    version's fields only, and a later field enters the key once it is changed."""
    for config in (DefaultSubjectConfig(), TINY, NOISY, subject_preset("skirt")):
        first = {name: value for name, value in dataclasses.asdict(config).items() if name in FIRST_FIELDS}
        assert config.key() == cache.cache_key(
            generator=GENERATOR_VERSION, anny=anny_model.anny_version(), config=first
        )
    assert dataclasses.replace(TINY, ambient=0.5).key() != TINY.key()
    assert dataclasses.replace(TINY, light=0.5).key() != TINY.key()


def test_subject_presets():
    default = DefaultSubjectConfig()
    assert list(SUBJECT_PRESETS) == ["default", "tight", "skirt", "noisy-poses"]
    assert subject_preset("default") == default and subject_preset("default").key() == default.key()
    tight, skirt, noisy = (subject_preset(name) for name in ("tight", "skirt", "noisy-poses"))
    assert tight.garment == "tshirt_trousers" and GARMENT_LABELS[tight.garment] == ("upper_garment", "lower_garment")
    assert tight.shadow_samples == 0 and tight.ambient > default.ambient and tight.light < default.light
    assert skirt.garment == "skirt" and skirt.fabric in ("stripes", "checks") and skirt.camera == "orbit"
    assert skirt.phenotype != default.phenotype and skirt.skin_tone != default.skin_tone
    assert skirt.motion != default.motion
    changed = {f.name for f in dataclasses.fields(default) if getattr(noisy, f.name) != getattr(default, f.name)}
    assert changed == {"pose_noise", "transl_noise"}
    assert 0.03 <= noisy.pose_noise <= 0.05 and 0.01 <= noisy.transl_noise <= 0.02
    assert len({subject_preset(name).key() for name in SUBJECT_PRESETS}) == len(SUBJECT_PRESETS)
    with pytest.raises(ValueError, match="unknown name 'dancer'; expected one of default, tight, skirt, noisy-poses"):
        subject_preset("dancer")


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("ambient", -0.5, "ambient"),
        ("light", 3.0, "light"),
        ("width", 8, "width"),
        ("frames", 1, "frames"),
        ("frames", 10_000, "at most"),
        ("garment", "cape", "garment"),
        ("fabric", "silk", "fabric"),
        ("camera", "drone", "camera"),
        ("motion", "jumping_jacks", "motion"),  # held out of every training subject
        ("pose_noise", -0.1, "pose_noise"),
        ("phenotype", (("gender", 1.5),), "gender"),
        ("phenotype", (("mood", 0.5),), "mood"),
    ],
)
def test_bad_config_values_are_rejected(field, value, match):
    with pytest.raises(ValueError, match=match):
        DefaultSubjectConfig(**{field: value})


def test_appearance_gives_each_eye_its_own_island(body):
    app = anny_appearance(body)
    faces = body.template.faces.numpy()
    assert app.uv_faces.shape == faces.shape and int(app.uv_faces.max()) < len(app.uvs)
    assert app.uvs.min() >= 0 and app.uvs.max() <= 1
    body_u = app.uvs[app.uv_faces[~app.eye_faces]][..., 0]
    eye_uv = app.uvs[app.uv_faces[app.eye_faces]]
    assert body_u.max() <= 1 / 1.25 + 1e-6 and eye_uv[..., 0].min() >= 1 / 1.25
    left = np.isin(faces, app.regions["eye_front.L"]).all(1)
    right = np.isin(faces, app.regions["eye_front.R"]).all(1)
    assert left.any() and right.any()
    assert app.uvs[app.uv_faces[left]][..., 1].min() > app.uvs[app.uv_faces[right]][..., 1].max()
    assert app.texture_size(512) == (640, 512)


def test_face_and_fingertips_are_placed_on_the_body(body):
    verts = body.template.verts.numpy().astype(np.float64)
    app = anny_appearance(body)
    head = head_frame(verts, app)
    assert 0.07 < head.radius < 0.11 and 0.8 < head.height_scale < 1.5
    assert head.centre[1] > body.canonical_joints[body.joint_index("neck01"), 1]
    tips, dirs, normals = fingertips(body, verts)
    assert tips.shape == dirs.shape == normals.shape == (10, 3)
    np.testing.assert_allclose(np.linalg.norm(dirs, axis=1), 1, atol=1e-6)
    np.testing.assert_allclose((dirs * normals).sum(1), 0, atol=1e-6)
    joints = body.canonical_joints.numpy()
    for side, k in (("L", slice(0, 5)), ("R", slice(5, 10))):
        wrist, elbow = joints[body.joint_index(f"wrist.{side}")], joints[body.joint_index(f"lowerarm01.{side}")]
        forearm = (wrist - elbow) / np.linalg.norm(wrist - elbow)
        reach = (tips[k] - wrist) @ forearm
        assert (reach > 0.04).all() and (reach < 0.25).all()  # beyond the wrist, within a hand's length


def test_dress_follows_the_torso_not_the_arms(body):
    garment, start = dress(body, "dress", 0.06)
    arms = [i for i, n in enumerate(body.joint_names) if n.startswith(("upperarm", "lowerarm", "wrist", "finger"))]
    assert float(garment.skin_weights[:, arms].sum(1).max()) < 1e-6
    torch.testing.assert_close(garment.skin_weights.sum(1), torch.ones(garment.verts.shape[0]))
    assert start.shape == (1, body.num_joints, 3, 3)


@pytest.mark.parametrize("sequence", sorted(SEQUENCES))
def test_choreography_is_continuous_and_walks_a_circle(body, sequence):
    fps = 30.0
    motion = named_motion(sequence, body, fps, sum(s.duration for s in SEQUENCES[sequence]))
    step = motion.transl.diff(dim=0).norm(dim=1)
    assert float(step.max()) < 2.0 / fps  # under 2 m/s: no jump at the cross-fade
    rel = motion.poses[:-1].transpose(-1, -2) @ motion.poses[1:]
    angle = torch.arccos(((rel.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2).clamp(-1, 1))
    assert float(angle.max()) < 0.35  # < 10 rad/s on every joint
    circle = compose(body, (Segment("walk", 4.0, 360.0),), fps)
    start, end = circle.transl[0], circle.transl[-1]
    assert float(circle.transl[:, [0, 2]].norm(dim=1).max()) > 0.5  # it went somewhere
    assert float((end - start)[[0, 2]].norm()) < 0.1  # and came back round
    facing = circle.poses[:, 0] @ torch.tensor([0.0, 0.0, 1.0])
    assert float(facing[-1] @ facing[0]) > 0.9  # facing the way it started
    assert "walk_turn" in motion_names() and "jumping_jacks" not in motion_names()

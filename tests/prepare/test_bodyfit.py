"""The body fit on landmarks made from a known Anny pose (no MediaPipe): it recovers the joints."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from monocloth_warp.errors import UserError
from monocloth_warp.prepare.bodyfit import (
    JOINT_LANDMARKS,
    LANDMARK_OFFSETS,
    BodyFitConfig,
    _edge_samples,
    fit_body,
    landmark_offset,
    load_poses,
)
from monocloth_warp.prepare.detect import LANDMARK_NAMES, Landmarks


def _camera_points(viewmats, points):
    return np.einsum("nij,nkj->nki", viewmats[:, :3, :3], points) + viewmats[:, None, :3, 3]


@pytest.mark.parametrize("offsets", [True, False])
def test_fit_recovers_joints_from_exact_landmarks(offsets, tiny_subject, anny_star):
    """Landmarks where the fit's model puts them: at the joints moved by LANDMARK_OFFSETS (as MediaPipe's
    sit), or at the joints themselves with the offsets off."""
    body = anny_star
    n = 4
    views = tiny_subject.frames
    pose, transl = tiny_subject.poses["pose"][:n].float(), tiny_subject.poses["transl"][:n].float()
    with torch.no_grad():
        transforms, joints = body.posed_bones(pose, None, transl)
    K, viewmats = views.Ks[:n].double().numpy(), views.viewmats[:n].double().numpy()
    cam = _camera_points(viewmats, joints.numpy())
    points = np.zeros((n, 33, 2), np.float32)
    world = np.zeros((n, 33, 3), np.float32)
    visibility = np.zeros((n, 33), np.float32)
    for lm, joint in JOINT_LANDMARKS.items():
        k, j = LANDMARK_NAMES.index(lm), body.data.bone(joint, "drive")
        mark = joints[:, j] + (transforms[:, j, :3, :3] @ torch.tensor(landmark_offset(lm)) if offsets else 0.0)
        at = _camera_points(viewmats, mark[:, None].numpy())[:, 0]
        points[:, k] = (at[:, :2] / at[:, 2:]) * K[:, [0, 1], [0, 1]] + K[:, :2, 2]
        world[:, k] = at
        visibility[:, k] = 1.0
    hips = 0.5 * (world[:, LANDMARK_NAMES.index("left_hip")] + world[:, LANDMARK_NAMES.index("right_hip")])
    world -= hips[:, None]
    landmarks = Landmarks(points, visibility, world, np.ones(n, bool))
    masks = views.masks[:n].numpy().astype(bool)
    config = BodyFitConfig(root_iterations=30, iterations=120, landmark_offsets=offsets)
    ids = [body.data.bone(j, "drive") for j in JOINT_LANDMARKS.values()]

    def joint_error(fit):
        with torch.no_grad():
            mine = body.joints(torch.as_tensor(fit.pose), torch.as_tensor(fit.phenotype, dtype=torch.float32)[None],
                               torch.as_tensor(fit.transl)).numpy()  # fmt: skip
        return np.linalg.norm(_camera_points(viewmats, mine)[:, ids] - cam[:, ids], axis=-1)

    fit = fit_body(body, landmarks, masks, K, viewmats, config)
    assert fit.pose.shape == (n, body.num_joints, 3, 3) and fit.transl.shape == (n, 3)
    assert ((fit.phenotype >= 0) & (fit.phenotype <= 1)).all()
    error = joint_error(fit)
    # Without alignment: the fit places the body itself (depth from the torso's length).
    assert np.median(error) < 0.06, np.median(error)
    if offsets:  # the same landmarks read as the joints themselves place the joints worse
        plain = joint_error(fit_body(body, landmarks, masks, K, viewmats, replace(config, landmark_offsets=False)))
        assert np.median(error) < np.median(plain)


def test_landmark_offsets_are_mirrored_on_the_right():
    for lm in JOINT_LANDMARKS:
        side, part = lm.split("_", 1)
        x, y, z = LANDMARK_OFFSETS[part]
        assert landmark_offset(lm) == ((x, y, z) if side == "left" else (-x, y, z))
    assert max(abs(v) for o in LANDMARK_OFFSETS.values() for v in o) < 0.05, "a few centimetres, not more"


def test_load_poses_accepts_rotvecs_and_checks_shapes(tmp_path):
    np.savez(tmp_path / "p.npz", pose_rotvec=np.zeros((2, 104, 3)), transl=np.ones((2, 3)))
    pose, transl, phenotype = load_poses(tmp_path / "p.npz", 2, 104)
    np.testing.assert_allclose(pose, np.broadcast_to(np.eye(3), (2, 104, 3, 3)))
    assert phenotype is None and (transl == 1).all()
    np.savez(tmp_path / "q.npz", transl=np.ones((2, 3)))
    with pytest.raises(UserError, match="expected pose"):
        load_poses(tmp_path / "q.npz", 2, 104)


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("iterations", -1, "iterations must be >= 0"),
        ("vertices", 8, "vertices and mask_points >= 16"),
        ("edge_points", -1, "edge_points must be >= 0"),
        ("lr", 0.0, "lr must be > 0"),
        ("silhouette", -1.0, "the weight silhouette must be >= 0"),
        ("landmark_sigma", 0.0, "landmark_sigma must be > 0"),
    ],
)
def test_config_rejects_bad_values(field, value, message):
    with pytest.raises(ValueError, match=message):
        BodyFitConfig(**{field: value})


def test_edge_samples_lie_on_the_outline():
    yy, xx = np.mgrid[:64, :64] + 0.5
    disc = (xx - 32) ** 2 + (yy - 30) ** 2 < 20**2
    points = _edge_samples(disc, 50)
    assert points.shape == (50, 2)
    radius = np.hypot(points[:, 0] - 32, points[:, 1] - 30)
    assert np.abs(radius - 20).max() < 1.5, radius
    # Spread around the whole outline, not bunched on one side.
    angles = np.sort(np.arctan2(points[:, 1] - 30, points[:, 0] - 32))
    assert np.diff(np.concatenate([angles, angles[:1] + 2 * np.pi])).max() < 0.5

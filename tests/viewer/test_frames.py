"""The timeline's posing: FramePoser's packed splats and Gaussians are drive_frame's, and the viewer's
timeline poses through it (its SequenceDriver), not frame by frame through drive_frame."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from monocloth_warp.avatar import AvatarConfig, GaussianAvatar
from monocloth_warp.avatar.animate import truncate
from monocloth_warp.avatar.drive import drive_frame, window_indices, window_position
from monocloth_warp.avatar.drive_frames import SequenceDriver
from monocloth_warp.avatar.garment import AvatarGarment, physics_tensor
from monocloth_warp.avatar.shading import ShadingConfig
from monocloth_warp.avatar.template import template_from_body
from monocloth_warp.body import builtin_motion
from monocloth_warp.cloth import ClothSolverConfig
from monocloth_warp.viewer.frames import FramePoser, Sequence, canonical_rotations, posed_splats
from monocloth_warp.viewer.splats import covariances, splat_frame, triangles


def unpack(buffer: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A splat buffer ``uint32 [N, 8]`` → centres float32 ``[N, 3]``, covariance triangles ``[N, 6]``
    (from float16) and RGBA uint8 ``[N, 4]``."""
    covs = np.ascontiguousarray(buffer[:, 4:7]).view(np.float16).astype(np.float32)
    return buffer[:, :3].view(np.float32), covs, np.ascontiguousarray(buffer[:, 7]).view(np.uint8).reshape(-1, 4)


def assert_same_splats(got, want) -> None:
    assert got.buffers.keys() == want.buffers.keys()
    for name in want.buffers:
        (means, covs, rgba), (means0, covs0, rgba0) = unpack(got.buffers[name]), unpack(want.buffers[name])
        np.testing.assert_allclose(means, means0, rtol=0, atol=1e-6, err_msg=name)
        np.testing.assert_allclose(covs, covs0, rtol=2e-3, atol=1e-7, err_msg=name)  # a float16 ulp
        assert np.abs(rgba.astype(int) - rgba0).max() <= 1, name  # a rounding step
    np.testing.assert_allclose(got.joints, want.joints, rtol=0, atol=1e-6)


def reference(poser: FramePoser, t: int):
    """Frame ``t`` as drive_frame poses it, packed as the viewer packed it before SequenceDriver."""
    seq = poser.sequence
    window = window_indices(t, poser.half_width, seq.num_frames)
    with torch.no_grad():
        driven = drive_frame(
            poser.avatar, poser.body, seq.poses[window], seq.poses[t : t + 1], seq.transl[t : t + 1],
            window_position(window, t), use_closim=poser.use_closim, window_transl=seq.transl[window],
        )  # fmt: skip
        joints = poser.body.joints(seq.poses[t : t + 1], transl=seq.transl[t : t + 1])[0]
    return driven.gaussians, splat_frame(driven.gaussians, poser.groups, joints)


@pytest.fixture(scope="module")
def sequence(anny_star):
    motion = truncate(builtin_motion("walk", anny_star), 6)
    return Sequence(motion.name, motion.poses, motion.transl, motion.fps)


AVATARS = {
    "anisotropic": {},
    "isotropic, opacity 1": {"isotropic": True, "learn_opacity": False},
    "shaded": {"shading": ShadingConfig(model="lambert")},
}


@pytest.mark.parametrize("config", AVATARS.values(), ids=AVATARS.keys())
def test_the_poser_packs_what_drive_frame_poses(anny_star, sequence, config):
    torch.manual_seed(0)
    template = template_from_body(anny_star, upsampled=False)
    avatar = GaussianAvatar(template, AvatarConfig(triplane_resolution=16, **config))
    y = avatar.t_verts[:, 1]
    avatar.set_cloth((y < 0.1) & (y > -0.7) & (avatar.t_parts == 0))
    with torch.no_grad():
        avatar.triplane.planes.normal_(0.0, 0.5)
        avatar.rotation.normal_()
        avatar.closim.mlp[-1].weight.mul_(300.0)
        avatar.body_mlp[-1].weight.mul_(300.0)
    poser = FramePoser(avatar.eval(), anny_star, sequence, window_seconds=0.1)
    assert poser.half_width == 3
    for t in (0, 1, 2, 5, 3):  # in order, then a jump back
        assert_same_splats(poser(t), reference(poser, t)[1])
    got = poser.gaussians(4)
    want, _ = reference(poser, 4)
    for name in ("means", "quats", "scales", "colors", "opacities"):
        torch.testing.assert_close(getattr(got, name), getattr(want, name), rtol=1e-5, atol=1e-6)


def test_posed_splats_ride_a_garment_mesh(anny_star, sequence):
    """An avatar with a garment mesh (here the template's lower-body band lifted off the skin, moved
    rigidly as a simulation might have moved it): the same splats as ``GaussianAvatar.posed``."""
    torch.manual_seed(0)
    template = template_from_body(anny_star, upsampled=False)
    avatar = GaussianAvatar(template, AvatarConfig(triplane_resolution=16))
    y = avatar.t_verts[:, 1]
    band = (y < 0.1) & (y > -0.7) & (avatar.t_parts == 0)
    avatar.set_cloth(band)
    rows = torch.nonzero(band)[:, 0]
    index = torch.full((avatar.num_gaussians,), -1, dtype=torch.int64)
    index[rows] = torch.arange(rows.numel())
    faces = index[template.faces[band[template.faces].all(1)]]
    garment = AvatarGarment(
        template.verts[rows] * torch.tensor([1.05, 1.0, 1.05]), faces, torch.arange(10),
        template.skin_indices[rows], template.skin_weights[rows], template.feature_influence[rows],
        physics_tensor(ClothSolverConfig(), 0.5),
    )  # fmt: skip
    avatar.attach_garment(garment)
    with torch.no_grad():
        avatar.rotation.normal_()
        avatar.offset.normal_(0.0, 0.01)
        avatar.closim.mlp[-1].weight.mul_(300.0)
    rest = avatar.t_verts[avatar.garment_index]
    turn = torch.linalg.matrix_exp(torch.tensor([[0.0, -0.3, 0.2], [0.3, 0.0, -0.1], [-0.2, 0.1, 0.0]]))
    moved = rest @ turn.T + torch.tensor([0.1, 0.2, -0.3])
    driver = SequenceDriver(avatar.eval(), anny_star, sequence.poses, sequence.transl, 2)
    (frame,) = driver.offsets([3])
    with torch.no_grad():
        means, covs, colors = posed_splats(avatar, frame, moved, canonical_rotations(avatar))
        want = avatar.posed(frame.bone_transforms, frame.cloth, frame.body, None, moved)
    torch.testing.assert_close(means, want.means, rtol=0, atol=1e-6)
    torch.testing.assert_close(covs, triangles(covariances(want.quats, want.scales)), rtol=1e-4, atol=1e-9)
    torch.testing.assert_close(colors, want.colors)
    assert (means[avatar.garment_index] - moved).norm(dim=1).max() < 0.1  # on the moved mesh


def test_the_timeline_shows_drive_frames_through_the_sequence_driver(tiny_avatar_path, monkeypatch):
    pytest.importorskip("viser", reason="the viewer extra (viser) is not installed: pip install -e '.[viewer]'")
    from monocloth_warp.viewer import view_avatar

    asked: list[list[int]] = []
    offsets = SequenceDriver.offsets

    def counted(self, frames):
        asked.append(list(frames))
        return offsets(self, frames)

    monkeypatch.setattr(SequenceDriver, "offsets", counted)
    viewer = view_avatar(tiny_avatar_path, motions=["builtin:walk"], port=0, max_frames=4)
    try:
        frames = [viewer.cache.wait(t, timeout=120) for t in range(4)]
        assert viewer.errors == [] and isinstance(viewer.poser.driver, SequenceDriver)
        assert sorted(t for call in asked for t in call) == [0, 1, 2, 3]
        for t in (0, 3):
            assert_same_splats(frames[t], reference(viewer.poser, t)[1])
        viewer.gui_frame.value = 2
        np.testing.assert_array_equal(viewer.handles["body"].buffer, frames[2].buffers["body"])
    finally:
        viewer.close()
        viewer.server.stop()

"""``view_avatar`` on the tiny fitted avatar: the server starts on a free port, serves viser's page,
and a websocket client receives the avatar's splats, one node per part, every Gaussian once."""

from __future__ import annotations

import threading
import urllib.request

import numpy as np
import pytest
import torch

pytest.importorskip("viser", reason="the viewer extra (viser) is not installed: pip install -e '.[viewer]'")

from viser_client import splat_counts

from monocloth_warp.avatar.io import load_avatar
from monocloth_warp.viewer import view_avatar
from monocloth_warp.viewer.avatar_view import CLOTH_PROB, RASTERISER, SUBJECT_FRAMES
from monocloth_warp.viewer.splats import part_groups


@pytest.fixture(scope="module")
def viewer(tiny_avatar_path, tiny_subject):
    viewer = view_avatar(tiny_avatar_path, subject_path=tiny_subject.root, port=0, max_frames=4)
    yield viewer
    viewer.close()
    viewer.server.stop()


def test_serves_the_page_and_the_splats_of_every_part(viewer, tiny_avatar_path):
    port = viewer.server.get_port()
    assert port > 0
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=30) as response:
        assert response.status == 200
        assert b"<html" in response.read().lower()
    assert viewer.cache.wait(0, timeout=120) is not None
    avatar, _ = load_avatar(tiny_avatar_path)
    groups = {name: len(index) for name, index in part_groups(avatar.t_parts, avatar.cloth).items() if len(index)}
    names = {f"/avatar/{name}" for name in groups}
    counts = splat_counts(f"ws://127.0.0.1:{port}", names, timeout=60)
    assert counts == {f"/avatar/{name}": n for name, n in groups.items()}
    assert sum(counts.values()) == avatar.num_gaussians
    assert viewer.errors == []


def test_timeline_frames_move_the_splats_and_the_skeleton(viewer):
    first, second = viewer.cache.wait(0, timeout=120), viewer.cache.wait(3, timeout=120)
    assert viewer.gui_motion.value == SUBJECT_FRAMES and viewer.cache.count == 4
    body = first.buffers["body"][:, :3].view(np.float32)
    assert not np.array_equal(body, second.buffers["body"][:, :3].view(np.float32))
    viewer.gui_frame.value = 3
    np.testing.assert_array_equal(viewer.handles["body"].buffer, second.buffers["body"])
    child = np.flatnonzero(np.asarray(viewer.body.parents) >= 0)
    np.testing.assert_allclose(viewer.handles["skeleton"].points[:, 1], second.joints[child], atol=1e-6)


def test_cloth_probability_colours_and_part_toggles(viewer):
    frame = viewer.cache.wait(viewer.frame, timeout=120)
    viewer.gui_colour.value = CLOTH_PROB
    try:
        buffer = viewer.handles["body"].buffer
        np.testing.assert_array_equal(buffer[:, :7], frame.buffers["body"][:, :7])
        np.testing.assert_array_equal(buffer[:, 7], viewer.prob_words["body"])
    finally:
        viewer.gui_colour.value = "colour"
    viewer.gui_groups["face"].value = False
    assert not viewer.handles["face"].visible and viewer.handles["body"].visible
    viewer.gui_groups["face"].value = True
    assert viewer.handles["face"].visible


def test_rasteriser_image_and_the_video_beside_our_render(viewer, tiny_subject):
    views = tiny_subject.frames
    image = viewer.rasterise(0, views.viewmats[0].numpy(), views.Ks[0].numpy(), views.width, views.height)
    assert image.shape == (views.height, views.width, 3) and image.dtype == np.uint8
    ours = image.min(axis=2) < 250
    mask = views.masks[0].numpy()
    # The avatar lands on its subject's mask (a 4-step fit: blurred, wider than the person).
    assert (ours & mask).sum() / mask.sum() > 0.8 and (ours & mask).sum() / ours.sum() > 0.3, (ours.sum(), mask.sum())
    viewer.gui_frame.value = 1
    assert viewer.renders.idle(timeout=120)
    video = viewer.gui_video.image
    assert video.shape == (views.height, 2 * views.width, 3)
    np.testing.assert_array_equal(video[:, : views.width], views.images[int(viewer.sequence.views[1])].numpy())
    viewer.gui_renderer.value = RASTERISER
    assert not viewer.handles["body"].visible
    viewer.gui_renderer.value = "viser splats"
    assert viewer.handles["body"].visible


def test_a_builtin_motion_on_the_timeline(viewer):
    viewer.gui_motion.value = "builtin:walk"
    try:
        assert viewer.cache.count == 4 and viewer.sequence.views is None
        assert viewer.cache.wait(2, timeout=120) is not None
        assert not viewer.gui_video.visible
    finally:
        viewer.gui_motion.value = SUBJECT_FRAMES
    assert viewer.cache.wait(0, timeout=120) is not None and viewer.gui_video.visible


def test_a_render_queued_before_the_timeline_changes_is_dropped(viewer):
    """A render job runs later on the renders' thread: one asked for on the subject's frames must not
    read the next motion's frames (whose sequence has no video views) once that motion is on screen."""
    assert viewer.cache.wait(0, timeout=120) is not None and viewer.sequence.views is not None
    viewer.show(0)
    errors = len(viewer.errors)
    go = threading.Event()
    viewer.renders.submit("hold", lambda: go.wait(60))  # the renders' thread is busy with this
    viewer._refresh_images()  # queues the video panel's render of the subject's frame
    viewer.gui_motion.value = "builtin:walk"
    try:
        assert viewer.sequence.views is None
        go.set()
        assert viewer.renders.idle(timeout=120)
        assert viewer.errors[errors:] == []
    finally:
        go.set()
        viewer.gui_motion.value = SUBJECT_FRAMES
    assert viewer.cache.wait(0, timeout=120) is not None


def test_clothing_transfer_preview(viewer, tiny_avatar_path):
    own = viewer.avatar
    viewer.wear(str(tiny_avatar_path))
    assert viewer.avatar is not own and int(viewer.avatar.cloth.sum()) > 0
    assert viewer.cache.wait(0, timeout=120) is not None
    viewer.own_garment()
    assert viewer.avatar is own
    assert torch.equal(viewer.avatar.cloth, own.cloth) and viewer.errors == []

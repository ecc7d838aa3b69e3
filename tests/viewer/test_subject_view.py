"""``monocloth view SUBJECT_DIR``: the subject's frames, masks, labels, cameras, posed body and
ground-truth meshes on a timeline."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("viser", reason="the viewer extra (viser) is not installed: pip install -e '.[viewer]'")

from viser_client import decode

from monocloth_warp.viewer import view_subject


@pytest.fixture(scope="module")
def viewer(tiny_subject, anny_star):
    viewer = view_subject(tiny_subject.root, port=0)
    yield viewer
    viewer.close()
    viewer.server.stop()


def test_frames_masks_labels_and_meshes_follow_the_timeline(viewer, tiny_subject):
    views = tiny_subject.frames
    assert viewer.body is not None
    assert set(viewer.handles) >= {"camera", "body", *(f"gt/{n}" for n in tiny_subject.meshes)}
    image = viewer.gui_image.image
    assert image.shape == (views.height, 2 * views.width, 3)
    mask = views.masks[0].numpy()
    np.testing.assert_array_equal(image[:, : views.width][mask], views.images[0].numpy()[mask])
    body = viewer.handles["body"].vertices.copy()
    viewer.gui_frame.value = 5
    assert not np.allclose(body, viewer.handles["body"].vertices)
    garment = viewer.handles["gt/garment"].vertices
    np.testing.assert_allclose(garment, tiny_subject.meshes["garment"].verts[5].numpy(), atol=1e-6)
    # The stored pose puts the body where the synthetic subject's own body mesh is.
    assert np.abs(viewer.handles["body"].vertices - tiny_subject.meshes["body"].verts[5].numpy()).max() < 0.02


def test_a_browser_receives_the_scene(viewer):
    import viser
    import websockets.sync.client

    url = f"ws://127.0.0.1:{viewer.server.get_port()}"
    names = set()
    with websockets.sync.client.connect(url, subprotocols=[f"viser-v{viser.__version__}"], max_size=None) as ws:
        for _ in range(20):
            try:
                names |= {m.get("name") for m in decode(ws.recv(timeout=5))}
            except TimeoutError:
                break
            if {"/body", "/frame_camera"} <= names:
                break
    assert {"/body", "/frame_camera", "/gt/garment"} <= names

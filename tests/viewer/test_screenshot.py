"""The page in headless Chromium (Debian's ``chromium``, software WebGL): the browser's own splat
render of the tiny avatar, taken from the subject's first camera, is not blank and its silhouette
lies on the avatar's projected mask (our rasteriser's alpha from the same camera)."""

from __future__ import annotations

import shutil
import subprocess
import time

import numpy as np
import pytest
import torch

pytest.importorskip("viser", reason="the viewer extra (viser) is not installed: pip install -e '.[viewer]'")

from monocloth_warp.avatar.render import render
from monocloth_warp.viewer import view_avatar
from monocloth_warp.viewer.cameras import pose_of_viewmat, vertical_fov

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
SIZE = 4  # the screenshot is SIZE× the tiny subject's 48×48 frames, from the same camera
FLAGS = ["--headless=new", "--no-sandbox", "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
         "--window-size=800,600", "--disable-gpu-sandbox"]  # fmt: skip


@pytest.mark.slow
@pytest.mark.skipif(CHROMIUM is None, reason="no chromium on PATH (Debian: apt-get install chromium)")
def test_the_browser_draws_the_avatar_on_its_mask(tiny_avatar_path, tiny_subject, tmp_path):
    viewer = view_avatar(tiny_avatar_path, subject_path=tiny_subject.root, port=0, max_frames=2)
    browser = None
    try:
        viewer.gui_cameras.value = False
        viewer.gui_skeleton.value = False
        assert viewer.cache.wait(0, timeout=120) is not None
        url = f"http://127.0.0.1:{viewer.server.get_port()}/"
        log = (tmp_path / "chromium.log").open("w")
        browser = subprocess.Popen([CHROMIUM, *FLAGS, f"--user-data-dir={tmp_path / 'profile'}", url],
                                   stdout=subprocess.DEVNULL, stderr=log)  # fmt: skip
        deadline = time.monotonic() + 120
        while not viewer.server.get_clients() and time.monotonic() < deadline:
            time.sleep(0.5)
        assert viewer.server.get_clients(), f"chromium did not connect (see {tmp_path / 'chromium.log'})"
        client = next(iter(viewer.server.get_clients().values()))
        views = tiny_subject.frames
        width, height = SIZE * views.width, SIZE * views.height
        wxyz, position = pose_of_viewmat(views.viewmats[0].numpy())
        fov = vertical_fov(views.Ks[0].numpy(), views.height)
        # The scene's backlog reaches the page after a while (longer on a loaded machine): render
        # until something is drawn, or give the last (blank) render to the assertions below.
        deadline = time.monotonic() + 120
        while True:
            time.sleep(3.0)
            shot = client.get_render(height, width, wxyz=wxyz, position=position, fov=fov, transport_format="png",
                                     timeout=180)  # fmt: skip
            if (shot[..., 3] > 127).mean() > 0.01 or time.monotonic() > deadline:
                break
    finally:
        if browser is not None:
            browser.terminate()
            browser.wait(timeout=30)
        viewer.close()
        viewer.server.stop()
    assert shot.shape == (height, width, 4)
    drawn = shot[..., 3] > 127  # PNG renders are transparent where nothing is drawn
    K = views.Ks[0].clone()
    K[:2] *= SIZE
    with torch.no_grad():
        out = render(viewer.posed(0), views.viewmats[:1].float(), K[None].float(), width, height, torch.ones(3),
                     channels="rgb")  # fmt: skip
    mask = out.alpha[0, ..., 0].numpy() > 0.5
    assert 0.01 < drawn.mean() < 0.9, f"a blank (or full) render: {drawn.mean():.3f} of the pixels drawn"
    # Our mask is the wider (a 4-step fit's faint fringes pass alpha ½; the browser cuts splats off
    # sooner, but fills the gaps between arms and torso at 48² a little): most of what the browser
    # draws is on it, and it covers a good part of it (measured: 0.81 and 0.42).
    inside, iou = (drawn & mask).sum() / drawn.sum(), (drawn & mask).sum() / (drawn | mask).sum()
    assert inside > 0.7 and iou > 0.3, (
        f"the browser's silhouette is off the avatar's projected mask: {inside=:.2f} {iou=:.2f}"
    )
    assert np.ptp(shot[drawn][:, :3]) > 20  # coloured, not a flat fill

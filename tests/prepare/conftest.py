"""Fixtures of the prepare tests: frames of the tiny synthetic subject as a folder, an mp4, user files."""

from __future__ import annotations

import cv2
import imageio.v2 as iio2
import numpy as np
import pytest

# MediaPipe needs a person of some size: the tiny subject's 48² frames are scaled up to this.
CLIP_SIZE = 192


def _frames(tiny_subject) -> tuple[np.ndarray, np.ndarray]:
    views = tiny_subject.frames
    images = np.stack(
        [cv2.resize(im, (CLIP_SIZE, CLIP_SIZE), interpolation=cv2.INTER_CUBIC) for im in views.images.numpy()]
    )
    masks = np.stack(
        [
            cv2.resize(m.astype(np.uint8), (CLIP_SIZE, CLIP_SIZE), interpolation=cv2.INTER_NEAREST)
            for m in views.masks.numpy()
        ]
    )
    return images, masks.astype(bool)


@pytest.fixture(scope="session")
def tiny_clip(tiny_subject, tmp_path_factory):
    """``(mp4 path, images [N, H, W, 3], true masks [N, H, W])`` of the tiny subject at 192²."""
    images, masks = _frames(tiny_subject)
    path = tmp_path_factory.mktemp("clip") / "clip.mp4"
    with iio2.get_writer(path, format="FFMPEG", fps=30, codec="libx264", quality=9, macro_block_size=1) as w:
        for image in images:
            w.append_data(image)
    return path, images, masks

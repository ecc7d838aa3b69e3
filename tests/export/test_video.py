"""mp4 through the bundled ffmpeg: decode back and check frames, sizes, PNGs, atomicity."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from monocloth_warp.data.errors import Problems
from monocloth_warp.data.files import read_image
from monocloth_warp.export import read_video, write_video


def _frames(n=6, h=24, w=32):
    """Flat colours that change per frame, so decoding can tell the frames apart despite compression."""
    return [np.full((h, w, 3), (40 * i, 255 - 40 * i, 128), np.uint8) for i in range(n)]


def test_tiny_video_round_trip(tmp_path):
    frames = _frames()
    path = tmp_path / "out" / "anim.mp4"
    assert write_video(path, iter(frames), fps=12, total=len(frames), progress=False) == 6
    decoded, fps = read_video(path)
    assert decoded.shape == (6, 24, 32, 3) and fps == 12
    err = np.abs(decoded.astype(int) - np.stack(frames).astype(int)).mean(axis=(1, 2, 3))
    assert (err < 3).all()  # each decoded frame is its own source frame, in order
    assert [p.name for p in path.parent.iterdir()] == ["anim.mp4"]  # no temporary file left


def test_float_tensors_odd_size_and_png_frames(tmp_path):
    frames = [torch.full((17, 21, 3), v) for v in (0.0, 0.5, 1.0)]
    path = tmp_path / "f.mp4"
    write_video(path, frames, fps=5, png_dir=tmp_path / "png", progress=False)
    decoded, _ = read_video(path)
    assert decoded.shape == (3, 18, 22, 3)  # padded to even for yuv420p
    assert abs(decoded[1].mean() - 128) < 3 and decoded[2].min() > 245
    pngs = sorted(p.name for p in (tmp_path / "png").iterdir())
    assert pngs == ["frame_00000.png", "frame_00001.png", "frame_00002.png"]
    png = read_image(tmp_path / "png" / "frame_00001.png", Problems(tmp_path), "rgb", channels=3)
    assert png.shape == (17, 21, 3) and (png == 128).all()  # PNGs are exact and unpadded


def test_bad_frames_leave_nothing(tmp_path):
    path = tmp_path / "bad.mp4"
    frames = [*_frames(2), np.zeros((24, 30, 3), np.uint8)]
    with pytest.raises(ValueError, match=r"frames\[2\]: expected the size of frame 0, 32×24, got 30×24"):
        write_video(path, frames, progress=False)
    with pytest.raises(ValueError, match="at least one frame"):
        write_video(path, [], progress=False)
    with pytest.raises(ValueError, match=r"frames\[0\]: expected an \[H, W, 3\]"):
        write_video(path, [np.zeros((4, 4), np.uint8)], progress=False)
    with pytest.raises(TypeError, match="uint8 or float"):
        write_video(path, [np.zeros((4, 4, 3), np.int32)], progress=False)
    with pytest.raises(ValueError, match="fps"):
        write_video(path, _frames(1), fps=0)
    assert list(tmp_path.iterdir()) == []


def test_interrupted_render_keeps_the_previous_video(tmp_path):
    path = tmp_path / "v.mp4"
    write_video(path, _frames(3), progress=False)
    before = path.read_bytes()

    def rendering():
        yield from _frames(2)
        raise RuntimeError("renderer crashed")

    with pytest.raises(RuntimeError, match="renderer crashed"):
        write_video(path, rendering(), progress=False)
    assert path.read_bytes() == before and [p.name for p in tmp_path.iterdir()] == ["v.mp4"]

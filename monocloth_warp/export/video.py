"""Videos: H.264 ``.mp4`` from a stream of frames with the ffmpeg binary bundled by imageio-ffmpeg.

The file is written under a temporary name beside the target and moved into place only when every
frame is encoded, so a crash or an interrupt never leaves a truncated video behind. H.264 in
yuv420p (what every player and browser decodes) needs even frame sizes: an odd width or height is
padded by repeating the last column or row.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import imageio_ffmpeg
import numpy as np
import torch
from tqdm.auto import tqdm

from monocloth_warp.data.files import atomic_output, write_png

Frame = np.ndarray | torch.Tensor


def to_uint8_frame(frame: Frame, index: int = 0) -> np.ndarray:
    """One ``[H, W, 3]`` frame (uint8, or float in [0, 1]; numpy or a tensor on any device) → uint8 RGB."""
    f = frame.detach().cpu().numpy() if isinstance(frame, torch.Tensor) else np.asarray(frame)
    if f.ndim != 3 or f.shape[2] != 3:
        raise ValueError(f"frames[{index}]: expected an [H, W, 3] RGB frame, got shape {list(f.shape)}")
    if f.dtype == np.uint8:
        return np.ascontiguousarray(f)
    if not np.issubdtype(f.dtype, np.floating):
        raise TypeError(f"frames[{index}]: expected uint8 or float in [0, 1], got {f.dtype}")
    return np.round(np.clip(np.nan_to_num(f, nan=0.0), 0.0, 1.0) * 255).astype(np.uint8)


def _even(frame: np.ndarray) -> np.ndarray:
    h, w = frame.shape[:2]
    if h % 2 == 0 and w % 2 == 0:
        return frame
    return np.pad(frame, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge")


def write_video(
    path: str | Path,
    frames: Iterable[Frame],
    fps: float = 30.0,
    *,
    crf: int = 18,
    png_dir: str | Path | None = None,
    total: int | None = None,
    progress: bool = True,
) -> int:
    """Encode ``frames`` into an H.264 mp4 at ``path``; returns the number of frames written.

    Args:
        frames: any iterable (a generator rendering on the fly is fine) of ``[H, W, 3]`` RGB frames,
            uint8 or float in [0, 1], numpy arrays or tensors on any device; all the same size.
        fps: frames per second.
        crf: x264 constant rate factor, 0 (lossless) … 51; 18 is visually lossless.
        png_dir: also write each frame as ``frame_00000.png`` … into this folder (unpadded).
        total: number of frames, for the progress bar when ``frames`` has no ``len``.
        progress: show a tqdm progress bar.

    Raises:
        ValueError: no frames, frames of different sizes or shapes, or a bad argument; nothing is left
            at ``path`` then.
    """
    path = Path(path)
    if fps <= 0:
        raise ValueError(f"fps: expected > 0, got {fps}")
    if not 0 <= crf <= 51:
        raise ValueError(f"crf: expected an x264 quality in [0, 51], got {crf}")
    if total is None and hasattr(frames, "__len__"):
        total = len(frames)
    count, size = 0, None
    with atomic_output(path) as tmp:
        writer = None
        try:
            for i, frame in enumerate(tqdm(frames, total=total, disable=not progress, desc=path.name, unit="frame")):
                rgb = to_uint8_frame(frame, i)
                if size is None:
                    size = rgb.shape[:2]
                    h, w = _even(rgb).shape[:2]
                    writer = imageio_ffmpeg.write_frames(
                        str(tmp), (w, h), fps=fps, codec="libx264", quality=None, macro_block_size=1,
                        output_params=["-crf", str(crf), "-movflags", "+faststart"],
                    )  # fmt: skip
                    writer.send(None)  # start ffmpeg
                elif rgb.shape[:2] != size:
                    want, got = f"{size[1]}×{size[0]}", f"{rgb.shape[1]}×{rgb.shape[0]}"
                    raise ValueError(f"frames[{i}]: expected the size of frame 0, {want}, got {got}")
                writer.send(_even(rgb))
                if png_dir is not None:
                    write_png(Path(png_dir) / f"frame_{i:05d}.png", rgb)
                count += 1
        finally:
            if writer is not None:
                writer.close()  # waits for ffmpeg to finish the file (or stops it after an error)
        if count == 0:
            raise ValueError("frames: expected at least one frame, got none")
    return count


def read_video(path: str | Path) -> tuple[np.ndarray, float]:
    """Decode a video: ``([T, H, W, 3] uint8 RGB frames, fps)`` (for checks and small clips)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such video file")
    reader = imageio_ffmpeg.read_frames(str(path))
    meta = next(reader)
    w, h = meta["size"]
    frames = [np.frombuffer(buf, np.uint8).reshape(h, w, 3) for buf in reader]
    return np.stack(frames) if frames else np.zeros((0, h, w, 3), np.uint8), float(meta["fps"])

"""Stage 1, decode: a video file or a folder of images → RGB frames at a working size.

A video is read with imageio's ffmpeg plugin (imageio-ffmpeg ships its own ffmpeg binary); a folder
is read in sorted file-name order. Frames are kept every ``stride``-th, at most ``max_frames``, and
scaled down (never up) so that the long side is ``size`` pixels.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from monocloth_warp.errors import UserError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")
DEFAULT_FPS = 30.0
# EXIF tag FocalLengthIn35mmFilm, in the Exif sub-IFD (0x8769).
_EXIF_IFD, _FOCAL_35MM = 0x8769, 0xA405


@dataclass(frozen=True)
class Frames:
    """Decoded frames.

    Attributes:
        images: ``[N, H, W, 3]`` uint8 RGB at the working size.
        names: ``N`` frame names (``000000``, … numbered by the source frame index).
        fps: frames per second after the stride.
        source_size: ``(width, height)`` of the source frames, before scaling.
        focal_35mm: the EXIF 35 mm-equivalent focal length of the first image (mm), or None.
    """

    images: np.ndarray
    names: list[str]
    fps: float
    source_size: tuple[int, int]
    focal_35mm: float | None = None

    @property
    def size(self) -> tuple[int, int]:
        """``(width, height)`` of the working frames."""
        return int(self.images.shape[2]), int(self.images.shape[1])


def working_size(width: int, height: int, size: int | None) -> tuple[int, int]:
    """``(width, height)`` scaled so the long side is at most ``size`` (aspect kept, rounded)."""
    if size is None or max(width, height) <= size:
        return width, height
    scale = size / max(width, height)
    return max(1, round(width * scale)), max(1, round(height * scale))


def _scaled(image: np.ndarray, size: int | None) -> np.ndarray:
    h, w = image.shape[:2]
    tw, th = working_size(w, h, size)
    if (tw, th) == (w, h):
        return np.ascontiguousarray(image)
    return cv2.resize(image, (tw, th), interpolation=cv2.INTER_AREA)


def _rgb(image: np.ndarray, where: str) -> np.ndarray:
    image = np.asarray(image)
    if image.dtype != np.uint8:
        if image.dtype == np.uint16:
            image = (image >> 8).astype(np.uint8)
        else:
            raise UserError(f"{where}: expected 8- or 16-bit images, got {image.dtype}")
    if image.ndim == 2:
        image = np.repeat(image[:, :, None], 3, axis=2)
    if image.ndim != 3 or image.shape[2] not in (3, 4):
        raise UserError(f"{where}: expected an RGB image, got shape {list(image.shape)}")
    return image[:, :, :3]


def exif_focal_35mm(path: Path) -> float | None:
    """The EXIF FocalLengthIn35mmFilm of an image (mm), or None when it has none."""
    from PIL import Image

    try:
        with Image.open(path) as im:
            value = im.getexif().get_ifd(_EXIF_IFD).get(_FOCAL_35MM)
    except (OSError, ValueError):
        return None
    return float(value) if value else None


def decode(
    source: str | Path,
    *,
    stride: int = 1,
    max_frames: int | None = None,
    size: int | None = 540,
    fps: float | None = None,
) -> Frames:
    """Decode a video file or a folder of images (see the module docstring).

    Args:
        source: a video file (anything ffmpeg reads) or a folder of images.
        stride: keep every ``stride``-th frame. max_frames: keep at most this many (None: all).
        size: long side of the working frames in pixels (None: the source size).
        fps: frame rate of a folder of images (default 30), or an override of the video's.
    """
    source = Path(source)
    if stride < 1:
        raise UserError(f"--stride: expected a positive integer, got {stride}")
    if max_frames is not None and max_frames < 1:
        raise UserError(f"--max-frames: expected a positive integer, got {max_frames}")
    if size is not None and size < 16:
        raise UserError(f"--size: expected a long side of at least 16 pixels, got {size}")
    if fps is not None and not fps > 0:
        raise UserError(f"--fps: expected a positive frame rate, got {fps}")
    if not source.exists():
        raise FileNotFoundError(f"{source}: no such video file or folder of images")
    if source.is_dir():
        return _decode_folder(source, stride, max_frames, size, fps)
    return _decode_video(source, stride, max_frames, size, fps)


def _decode_folder(folder: Path, stride: int, max_frames: int | None, size: int | None, fps: float | None) -> Frames:
    import imageio.v3 as iio

    files = sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise UserError(f"{folder}: no images ({', '.join(IMAGE_SUFFIXES)}) in the folder")
    picked = list(enumerate(files))[::stride][:max_frames]
    images, names, source_size = [], [], None
    for index, path in picked:
        try:
            image = _rgb(iio.imread(path), str(path))
        except (OSError, ValueError, RuntimeError) as err:
            if isinstance(err, UserError):
                raise
            raise UserError(f"{path}: cannot read the image ({err})") from err
        shape = (image.shape[1], image.shape[0])
        if source_size is None:
            source_size = shape
        elif shape != source_size:
            raise UserError(
                f"{path}: {shape[0]}×{shape[1]} pixels, the first image is {source_size[0]}×{source_size[1]}"
            )
        images.append(_scaled(image, size))
        names.append(f"{index:06d}")
    rate = (fps or DEFAULT_FPS) / stride
    return Frames(np.stack(images), names, rate, source_size, exif_focal_35mm(picked[0][1]))


def _decode_video(path: Path, stride: int, max_frames: int | None, size: int | None, fps: float | None) -> Frames:
    import imageio.v2 as iio2

    images, names, source_size = [], [], None
    try:
        reader = iio2.get_reader(path, format="FFMPEG")
    except Exception as err:  # imageio raises OSError, ValueError or its own errors for a bad file
        raise UserError(f"{path}: cannot decode the video ({_short(err)}); expected a video file ffmpeg reads "
                        "(mp4, mov, mkv, …) or a folder of images") from err  # fmt: skip
    try:
        rate = float(fps or reader.get_meta_data().get("fps") or DEFAULT_FPS)
        for index, frame in enumerate(reader):
            if index % stride:
                continue
            image = _rgb(frame, str(path))
            source_size = source_size or (image.shape[1], image.shape[0])
            images.append(_scaled(image, size))
            names.append(f"{index:06d}")
            if max_frames is not None and len(images) >= max_frames:
                break
    except UserError:
        raise
    except Exception as err:
        where = f"after frame {len(images) * stride - stride}" if images else "at its first frame"
        raise UserError(f"{path}: cannot decode the video {where} ({_short(err)})") from err
    finally:
        reader.close()
    if not images:
        raise UserError(f"{path}: the video has no frames")
    return Frames(np.stack(images), names, rate / stride, source_size)


def _short(err: BaseException) -> str:
    text = " ".join(str(err).split())
    return text if len(text) <= 160 else text[:157] + "…"

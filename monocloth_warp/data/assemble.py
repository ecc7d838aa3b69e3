"""The subject a dataset loader returns, built one way for every layout.

A loader (NeuMan, PeopleSnapshot, X-Humans, a folder of frames) reads its own files into numpy arrays
and collects problems; :func:`assemble_subject` then reads the frames' priors (:func:`~.priors.read_priors`),
raises every problem found (one :class:`~.errors.SubjectError`), and wraps the arrays as tensors in a
:class:`~.subject.Subject`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .errors import Problems
from .priors import Priors, read_priors
from .subject import Body, Subject, Views


def assemble_subject(
    *,
    name: str,
    source: str,
    root: Path,
    fps: float,
    stems: Sequence[str],
    views: Mapping[str, np.ndarray],
    poses: Mapping[str, np.ndarray],
    body: Body,
    splits: Mapping[str, np.ndarray],
    priors: Priors,
    problems: Problems,
    ground_truth: Mapping[str, tuple[np.ndarray, str]] | None = None,
    metadata: dict[str, Any] | None = None,
) -> Subject:
    """A loader's :class:`Subject` from its numpy arrays.

    Args:
        name, source, root, fps: as in :class:`Subject`.
        stems: the frames' names (file stems, which the priors are looked up by), one per frame.
        views: ``images [N, H, W, 3]`` uint8, ``masks [N, H, W]`` bool, ``Ks [N, 3, 3]``, ``viewmats
            [N, 4, 4]`` float64.
        poses: body-model parameters per frame; body: the body model and shape; splits: split name →
            frame positions (int64).
        priors: where the parsing, normal and depth priors are (read for ``stems`` at the images' size).
        problems: the loader's problems so far; raised, with the priors', before anything is built.
        ground_truth: channel → (array, source) the dataset itself provides (e.g. rendered depths),
            used where no prior gives that channel.
        metadata: the subject's metadata (default none).
    """
    size = (views["images"].shape[2], views["images"].shape[1])
    extra, sources = read_priors(priors, stems, size, problems)
    problems.raise_if_any()
    for channel, (array, what) in (ground_truth or {}).items():
        extra.setdefault(channel, torch.from_numpy(array))
        sources.setdefault(channel, what)
    frames = Views(
        names=tuple(stems),
        frame_index=torch.arange(len(stems)),
        **{k: torch.from_numpy(v) for k, v in views.items()},
        **extra,
    )
    return Subject(
        name=name,
        source=source,
        root=root,
        fps=fps,
        frames=frames,
        poses={k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in poses.items()},
        body=body,
        splits={k: torch.from_numpy(v) for k, v in splits.items()},
        channel_sources=sources,
        metadata={} if metadata is None else metadata,
    )


__all__ = ["assemble_subject"]

"""The in-memory subject: one representation for every dataset format.

A :class:`Subject` is a monocular video of one person — frames with image, person mask, camera and
body pose, optional per-pixel cloth labels, normals and depth (ground truth for synthetic subjects,
priors from an estimator otherwise) — with train/test splits by frame, optional ground-truth meshes
and optional novel-view images of test frames.

Conventions: OpenCV cameras (x right, y down, z forward), ``viewmats`` world→camera, pixel centres
at +0.5, metres. Normals are unit vectors in each view's camera frame (zero vector = none); depth
is camera-space z in metres (0 = none). All tensors live on the CPU; move what you need.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

# The documented label map of cloth-label images (docs/subject_format.md). A subject may declare its own.
DEFAULT_LABEL_MAP: dict[str, int] = {
    "background": 0,
    "body": 1,
    "upper_garment": 2,
    "lower_garment": 3,
    "full_garment": 4,
    "hair": 5,
    "shoes": 6,
}
DEFAULT_CLOTH_CLASSES: tuple[str, ...] = ("upper_garment", "lower_garment", "full_garment")


def _require(cond: bool, message: str) -> None:
    if not cond:
        raise ValueError(message)


@dataclass(frozen=True)
class Views:
    """Images of the subject, one entry per (time frame, camera) pair, all of one size H×W.

    Attributes:
        names: ``M`` unique view names.
        frame_index: [M] int64, the time frame each view shows (index into the subject's frames).
        images: [M, H, W, 3] uint8 RGB.
        masks: [M, H, W] bool, True on the person.
        Ks: [M, 3, 3] float64 intrinsics.
        viewmats: [M, 4, 4] float64 world→camera (OpenCV).
        labels: [M, H, W] uint8 cloth-label map (the subject's ``label_map``), or None.
        normals: [M, H, W, 3] float32 camera-frame unit normals, zero where unknown, or None.
        depths: [M, H, W] float32 camera-space z in metres, 0 where unknown, or None.
    """

    names: tuple[str, ...]
    frame_index: torch.Tensor
    images: torch.Tensor
    masks: torch.Tensor
    Ks: torch.Tensor
    viewmats: torch.Tensor
    labels: torch.Tensor | None = None
    normals: torch.Tensor | None = None
    depths: torch.Tensor | None = None

    def __post_init__(self) -> None:
        m = len(self.names)
        _require(len(set(self.names)) == m, "Views.names: names must be unique")
        _require(
            self.images.dtype == torch.uint8 and self.images.dim() == 4 and self.images.shape[3] == 3,
            f"Views.images: expected uint8 [M, H, W, 3], got {self.images.dtype} {list(self.images.shape)}",
        )
        h, w = self.images.shape[1:3]
        _require(self.images.shape[0] == m, f"Views.images: expected {m} views, got {self.images.shape[0]}")
        specs = {
            "frame_index": (self.frame_index, torch.int64, [m]),
            "masks": (self.masks, torch.bool, [m, h, w]),
            "Ks": (self.Ks, torch.float64, [m, 3, 3]),
            "viewmats": (self.viewmats, torch.float64, [m, 4, 4]),
            "labels": (self.labels, torch.uint8, [m, h, w]),
            "normals": (self.normals, torch.float32, [m, h, w, 3]),
            "depths": (self.depths, torch.float32, [m, h, w]),
        }
        for name, (t, dtype, shape) in specs.items():
            if t is None:
                continue
            _require(
                t.dtype == dtype and list(t.shape) == shape,
                f"Views.{name}: expected {str(dtype).replace('torch.', '')} {shape}, "
                f"got {str(t.dtype).replace('torch.', '')} {list(t.shape)}",
            )

    def __len__(self) -> int:
        return len(self.names)

    def __repr__(self) -> str:
        extra = [c for c in ("labels", "normals", "depths") if getattr(self, c) is not None]
        return f"Views({len(self)} of {self.width}×{self.height}, channels={['images', 'masks', *extra]})"

    @property
    def height(self) -> int:
        return int(self.images.shape[1])

    @property
    def width(self) -> int:
        return int(self.images.shape[2])

    def select(self, index: torch.Tensor | list[int]) -> Views:
        """The views at ``index`` (a list or int64 tensor of positions), in that order."""
        index = torch.as_tensor(index, dtype=torch.int64)

        def pick(t: torch.Tensor | None) -> torch.Tensor | None:
            return None if t is None else t[index]

        return Views(
            names=tuple(self.names[i] for i in index.tolist()),
            frame_index=self.frame_index[index],
            images=self.images[index],
            masks=self.masks[index],
            Ks=self.Ks[index],
            viewmats=self.viewmats[index],
            labels=pick(self.labels),
            normals=pick(self.normals),
            depths=pick(self.depths),
        )


@dataclass(frozen=True)
class Body:
    """Which body model the poses are for and the subject's shape parameters.

    ``model`` is a body-model id: ``"anny"``, ``"smpl"``, ``"smplx"`` or ``"unknown"``. ``shape``
    maps parameter names (e.g. ``"betas"`` [10], Anny phenotypes) to float64 tensors.
    """

    model: str
    shape: dict[str, torch.Tensor] = field(default_factory=dict)
    gender: str = "neutral"


@dataclass(frozen=True)
class MeshSequence:
    """A ground-truth mesh over the frames, with fixed topology.

    Attributes:
        label: the label-map class the mesh belongs to (e.g. ``"body"``, ``"full_garment"``).
        verts: [N, V, 3] float32 world-space positions in metres, one set per frame.
        faces: [F, 3] int64 triangles.
    """

    label: str
    verts: torch.Tensor
    faces: torch.Tensor


@dataclass(frozen=True)
class Frame:
    """One frame of a subject (views into the subject's tensors; see :class:`Views` for shapes)."""

    index: int
    name: str
    image: torch.Tensor  # [H, W, 3] uint8
    mask: torch.Tensor  # [H, W] bool
    K: torch.Tensor  # [3, 3] float64
    viewmat: torch.Tensor  # [4, 4] float64 world→camera
    pose: dict[str, torch.Tensor]  # each of the shape the subject declares per frame
    labels: torch.Tensor | None  # [H, W] uint8
    normal: torch.Tensor | None  # [H, W, 3] float32
    depth: torch.Tensor | None  # [H, W] float32


@dataclass(frozen=True)
class Subject:
    """A monocular video of one person, read from any supported format (see ``load_subject``).

    Attributes:
        name: a short name (the folder name unless the format says otherwise).
        source: the format it was read from (``"monocloth"``, ``"neuman"``, ``"peoplesnapshot"``,
            ``"xhumans"``, ``"frames"``) or ``"memory"``.
        root: the folder it was read from, or None.
        fps: frame rate in frames per second.
        frames: the N frames of the video; ``frames.frame_index == arange(N)``.
        poses: per-frame body pose arrays, each [N, ...] float, keyed by the body model's names.
        body: the body model id and shape parameters.
        splits: split name (``"train"``, ``"test"``, …) → int64 frame indices; train and test are disjoint.
        label_map: class name → value in ``labels`` images.
        cloth_classes: the classes of ``label_map`` that are clothing.
        channel_sources: for each optional channel present (``"labels"``, ``"normals"``, ``"depths"``),
            where it came from: ``"ground truth"`` or a description of the prior.
        novel_views: extra views of test frames from other cameras (ground truth), or None.
        meshes: name → ground-truth mesh sequence (e.g. ``"body"``, ``"garment"``).
        metadata: anything else the format carries (JSON-serialisable).
    """

    name: str
    source: str
    root: Path | None
    fps: float
    frames: Views
    poses: dict[str, torch.Tensor]
    body: Body
    splits: dict[str, torch.Tensor]
    label_map: dict[str, int] = field(default_factory=lambda: dict(DEFAULT_LABEL_MAP))
    cloth_classes: tuple[str, ...] = DEFAULT_CLOTH_CLASSES
    channel_sources: dict[str, str] = field(default_factory=dict)
    novel_views: Views | None = None
    meshes: dict[str, MeshSequence] = field(default_factory=dict)
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = len(self.frames)
        _require(n > 0, "Subject.frames: a subject needs at least one frame")
        _require(
            torch.equal(self.frames.frame_index, torch.arange(n)), "Subject.frames.frame_index: expected arange(N)"
        )
        _require(self.fps > 0, f"Subject.fps: expected a positive frame rate, got {self.fps}")
        for key, value in self.poses.items():
            _require(
                value.dim() >= 1 and value.shape[0] == n,
                f"Subject.poses[{key!r}]: expected [{n}, ...] (one entry per frame), got {list(value.shape)}",
            )
        for split, index in self.splits.items():
            _require(index.dtype == torch.int64 and index.dim() == 1, f"Subject.splits[{split!r}]: expected int64 [K]")
            _require(
                index.numel() == 0 or (int(index.min()) >= 0 and int(index.max()) < n),
                f"Subject.splits[{split!r}]: frame indices must lie in [0, {n})",
            )
        if "train" in self.splits and "test" in self.splits:
            both = set(self.splits["train"].tolist()) & set(self.splits["test"].tolist())
            _require(not both, f"Subject.splits: frames {sorted(both)[:10]} are in both train and test")
        unknown = [c for c in self.cloth_classes if c not in self.label_map]
        _require(not unknown, f"Subject.cloth_classes: {unknown} are not in label_map {self.label_map}")
        if self.novel_views is not None:
            fi = self.novel_views.frame_index
            _require(
                fi.numel() == 0 or (int(fi.min()) >= 0 and int(fi.max()) < n),
                f"Subject.novel_views.frame_index: must lie in [0, {n})",
            )
        for name, mesh in self.meshes.items():
            _require(
                mesh.verts.dim() == 3 and mesh.verts.shape[0] == n, f"Subject.meshes[{name!r}]: expected [N, V, 3]"
            )
            _require(mesh.label in self.label_map, f"Subject.meshes[{name!r}]: label {mesh.label!r} not in label_map")

    def __len__(self) -> int:
        return len(self.frames)

    def __repr__(self) -> str:
        splits = {k: int(v.numel()) for k, v in self.splits.items()}
        novel = 0 if self.novel_views is None else len(self.novel_views)
        channels = {
            c: self.channel_sources.get(c, "?")
            for c in ("labels", "normals", "depths")
            if getattr(self.frames, c) is not None
        }
        return (
            f"Subject({self.name!r}, source={self.source!r}, {len(self)} frames of {self.frames.width}×"
            f"{self.frames.height} at {self.fps:g} fps, body={self.body.model!r}, poses={sorted(self.poses)}, "
            f"splits={splits}, channels={channels}, novel_views={novel}, meshes={sorted(self.meshes)})"
        )

    @property
    def frame_names(self) -> tuple[str, ...]:
        return self.frames.names

    def frame(self, index: int) -> Frame:
        """Frame ``index`` with its pose (tensors are views, not copies)."""
        v = self.frames

        def at(t: torch.Tensor | None) -> torch.Tensor | None:
            return None if t is None else t[index]

        return Frame(
            index=index,
            name=v.names[index],
            image=v.images[index],
            mask=v.masks[index],
            K=v.Ks[index],
            viewmat=v.viewmats[index],
            pose={k: p[index] for k, p in self.poses.items()},
            labels=at(v.labels),
            normal=at(v.normals),
            depth=at(v.depths),
        )

    def split(self, name: str) -> Views:
        """The frames of split ``name`` (e.g. ``"train"``), as views selected from :attr:`frames`."""
        if name not in self.splits:
            raise KeyError(f"split {name!r}: this subject has the splits {sorted(self.splits)}")
        return self.frames.select(self.splits[name])

    def cloth_mask(self, labels: torch.Tensor) -> torch.Tensor:
        """[..., H, W] bool: True where ``labels`` (uint8, this subject's label map) is a cloth class."""
        lut = torch.zeros(256, dtype=torch.bool)
        for c in self.cloth_classes:
            lut[self.label_map[c]] = True
        return lut[labels.long()]

"""The generator core of synthetic subjects: render moving meshes into a complete subject on disk.

:func:`synthesize_subject` takes per-frame meshes (e.g. a posed body and a simulated garment, each
with faces, UVs, texture and label) and a camera path, ray-casts every frame with the independent
renderer (:mod:`monocloth_warp.kernels.raycast`), and writes a subject in the monocloth format with
full ground truth: RGB, person mask, cloth labels, depth, normals, GT meshes, cameras, the poses passed through, a
train/test split by frame (held-out poses) and novel-view cameras around every test frame. It is
deterministic: the same inputs write the same files.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from monocloth_warp.data.cameras import CameraPath, camera_path, novel_view_cameras
from monocloth_warp.data.files import depth_scale_for
from monocloth_warp.data.monocloth_writer import SubjectWriter
from monocloth_warp.data.subject import DEFAULT_CLOTH_CLASSES, DEFAULT_LABEL_MAP, Body
from monocloth_warp.kernels.raycast import RayCaster, RayCastOutput, RenderMesh, Shading


@dataclass(frozen=True)
class SynthMesh:
    """One mesh of a synthetic scene over N frames.

    Attributes:
        name: file-safe name (``"body"``, ``"garment"``); GT meshes go to ``meshes/<name>/``.
        label: the label-map class it is (``"body"``, ``"full_garment"``, …).
        verts: [N, V, 3] float world positions per frame (metres, y up).
        faces: [F, 3] int triangles.
        texture, uvs, uv_faces, vertex_colors: appearance, as in :class:`~monocloth_warp.kernels.raycast.RenderMesh`.
        label_texture: [Hl, Wl] label-map values per texel of the UV layout, written instead of
            ``label`` where the mesh is seen (clothes painted onto a body); see
            :class:`~monocloth_warp.kernels.raycast.RenderMesh`.
        save: write the per-frame GT mesh.
        render: ray-cast it (False: a ground-truth mesh only, e.g. the body's faces under clothes
            painted onto it).
    """

    name: str
    label: str
    verts: torch.Tensor
    faces: torch.Tensor
    texture: torch.Tensor | np.ndarray | None = None
    uvs: torch.Tensor | None = None
    uv_faces: torch.Tensor | None = None
    vertex_colors: torch.Tensor | None = None
    label_texture: torch.Tensor | np.ndarray | None = None
    save: bool = True
    render: bool = True


@dataclass(frozen=True)
class SynthConfig:
    """Image size, timing, cameras, light, split and novel views of a synthetic subject.

    ``split``: ``"tail"`` holds out the last ``test_fraction`` of the frames (poses never seen in
    training), ``"interleaved"`` every k-th frame; ``test_frames`` overrides both. ``novel_views``
    cameras per test frame sit around the subject at the training camera's distance.
    """

    width: int = 256
    height: int = 256
    fps: float = 30.0
    camera: CameraPath = field(default_factory=CameraPath)
    shading: Shading = field(default_factory=Shading)
    split: str = "tail"
    test_fraction: float = 0.2
    test_frames: tuple[int, ...] | None = None
    novel_views: int = 4
    novel_elevations_deg: tuple[float, ...] = (0.0, 20.0)
    label_map: Mapping[str, int] = field(default_factory=lambda: dict(DEFAULT_LABEL_MAP))
    cloth_classes: tuple[str, ...] = DEFAULT_CLOTH_CLASSES

    def __post_init__(self) -> None:
        if self.split not in ("tail", "interleaved"):
            raise ValueError(f"SynthConfig.split: expected 'tail' or 'interleaved', got {self.split!r}")
        if not 0 <= self.test_fraction < 1:
            raise ValueError(f"SynthConfig.test_fraction: expected [0, 1), got {self.test_fraction}")
        if self.novel_views < 0:
            raise ValueError("SynthConfig.novel_views: expected >= 0")


def held_out_frames(n: int, fraction: float, mode: str = "tail") -> list[int]:
    """Test frame indices: the last ``round(fraction·n)`` frames, or as many spread evenly (interleaved)."""
    k = round(fraction * n)
    if k == 0:
        return []
    if mode == "tail":
        return list(range(n - k, n))
    step = n / k
    return sorted({min(n - 1, int(step * (i + 0.5))) for i in range(k)})


def _to_uint8(rgb: torch.Tensor) -> np.ndarray:
    return (np.clip(rgb.cpu().numpy(), 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def _view(out: RayCastOutput) -> dict[str, Any]:
    return {
        "image": _to_uint8(out.rgb),
        "mask": out.mask.cpu().numpy(),
        "labels": out.labels.cpu().numpy(),
        "normals": out.normals.cpu().numpy(),
        "depth": out.depth.cpu().numpy(),
    }


def _max_depth(meshes: Sequence[SynthMesh], viewmats: torch.Tensor, novel: Mapping[int, torch.Tensor]) -> float:
    """The largest camera-space z of any vertex in any view of its own frame (bounds the depth maps)."""
    deepest = 0.0
    for i in range(viewmats.shape[0]):
        views = torch.cat([viewmats[i : i + 1], novel[i]]) if i in novel else viewmats[i : i + 1]
        pts = torch.cat([m.verts[i].to(torch.float64).cpu() for m in meshes])
        z = pts @ views[:, 2, :3].T + views[:, 2, 3]
        deepest = max(deepest, float(z.max()))
    return deepest


def synthesize_subject(
    path: str | Path,
    meshes: Sequence[SynthMesh],
    config: SynthConfig = SynthConfig(),
    *,
    poses: Mapping[str, Any],
    body: Body,
    cameras: tuple[torch.Tensor, torch.Tensor] | None = None,
    targets: torch.Tensor | None = None,
    metadata: Mapping[str, Any] | None = None,
    overwrite: bool = False,
    device: torch.device | str = "cpu",
    progress: Callable[[int, int], None] | None = None,
) -> Path:
    """Render a synthetic subject and write it (monocloth format) to ``path``; returns the folder.

    Args:
        meshes: the scene's meshes over N frames (all with the same N).
        config: image size, camera path, light, split and novel views.
        poses: body pose arrays [N, ...] to pass through to ``poses.npz`` (the body model's keys).
        body: body model id and shape parameters, written to ``subject.json``.
        cameras: (Ks [N, 3, 3], viewmats [N, 4, 4]) to use instead of ``config.camera``.
        targets: [N, 3] points the camera path aims at (default: centre of the meshes' bounds).
        metadata: extra JSON-serialisable fields for ``subject.json``.
        device: where to ray-cast (``cpu`` or ``cuda``).
        progress: called with (frames done, N) after each frame.
    """
    if not meshes:
        raise ValueError("meshes: expected at least one mesh")
    n = int(meshes[0].verts.shape[0])
    for m in meshes:
        if m.verts.dim() != 3 or m.verts.shape[0] != n or m.verts.shape[2] != 3:
            raise ValueError(f"meshes[{m.name!r}].verts: expected [{n}, V, 3], got {list(m.verts.shape)}")
        if m.label not in config.label_map:
            raise ValueError(f"meshes[{m.name!r}].label: {m.label!r} is not in the label map {dict(config.label_map)}")
        if m.label_texture is not None:
            unknown = set(np.unique(np.asarray(m.label_texture)).tolist()) - set(config.label_map.values())
            if unknown:
                raise ValueError(f"meshes[{m.name!r}].label_texture: values {sorted(unknown)} are not in the label map")
    rendered = [m for m in meshes if m.render]
    if not rendered:
        raise ValueError("meshes: expected at least one mesh to render")
    w, h = config.width, config.height
    if targets is None:
        lo = torch.stack([m.verts.amin(dim=1) for m in meshes]).amin(0)
        hi = torch.stack([m.verts.amax(dim=1) for m in meshes]).amax(0)
        targets = (0.5 * (lo + hi)).to(torch.float64)
    Ks, viewmats = cameras if cameras is not None else camera_path(config.camera, targets, w, h)
    Ks, viewmats = torch.as_tensor(Ks, dtype=torch.float64), torch.as_tensor(viewmats, dtype=torch.float64)
    if Ks.shape != (n, 3, 3) or viewmats.shape != (n, 4, 4):
        raise ValueError(f"cameras: expected Ks [{n}, 3, 3] and viewmats [{n}, 4, 4]")

    names = [f"{i:06d}" for i in range(n)]
    test = (
        sorted(config.test_frames)
        if config.test_frames is not None
        else held_out_frames(n, config.test_fraction, config.split)
    )
    if any(not 0 <= t < n for t in test):
        raise ValueError(f"test_frames: expected indices in [0, {n}), got {test}")
    test_set = set(test)
    novel = {
        t: novel_view_cameras(targets[t], viewmats[t], config.novel_views, elevation_deg=config.novel_elevations_deg)
        for t in test
        if config.novel_views > 0
    }
    depth_scale = depth_scale_for(1.05 * _max_depth(meshes, viewmats, novel))

    caster = RayCaster(
        [
            RenderMesh(
                faces=m.faces,
                label=config.label_map[m.label],
                texture=None if m.texture is None else torch.as_tensor(m.texture),
                uvs=m.uvs,
                uv_faces=m.uv_faces,
                vertex_colors=m.vertex_colors,
                num_verts=int(m.verts.shape[1]),
                label_texture=None if m.label_texture is None else torch.as_tensor(m.label_texture),
            )
            for m in rendered
        ],
        device=device,
    )
    with SubjectWriter(
        path,
        width=w,
        height=h,
        fps=config.fps,
        body=body,
        label_map=config.label_map,
        cloth_classes=config.cloth_classes,
        depth_scale=depth_scale,
        overwrite=overwrite,
    ) as writer:
        for i, name in enumerate(names):
            caster.set_vertices([m.verts[i] for m in rendered])
            shading = replace(config.shading, seed=config.shading.seed + i)
            v = _view(caster.render(Ks[i], viewmats[i], w, h, shading))
            saved = {m.name: (m.verts[i], m.faces, m.label) for m in meshes if m.save}
            writer.add_frame(
                name, v["image"], v["mask"], Ks[i], viewmats[i], labels=v["labels"], normals=v["normals"],
                depth=v["depth"], meshes=saved,
            )  # fmt: skip
            for k, vm in enumerate(novel.get(i, ())):
                shading_k = replace(shading, seed=shading.seed * 64 + k + 1)
                nv = _view(caster.render(Ks[i], vm, w, h, shading_k))
                writer.add_novel_view(
                    name,
                    nv["image"],
                    nv["mask"],
                    Ks[i],
                    vm,
                    labels=nv["labels"],
                    normals=nv["normals"],
                    depth=nv["depth"],
                )
            if progress is not None:
                progress(i + 1, n)
        splits = {"train": [names[i] for i in range(n) if i not in test_set], "test": [names[i] for i in test]}
        doc: dict[str, Any] = {
            "generator": "monocloth_warp.synth.scene",
            "shading": {
                "light_dir": list(config.shading.light_dir),
                "ambient": config.shading.ambient,
                "supersample": config.shading.supersample,
                "shadow_samples": config.shading.shadow_samples,
            },
        }
        if cameras is None:
            doc["camera"] = {"kind": config.camera.kind, "fov_y_deg": config.camera.fov_y_deg}
        doc.update(metadata or {})
        return writer.finish(poses, splits, doc)

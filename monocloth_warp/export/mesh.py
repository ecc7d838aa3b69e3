"""Triangle meshes (body, cloth) to ``.ply`` or ``.obj`` through trimesh, atomically.

Vertices and faces are written exactly as given — trimesh's merging of duplicate vertices and
removal of degenerate faces are turned off, so vertex ``i`` of the file is vertex ``i`` of the
avatar (per-vertex data such as skin weights or labels stays aligned).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import trimesh

from monocloth_warp.data.files import atomic_write_bytes
from monocloth_warp.kernels import checks

FORMATS = (".ply", ".obj")


def _vertex_colors(colors: torch.Tensor | np.ndarray, num_verts: int) -> np.ndarray:
    """[V, 3|4] float in [0, 1] or uint8 → [V, 4] uint8 RGBA."""
    c = colors.detach().cpu().numpy() if isinstance(colors, torch.Tensor) else np.asarray(colors)
    if c.ndim != 2 or c.shape[0] != num_verts or c.shape[1] not in (3, 4):
        raise ValueError(
            f"colors: expected [{num_verts}, 3] or [{num_verts}, 4] per-vertex colours, got {list(c.shape)}"
        )
    if c.dtype != np.uint8:
        if not np.issubdtype(c.dtype, np.floating):
            raise TypeError(f"colors: expected float colours in [0, 1] or uint8, got {c.dtype}")
        if not np.isfinite(c).all() or c.min() < 0 or c.max() > 1:
            raise ValueError("colors: expected float colours in [0, 1]")
        c = np.round(c * 255).astype(np.uint8)
    if c.shape[1] == 3:
        c = np.concatenate([c, np.full((num_verts, 1), 255, np.uint8)], axis=1)
    return c


def write_mesh(
    path: str | Path,
    verts: torch.Tensor,
    faces: torch.Tensor,
    colors: torch.Tensor | np.ndarray | None = None,
) -> None:
    """Write a triangle mesh to ``path``; the format comes from its suffix (``.ply`` binary, ``.obj``).

    Args:
        verts: [V, 3] float vertex positions (world, metres), any device.
        faces: [F, 3] int vertex indices, counter-clockwise seen from outside.
        colors: optional [V, 3] or [V, 4] per-vertex colours, float in [0, 1] or uint8 (RGB[A]); OBJ
            stores them as the common ``v x y z r g b`` extension.
    """
    path = Path(path)
    if path.suffix.lower() not in FORMATS:
        raise ValueError(f"path: expected a {' or '.join(FORMATS)} file name, got {path.name!r}")
    checks.tensor("verts", verts, checks.FLOATS)
    checks.tensor("faces", faces, checks.INTS)
    shapes = checks.Shapes()
    shapes.check("verts", verts, ("V", 3))
    shapes.check("faces", faces, ("F", 3))
    checks.finite("verts", verts)
    checks.index_range("faces", faces, shapes["V"], "vertices in verts")
    mesh = trimesh.Trimesh(
        vertices=verts.detach().cpu().double().numpy(),
        faces=faces.detach().cpu().numpy(),
        vertex_colors=None if colors is None else _vertex_colors(colors, shapes["V"]),
        process=False,
        validate=False,
    )
    if path.suffix.lower() == ".ply":
        data = mesh.export(file_type="ply", encoding="binary")
    else:
        data = mesh.export(file_type="obj", include_color=colors is not None, include_normals=False).encode()
    atomic_write_bytes(path, data)


def submesh(
    verts: torch.Tensor, faces: torch.Tensor, keep: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The part of a mesh on the kept vertices (e.g. the cloth vertices of a template).

    Args:
        verts: [V, 3]; faces: [F, 3] int; keep: [V] bool, same device.

    Returns:
        ``(sub_verts [V', 3], sub_faces [F', 3], index [V'])``: the kept vertices in their original
        order, the faces whose three vertices are all kept (renumbered), and each kept vertex's index
        in ``verts`` (int64).
    """
    checks.tensor("faces", faces, checks.INTS)
    if not isinstance(keep, torch.Tensor) or keep.dtype != torch.bool or keep.shape != verts.shape[:1]:
        got = f"{keep.dtype} {list(keep.shape)}" if isinstance(keep, torch.Tensor) else type(keep).__name__
        raise ValueError(f"keep: expected a bool tensor of shape [{verts.shape[0]}], got {got}")
    checks.same_device("verts", verts, faces=faces, keep=keep)
    index = torch.nonzero(keep).reshape(-1)
    new_id = torch.full((verts.shape[0],), -1, dtype=torch.int64, device=verts.device)
    new_id[index] = torch.arange(index.numel(), device=verts.device)
    mapped = new_id[faces.long()]
    kept_faces = mapped[(mapped >= 0).all(dim=1)].to(faces.dtype)
    return verts[index], kept_faces, index

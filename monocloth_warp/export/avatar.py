"""An avatar in the formats other tools read: 3DGS ``.ply`` and meshes, canonical and posed.

Each exported frame (the canonical avatar, one pose, or every frame of a motion) is four files with
a common stem::

    <stem>_gaussians.ply    every Gaussian, standard 3DGS layout (Inria; :mod:`.gaussian_ply`), SH
                            degree 3 by default: the colour in f_dc, the 45 f_rest zero
    <stem>_cloth.<fmt>      the garment: the mesh of the cloth Gaussians' centres, vertex colours
    <stem>_body.<fmt>       the avatar without its garment: the non-cloth Gaussians' mesh, vertex
                            colours (open where the garment covers the body)
    <stem>_body_model.<fmt> the body model's closed surface in the same pose (no colours), the
                            surface the garment's collisions are measured against

``<fmt>`` is ``ply`` or ``obj``. Meshes keep the template's triangles among their vertices; vertex
``i`` of a cloth or body mesh is the ``i``-th cloth (non-cloth) Gaussian in avatar order. Posed
frames hold the frame's posed means, orientations, scales and colours (CloSim's Δx, Δc, Δs
applied); the canonical frame holds the canonical Gaussians (no offsets), in the avatar's canonical
pose (a star, y up, facing +z). With a shading model (:mod:`monocloth_warp.avatar.shading`) a posed
frame's colours are shaded by the fitted light in that pose, shadows included (what a render of the
frame shows), while the canonical frame's are the albedos: the light-free base colours, for the
reading tool to light.
"""

from __future__ import annotations

from pathlib import Path

import torch

from monocloth_warp.avatar.model import GaussianAvatar
from monocloth_warp.avatar.posing import vertex_normals
from monocloth_warp.avatar.render import PosedGaussians

from .gaussian_ply import DEFAULT_SH_DEGREE, write_gaussian_ply
from .mesh import submesh, write_mesh

MESH_FORMATS = ("ply", "obj")


def canonical_gaussians(avatar: GaussianAvatar) -> PosedGaussians:
    """The avatar's canonical Gaussians (no pose-dependent offsets; albedos, unshaded) as a :class:`PosedGaussians`."""
    with torch.no_grad():
        means, colors, scales = avatar.canonical_frame(None, None)
        quats = torch.nn.functional.normalize(avatar.rotation, dim=-1)
        normals = vertex_normals(means, avatar.t_faces)
        cloth = avatar.cloth.to(means.dtype)
        return PosedGaussians(means, quats, scales, avatar.opacities(), colors, normals, cloth)


def write_frame(
    out_dir: str | Path,
    stem: str,
    gaussians: PosedGaussians,
    avatar: GaussianAvatar,
    body_verts: torch.Tensor,
    body_faces: torch.Tensor,
    mesh_format: str = "ply",
    *,
    sh_degree: int = DEFAULT_SH_DEGREE,
) -> list[Path]:
    """Write one frame's files (module docstring) under ``out_dir``; returns their paths.

    A part with no Gaussians (the garment of an avatar without cloth) gets no mesh file.

    Args:
        gaussians: the frame (``N`` Gaussians, the avatar's order). avatar: for the cloth set and triangles.
        body_verts, body_faces: ``[Vb, 3]`` / ``[Fb, 3]`` the body model's surface in the same pose.
        mesh_format: ``ply`` or ``obj``.
        sh_degree: the SH degree of the ``.ply`` layout, 0 to 3 (default 3, the original 3DGS layout; the
            avatar's colours are degree 0, so the higher bases are written as zeros).
    """
    if mesh_format not in MESH_FORMATS:
        raise ValueError(f"mesh_format: expected one of {MESH_FORMATS}, got {mesh_format!r}")
    out_dir = Path(out_dir)
    g = gaussians
    colors = g.colors.detach().clamp(0, 1)
    paths = [out_dir / f"{stem}_gaussians.ply"]
    write_gaussian_ply(paths[0], g.means, g.quats, g.scales, g.opacities, colors=colors, sh_degree=sh_degree)
    for part, keep in (("cloth", avatar.cloth), ("body", ~avatar.cloth)):
        if not bool(keep.any()):
            continue
        verts, faces, index = submesh(g.means.detach(), avatar.t_faces, keep)
        paths.append(out_dir / f"{stem}_{part}.{mesh_format}")
        write_mesh(paths[-1], verts, faces, colors[index])
    paths.append(out_dir / f"{stem}_body_model.{mesh_format}")
    write_mesh(paths[-1], body_verts.detach(), body_faces)
    return paths

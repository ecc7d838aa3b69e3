"""Differentiable NVIDIA Warp kernels with PyTorch autograd: the reusable toolkit of monocloth_warp.

Every op takes its device from its inputs (CPU or CUDA), supports float32 and float64, validates
its arguments up front, and has a pure-torch twin of the same name in
``monocloth_warp.kernels.reference``.

Families:
    lbs    — :func:`skin_points` (linear blend skinning of points and their local frames),
             :func:`posed_frames` (the rotations nearest blended frames, and Gaussian orientations posed by them)
    graph  — :func:`gather_rows`, :func:`scatter_add_rows`, :func:`gcn_aggregate`,
             :func:`edges_from_faces`, :func:`normalised_adjacency`, :class:`GraphConv`
    splat  — :func:`rasterize_gaussians` (tile-based 3D Gaussian splatting)
    sh     — :func:`sh_to_color` (view-dependent colours from spherical harmonics)
    cloth  — :func:`stretch_energy`, :func:`dihedral_bending_energy`, :func:`cotangent_bending_energy`,
             :func:`inertia_energy`, :func:`body_collision_energy`, :func:`body_signed_distance`,
             :func:`bending_stencils`, :func:`lumped_masses`
    visibility — :func:`ray_visibility` (share of rays from points that escape a mesh: shadows),
             :func:`cone_directions`

Building blocks, public for the rest of the project and for new ops: :mod:`.checks` (argument
validation with messages that name the argument) and :mod:`.bridge` (devices, torch's CUDA stream,
zero-copy array aliasing, launches, per-dtype kernel caches). Underscore modules are private.

This package imports nothing from the rest of monocloth_warp.
"""

from .cloth import cotangent_bending_energy, dihedral_bending_energy, inertia_energy, stretch_energy
from .cloth_collision import body_collision_energy, body_signed_distance
from .cloth_rest import bending_stencils, lumped_masses
from .graph import GraphConv, edges_from_faces, gather_rows, gcn_aggregate, normalised_adjacency, scatter_add_rows
from .lbs import posed_frames, skin_points
from .sh import sh_to_color
from .splat import rasterize_gaussians
from .visibility import cone_directions, ray_visibility

__all__ = [
    "GraphConv",
    "bending_stencils",
    "body_collision_energy",
    "body_signed_distance",
    "cone_directions",
    "cotangent_bending_energy",
    "dihedral_bending_energy",
    "edges_from_faces",
    "gather_rows",
    "gcn_aggregate",
    "inertia_energy",
    "lumped_masses",
    "normalised_adjacency",
    "posed_frames",
    "rasterize_gaussians",
    "ray_visibility",
    "scatter_add_rows",
    "sh_to_color",
    "skin_points",
    "stretch_energy",
]

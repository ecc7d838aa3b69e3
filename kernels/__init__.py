"""Differentiable NVIDIA Warp kernels with PyTorch autograd: the reusable toolkit of monocloth_warp.

Every op takes its device from its inputs (CPU or CUDA), supports float32 and float64, validates
its arguments up front, and has a pure-torch twin of the same name in
``monocloth_warp.kernels.reference``.

Families:
    lbs    — :func:`skin_points` (linear blend skinning of points and their local frames)
    graph  — :func:`gather_rows`, :func:`scatter_add_rows`, :func:`gcn_aggregate`,
             :func:`edges_from_faces`, :class:`GraphConv`
    splat  — :func:`rasterize_gaussians` (tile-based 3D Gaussian splatting)
    sh     — :func:`sh_to_color` (view-dependent colours from spherical harmonics)

This package imports nothing from the rest of monocloth_warp.
"""

from .graph import GraphConv, edges_from_faces, gather_rows, gcn_aggregate, scatter_add_rows
from .lbs import skin_points
from .sh import sh_to_color
from .splat import rasterize_gaussians

__all__ = [
    "GraphConv",
    "edges_from_faces",
    "gather_rows",
    "gcn_aggregate",
    "rasterize_gaussians",
    "scatter_add_rows",
    "sh_to_color",
    "skin_points",
]

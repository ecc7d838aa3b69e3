"""Pure-torch twins of the Warp ops, same names and signatures, float64-capable.

They exist for tests and benchmarks: they are written for clarity, not speed or memory.
"""

from .cloth import (
    bending_stencils,
    body_collision_energy,
    body_signed_distance,
    cotangent_bending_energy,
    dihedral_bending_energy,
    inertia_energy,
    lumped_masses,
    stretch_energy,
)
from .graph import edges_from_faces, gather_rows, gcn_aggregate, scatter_add_rows
from .lbs import posed_frames, skin_points
from .sh import sh_to_color
from .splat import rasterize_gaussians
from .visibility import ray_visibility

__all__ = [
    "bending_stencils",
    "body_collision_energy",
    "body_signed_distance",
    "cotangent_bending_energy",
    "dihedral_bending_energy",
    "edges_from_faces",
    "gather_rows",
    "gcn_aggregate",
    "inertia_energy",
    "lumped_masses",
    "posed_frames",
    "rasterize_gaussians",
    "ray_visibility",
    "scatter_add_rows",
    "sh_to_color",
    "skin_points",
    "stretch_energy",
]

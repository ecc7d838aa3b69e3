"""Pure-torch twins of the Warp ops, same names and signatures, float64-capable.

They exist for tests and benchmarks: they are written for clarity, not speed or memory.
"""

from .graph import edges_from_faces, gather_rows, gcn_aggregate, scatter_add_rows
from .lbs import skin_points
from .sh import sh_to_color
from .splat import rasterize_gaussians

__all__ = ["edges_from_faces", "gather_rows", "gcn_aggregate", "scatter_add_rows", "skin_points"]
__all__ += ["rasterize_gaussians", "sh_to_color"]

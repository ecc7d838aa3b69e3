"""Cloth: the learned cloth module (CloSim) and cloth physics — procedural garments, an XPBD cloth
solver against a moving body, smoothness checks.

* :mod:`.closim` — :class:`CloSim`: the GCN + GRU + MLP that predicts per-frame offsets of the
  avatar's cloth Gaussians (the paper's cloth simulation module).

* :mod:`.garments` — garment templates (skirt, dress, shorts, trousers, T-shirt) built around a
  canonical body described by :class:`BodyDescription`, with UVs, borrowed skinning weights and
  attachment (pinned) vertices.
* :mod:`.solver` — :class:`ClothSolver` / :func:`simulate`: XPBD with substeps, stretch, bending,
  gravity, damping, body contact with friction, pinned attachments; CPU and CUDA, deterministic.
* :mod:`.smoothness` — :func:`cloth_smoothness_report`, libigl cotangent Dirichlet/bending energies.
* :mod:`.preview` — a Warp ray caster for PNG strips of simulated frames.

The differentiable cloth energies used as training losses live in :mod:`monocloth_warp.kernels`.
"""

from .closim import CloSim, CloSimConfig
from .garments import (
    BodyDescription,
    BodyLandmarks,
    Garment,
    make_dress,
    make_garment,
    make_shorts,
    make_skirt,
    make_trousers,
    make_tshirt,
)
from .smoothness import SmoothnessReport, cloth_smoothness_report
from .solver import ClothSolver, ClothSolverConfig, simulate

__all__ = [
    "BodyDescription",
    "BodyLandmarks",
    "CloSim",
    "CloSimConfig",
    "ClothSolver",
    "ClothSolverConfig",
    "Garment",
    "SmoothnessReport",
    "cloth_smoothness_report",
    "make_dress",
    "make_garment",
    "make_shorts",
    "make_skirt",
    "make_trousers",
    "make_tshirt",
    "simulate",
]

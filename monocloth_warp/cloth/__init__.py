"""Cloth physics: procedural garments, an XPBD cloth solver against a moving body, smoothness checks.

The synthetic-video studio (:mod:`monocloth_warp.synth`) dresses its subjects with these, and the
avatar's garment layer (:mod:`monocloth_warp.avatar.garment`) builds and drapes its garment with
them, which is why they sit below both. The learned cloth module (CloSim) is part of the avatar:
:mod:`monocloth_warp.avatar.closim`.

* :mod:`.garments` — garment templates (skirt, dress, shorts, trousers, T-shirt) built around a
  canonical body described by :class:`BodyDescription`, with UVs, borrowed skinning weights and
  attachment (pinned) vertices.
* :mod:`.solver` — :class:`ClothSolver` / :func:`simulate`: XPBD with substeps, stretch, bending,
  gravity, damping, body contact with friction, pinned attachments; CPU and CUDA, deterministic.
* :mod:`.smoothness` — :func:`cloth_smoothness_report`, libigl cotangent Dirichlet/bending energies.
* :mod:`.wearing` — a garment on an articulated body: its pose, the body it collides with, the simulation.

The differentiable cloth energies used as training losses live in :mod:`monocloth_warp.kernels`.
"""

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

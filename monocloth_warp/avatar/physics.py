"""The garment-physics objective: the energies of a cloth mesh against its rest shape and the body.

One :class:`GarmentPhysics` per cloth mesh (faces and rest shape) serves the three places that move
cloth points under physics: the fit's physics-informed loss terms (``training/trainer.py``), the
clothing transfer's penetration descent (:func:`~.cloth_binding.resolve_penetrations`) and the posed
refit of a transferred garment (:func:`~.clothing_transfer.refit_attachment`). Each term is the summed energy
of the cloth kernels (:mod:`monocloth_warp.kernels`); the callers weight them (and make them
dimensionless with :attr:`GarmentPhysics.inverse_square_edge` where they mix them with distances).

The body-collision term is ``½ · max(0, allowed − d)²`` summed over the points (the penalty of
:func:`~monocloth_warp.kernels.body_collision_energy` with ``k = 1``), on signed distances ``d`` the
caller measured, so that it can measure them on a subset of the points or choose each point's
allowance.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from monocloth_warp.kernels import cotangent_bending_energy, inertia_energy, stretch_energy


def collision_penalty(distance: torch.Tensor, allowed: torch.Tensor | float) -> torch.Tensor:
    """``Σ ½ · max(0, allowed − distance)²``: signed distances ``[N]`` from the body (metres, negative
    inside) below their allowance (a margin, or ``[N]`` per point)."""
    return (0.5 * (allowed - distance).clamp_min(0.0).square()).sum()


@dataclass(frozen=True)
class GarmentPhysics:
    """The physics energies of one cloth mesh.

    Attributes:
        faces: ``[F, 3]`` int64 triangles over the cloth points.
        rest: ``[N, 3]`` the cloth points' rest shape (metres), the reference of every energy.
    """

    faces: torch.Tensor
    rest: torch.Tensor

    def stretch(self, points: torch.Tensor) -> torch.Tensor:
        """StVK membrane energy of ``points [..., N, 3]`` against the rest shape, summed."""
        return stretch_energy(points, self.faces, self.rest).sum()

    def bending(self, points: torch.Tensor) -> torch.Tensor:
        """Cotangent bending energy of ``points [..., N, 3]`` against the rest shape, summed. Every point
        must lie in a face (see :meth:`in_faces`)."""
        return cotangent_bending_energy(points, self.faces, self.rest).sum()

    def inertia(self, window: torch.Tensor, dt: float) -> torch.Tensor:
        """Inertia energy of a window of positions ``[T, N, 3]`` ``dt`` seconds apart, summed."""
        return inertia_energy(window, self.faces, self.rest, dt=dt).sum()

    @property
    def inverse_square_edge(self) -> torch.Tensor:
        """``1 / ℓ²``, ℓ the rest shape's mean edge length (each face's three edges; needs a face)."""
        p = self.rest[self.faces]
        return 1.0 / (p - p.roll(1, dims=1)).norm(dim=-1).mean().square()

    def in_faces(self) -> tuple[torch.Tensor, GarmentPhysics]:
        """The points that lie in some face (``[M]`` indices) and the objective over them alone."""
        in_face = torch.zeros(self.rest.shape[0], dtype=torch.bool, device=self.rest.device)
        in_face[self.faces.reshape(-1)] = True
        points = torch.nonzero(in_face).flatten()
        faces = (torch.cumsum(in_face.long(), 0) - 1)[self.faces]
        return points, GarmentPhysics(faces, self.rest[points])


__all__ = ["GarmentPhysics", "collision_penalty"]

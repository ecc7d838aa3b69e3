"""Smoothness of a garment or of predicted cloth offsets, measured with libigl (an independent check).

``igl.cotmatrix`` gives the cotangent Laplacian ``L`` (negative semi-definite, libigl's sign) and
``igl.massmatrix(..., MASSMATRIX_TYPE_VORONOI)`` the mixed Voronoi areas ``M``. For a field ``U``
(per-vertex 3-vectors) the report gives

* the Dirichlet energy ``½ tr(Uᵀ (−L) U) = ¼ Σ_edges (cot α + cot β) |u_i − u_j|²``, and
* the bending (Laplacian) energy ``½ tr(Uᵀ L M⁻¹ L U)``, the sum of
  :func:`monocloth_warp.kernels.cotangent_bending_energy`.

With ``rest_verts``, ``U`` is the displacement ``verts − rest_verts`` and ``L``, ``M`` come from the rest
mesh (the smoothness of offsets, as a training loss sees it). Without it, ``U`` is the positions themselves
and ``L``, ``M`` come from each frame: the Dirichlet energy is then the surface area and the bending energy
is ``2∫H² dA``, the garment's own curvature (mean curvature ``H``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import igl
import numpy as np
import scipy.sparse
import torch


@dataclass(frozen=True)
class SmoothnessReport:
    """Per-frame energies, each a float64 array ``[T]`` (``T = 1`` for a single mesh)."""

    dirichlet: np.ndarray
    bending: np.ndarray
    area: np.ndarray
    relative_to_rest: bool

    def as_dict(self) -> dict:
        """JSON-ready: lists of floats."""
        out = asdict(self)
        return {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in out.items()}

    def table(self) -> str:
        """A plain-text table, one row per frame."""
        field = "Dirichlet(U)" if self.relative_to_rest else "Dirichlet(x)"
        rows = [f"{'frame':>5}  {field:>14}  {'bending':>14}  {'area m²':>10}"]
        for t, (d, b, a) in enumerate(zip(self.dirichlet, self.bending, self.area, strict=True)):
            rows.append(f"{t:>5}  {d:>14.6g}  {b:>14.6g}  {a:>10.4f}")
        return "\n".join(rows)


def _numpy(name: str, a: np.ndarray | torch.Tensor, dtype) -> np.ndarray:
    if isinstance(a, torch.Tensor):
        a = a.detach().cpu().numpy()
    if not isinstance(a, np.ndarray):
        raise TypeError(f"{name}: expected a numpy array or torch tensor, got {type(a).__name__}")
    return np.ascontiguousarray(a, dtype=dtype)


def _operators(verts: np.ndarray, faces: np.ndarray) -> tuple[scipy.sparse.spmatrix, np.ndarray, float]:
    lap = igl.cotmatrix(verts, faces)
    mass = igl.massmatrix(verts, faces, igl.MASSMATRIX_TYPE_VORONOI).diagonal()
    area = 0.5 * float(igl.doublearea(verts, faces).sum())
    if np.any(mass <= 0):
        raise ValueError(f"faces: {int((mass <= 0).sum())} vertices are in no face (zero Voronoi area)")
    return lap, mass, area


def _energies(lap, mass: np.ndarray, u: np.ndarray) -> tuple[float, float]:
    lu = lap @ u
    return -0.5 * float(np.sum(u * lu)), 0.5 * float(np.sum(lu * lu / mass[:, None]))


def cloth_smoothness_report(
    verts: np.ndarray | torch.Tensor,
    faces: np.ndarray | torch.Tensor,
    rest_verts: np.ndarray | torch.Tensor | None = None,
) -> SmoothnessReport:
    """Cotangent Dirichlet and bending energies of a garment, or of its offsets from a rest shape, per frame.

    Args:
        verts: ``[V, 3]`` or ``[T, V, 3]`` garment positions (numpy or torch, any float dtype), metres.
        faces: ``[F, 3]`` integer triangles.
        rest_verts: optional ``[V, 3]`` rest (canonical) garment; with it the energies measure the
            displacement ``verts − rest_verts`` with the rest mesh's operators.

    Returns:
        A :class:`SmoothnessReport` with ``T`` entries per field (computed in float64).
    """
    v = _numpy("verts", verts, np.float64)
    f = _numpy("faces", faces, np.int64)
    if v.ndim == 2:
        v = v[None]
    if v.ndim != 3 or v.shape[-1] != 3:
        raise ValueError(f"verts: expected shape [V, 3] or [T, V, 3], got {list(v.shape)}")
    if f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"faces: expected shape [F, 3], got {list(f.shape)}")
    if f.size and (f.min() < 0 or f.max() >= v.shape[1]):
        raise ValueError(f"faces: expected indices in [0, {v.shape[1]}), got values in [{f.min()}, {f.max()}]")
    if not np.isfinite(v).all():
        raise ValueError("verts: expected finite values")
    dirichlet, bending, area = [], [], []
    if rest_verts is not None:
        rest = _numpy("rest_verts", rest_verts, np.float64)
        if rest.shape != v.shape[1:]:
            raise ValueError(
                f"rest_verts: expected shape {list(v.shape[1:])} like one frame of verts, got {list(rest.shape)}"
            )
        lap, mass, _ = _operators(rest, f)
        for frame in v:
            d, b = _energies(lap, mass, frame - rest)
            dirichlet.append(d)
            bending.append(b)
            area.append(0.5 * float(igl.doublearea(frame, f).sum()))
    else:
        for frame in v:
            lap, mass, a = _operators(frame, f)
            d, b = _energies(lap, mass, frame)
            dirichlet.append(d)
            bending.append(b)
            area.append(a)
    return SmoothnessReport(
        dirichlet=np.asarray(dirichlet),
        bending=np.asarray(bending),
        area=np.asarray(area),
        relative_to_rest=rest_verts is not None,
    )


__all__ = ["SmoothnessReport", "cloth_smoothness_report"]

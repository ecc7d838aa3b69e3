"""The standard 3D Gaussian Splatting ``.ply`` (the Inria layout every 3DGS viewer and tool reads).

One ``vertex`` element, binary little-endian, every property ``float``, in this order::

    x y z  nx ny nz  f_dc_0 f_dc_1 f_dc_2  f_rest_0 … f_rest_{3·(K−1)−1}  opacity  scale_0..2  rot_0..3

with ``K = (L + 1)²`` SH bases for degree ``L``, and the values stored *before* activation:

* ``opacity`` is the logit of the opacity (the renderer applies a sigmoid);
* ``scale_i`` is the natural log of the standard deviation along axis ``i`` (the renderer applies exp);
* ``rot_0..3`` is the rotation quaternion, w first (normalised by the renderer; we store it unit);
* ``f_dc_c`` is the degree-0 SH coefficient of channel ``c``; a plain RGB colour is stored as
  ``(rgb − 0.5) / C0`` with ``C0 = 0.28209479177387814``, so that ``0.5 + C0 · f_dc`` gives it back;
* ``f_rest`` holds the higher bases channel-major: ``f_rest_{c·(K−1) + k−1}`` is basis ``k ≥ 1`` of
  channel ``c`` (all red coefficients, then green, then blue);
* ``nx ny nz`` are unused by 3DGS and written as zeros.

The writer uses ``L = 3`` unless told otherwise (``sh_degree``): 62 properties with 45 ``f_rest``, the
layout the original 3DGS code writes and that loaders built on it assert (they expect ``3·(L+1)² − 3``
``f_rest`` properties for their fixed degree and refuse other files). Coefficients the Gaussians do not
have (a plain colour has only degree 0) are written as zeros, which render as the same colour from every
direction. A lower ``sh_degree`` writes smaller files (17 properties at degree 0); it is refused when it
would drop coefficients that are not zero, rather than truncating them silently. The reader takes every
degree, including files without ``f_rest``.

SH coefficients here are ``[N, K, 3]``, bases-major, the layout of ``monocloth_warp.kernels.sh_to_color``
(colour = ``0.5 + Σ_k Y_k(d) · sh[:, k]``), which is the Inria convention. Posed frames are exported the
same way from posed means, rotations and scales; view-dependent coefficients (degree > 0) are stored as
given, in world space.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from plyfile import PlyData, PlyElement, PlyParseError

from monocloth_warp.data.files import atomic_output
from monocloth_warp.kernels import checks
from monocloth_warp.kernels.sh import C0, MAX_DEGREE

DEFAULT_SH_DEGREE = MAX_DEGREE  # the original 3DGS layout: 45 f_rest properties
OPACITY_EPS = 1e-6  # opacities are clamped to [eps, 1 − eps] so their logits stay finite (±13.8)


def property_names(degree: int) -> list[str]:
    """The Inria property names, in file order, for SH degree ``degree``."""
    rest = 3 * ((degree + 1) ** 2 - 1)
    return [
        *("x", "y", "z", "nx", "ny", "nz"),
        *(f"f_dc_{i}" for i in range(3)),
        *(f"f_rest_{i}" for i in range(rest)),
        "opacity",
        *(f"scale_{i}" for i in range(3)),
        *(f"rot_{i}" for i in range(4)),
    ]


@dataclass(frozen=True)
class Gaussians:
    """Activated Gaussian parameters, float32 tensors on one device.

    Attributes:
        means: [N, 3] centres (world, metres).
        quats: [N, 4] unit rotations, wxyz.
        scales: [N, 3] standard deviations along the rotated axes (linear, > 0).
        opacities: [N] in (0, 1).
        sh: [N, K, 3] SH coefficients, K = (degree + 1)² (K = 1 for plain colours).
    """

    means: torch.Tensor
    quats: torch.Tensor
    scales: torch.Tensor
    opacities: torch.Tensor
    sh: torch.Tensor

    @property
    def degree(self) -> int:
        return math.isqrt(self.sh.shape[1]) - 1

    @property
    def colors(self) -> torch.Tensor:
        """[N, 3] view-independent RGB of the degree-0 coefficients, ``0.5 + C0 · sh[:, 0]`` (unclamped)."""
        return 0.5 + C0 * self.sh[:, 0]

    def __len__(self) -> int:
        return self.means.shape[0]


def rgb_to_sh(rgb: torch.Tensor) -> torch.Tensor:
    """[N, 3] RGB → [N, 1, 3] degree-0 coefficients ``(rgb − 0.5) / C0``."""
    return ((rgb - 0.5) / C0)[:, None]


def _highest_degree(sh: torch.Tensor) -> int:
    """The highest SH degree with a non-zero coefficient in ``sh`` [N, K, 3] (0 when all are zero)."""
    bases = (sh != 0).any(dim=2).any(dim=0).nonzero()  # [bases holding a non-zero coefficient, 1]
    return math.isqrt(int(bases[-1, 0])) if len(bases) else 0


def write_gaussian_ply(
    path: str | Path,
    means: torch.Tensor,
    quats: torch.Tensor,
    scales: torch.Tensor,
    opacities: torch.Tensor,
    colors: torch.Tensor | None = None,
    sh: torch.Tensor | None = None,
    *,
    sh_degree: int = DEFAULT_SH_DEGREE,
) -> None:
    """Write Gaussians to a 3DGS ``.ply`` (Inria layout, see the module docstring), atomically.

    Args:
        means: [N, 3] centres; quats: [N, 4] rotations, wxyz, any non-zero norm (stored unit);
        scales: [N, 3] activated (linear) standard deviations, > 0; opacities: [N] in [0, 1] (or [N, 1]);
        colors: [N, 3] RGB, the colour the renderer shows (as ``0.5 + C0 · f_dc``) — or
        sh: [N, K, 3] SH coefficients with K = 1, 4, 9, 16, … (give exactly one of the two).
        Float32 or float64 tensors on any one device; values are written as float32.
        sh_degree: the SH degree of the file's layout, 0 to 3 (default 3, the original 3DGS layout with
            45 ``f_rest``): missing bases are written as zeros; bases above it must all be zero.
    Raises:
        ValueError: a bad argument (named), or ``sh_degree`` below the degree of a non-zero coefficient.
    """
    if isinstance(sh_degree, bool) or not isinstance(sh_degree, int) or not 0 <= sh_degree <= MAX_DEGREE:
        raise ValueError(f"sh_degree: expected an int in [0, {MAX_DEGREE}], got {sh_degree!r}")
    if (colors is None) == (sh is None):
        raise ValueError("colors, sh: expected exactly one of them (RGB colours or SH coefficients)")
    named = {"means": means, "quats": quats, "scales": scales, "opacities": opacities}
    named["colors" if sh is None else "sh"] = colors if sh is None else sh
    for name, t in named.items():
        checks.tensor(name, t, checks.FLOATS)
        checks.finite(name, t)
    checks.same_device("means", means, **named)
    if opacities.dim() == 2 and opacities.shape[1] == 1:
        opacities = opacities[:, 0]
    shapes = checks.Shapes()
    shapes.check("means", means, ("N", 3))
    shapes.check("quats", quats, ("N", 4))
    shapes.check("scales", scales, ("N", 3))
    shapes.check("opacities", opacities, ("N",))
    if sh is None:
        shapes.check("colors", colors, ("N", 3))
        sh = rgb_to_sh(colors)
    else:
        shapes.check("sh", sh, ("N", "K", 3))
        k = shapes["K"]
        if math.isqrt(k) ** 2 != k:
            raise ValueError(f"sh: expected (degree + 1)² bases (1, 4, 9, 16, …), got shape {list(sh.shape)}")
        used = _highest_degree(sh)
        if used > sh_degree:
            raise ValueError(
                f"sh_degree: {sh_degree} would drop non-zero SH coefficients of degree {used} "
                f"(sh has shape {list(sh.shape)}); expected sh_degree ≥ {used}"
            )
    if bool((scales <= 0).any()):
        raise ValueError("scales: expected activated (linear) standard deviations > 0, found values ≤ 0")
    if bool(((opacities < 0) | (opacities > 1)).any()):
        raise ValueError("opacities: expected activated opacities in [0, 1], found values outside")
    norms = quats.norm(dim=1, keepdim=True)
    if bool((norms < 1e-12).any()):
        raise ValueError("quats: expected non-zero quaternions (wxyz), found a zero one")

    n, k = means.shape[0], (sh_degree + 1) ** 2
    f64 = {"device": "cpu", "dtype": torch.float64}
    sh = sh.detach().to(**f64)[:, :k]
    sh = torch.cat([sh, torch.zeros(n, k - sh.shape[1], 3, **f64)], dim=1)
    alpha = opacities.detach().to(**f64).clamp(OPACITY_EPS, 1 - OPACITY_EPS)
    columns = [
        means.detach().to(**f64),
        torch.zeros(n, 3, **f64),
        sh[:, 0],
        sh[:, 1:].transpose(1, 2).reshape(n, 3 * (k - 1)),  # channel-major
        torch.logit(alpha)[:, None],
        scales.detach().to(**f64).log(),
        (quats / norms).detach().to(**f64),
    ]
    values = torch.cat(columns, dim=1).to(torch.float32).numpy()
    names = property_names(sh_degree)
    vertex = np.empty(n, dtype=[(name, "<f4") for name in names])
    for i, name in enumerate(names):
        vertex[name] = values[:, i]
    ply = PlyData([PlyElement.describe(vertex, "vertex")], text=False, byte_order="<")
    with atomic_output(path) as tmp:
        ply.write(str(tmp))


def read_gaussian_ply(path: str | Path, device: torch.device | str = "cpu") -> Gaussians:
    """Read a 3DGS ``.ply`` (Inria layout, any SH degree, binary or ASCII) into activated parameters.

    Extra properties (e.g. a viewer's own) are ignored; the layout's properties must all be present.

    Returns:
        :class:`Gaussians` with float32 tensors on ``device``: sigmoid of the stored opacity, exp of the
        stored log-scales, the quaternion normalised, and SH coefficients ``[N, K, 3]``.
    Raises:
        FileNotFoundError: no such file. ValueError: not a PLY file, or not the 3DGS layout (the
        message names the missing or inconsistent property).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such Gaussian .ply file")
    try:
        ply = PlyData.read(str(path))
    except (PlyParseError, ValueError, EOFError) as err:
        raise ValueError(f"{path}: not a readable PLY file ({err})") from None
    if "vertex" not in ply:
        raise ValueError(f"{path}: expected a 'vertex' element holding the Gaussians, found none")
    element = ply["vertex"]
    present = {p.name for p in element.properties}
    rest = sorted((p for p in present if p.startswith("f_rest_")), key=lambda p: int(p.removeprefix("f_rest_")))
    k = len(rest) // 3 + 1
    if len(rest) % 3 or math.isqrt(k) ** 2 != k or rest != [f"f_rest_{i}" for i in range(len(rest))]:
        raise ValueError(
            f"{path}: expected f_rest_0 … f_rest_{{3·((L+1)²−1)−1}} for an SH degree L, "
            f"got {len(rest)} f_rest properties"
        )
    names = [p for p in property_names(math.isqrt(k) - 1) if p not in ("nx", "ny", "nz")]
    missing = [p for p in names if p not in present]
    if missing:
        raise ValueError(f"{path}: not a 3D Gaussian Splatting PLY, missing vertex properties {missing}")

    def cols(*keys: str) -> torch.Tensor:
        return torch.from_numpy(np.stack([np.asarray(element[key], dtype=np.float32) for key in keys], axis=1))

    n = element.count
    for name in names:
        if not np.isfinite(element[name]).all():
            raise ValueError(f"{path}: vertex property {name!r} holds NaN or infinite values")
    sh_rest = cols(*rest).reshape(n, 3, k - 1).transpose(1, 2) if k > 1 else torch.zeros(n, 0, 3)
    sh = torch.cat([cols("f_dc_0", "f_dc_1", "f_dc_2")[:, None], sh_rest], dim=1)
    quats = cols("rot_0", "rot_1", "rot_2", "rot_3")
    gaussians = Gaussians(
        means=cols("x", "y", "z"),
        quats=quats / quats.norm(dim=1, keepdim=True).clamp_min(1e-12),
        scales=cols("scale_0", "scale_1", "scale_2").exp(),
        opacities=torch.sigmoid(cols("opacity")[:, 0]),
        sh=sh.contiguous(),
    )
    return Gaussians(**{f: getattr(gaussians, f).to(device) for f in gaussians.__dataclass_fields__})

"""``load_body_model``: build or read a body model, through the project's cache.

The first call for a model and set of options builds it from the backend (for Anny that means
instantiating ``anny.Anny()``) and writes two cache entries (:mod:`monocloth_warp.body.cache`): the
rig with its canonical and upsampled templates (a few MB, read on every later load), and the shape
basis (read only when a non-default shape is posed).
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np
import torch

from . import anny_model, cache, smpl_family, smpl_model, smplx_model
from .base import BodyModel, ShapeSpace
from .canonical import CanonicalPose, build_assets
from .rig import BodyData, ShapeBasis


@dataclasses.dataclass(frozen=True)
class TemplateOptions:
    """How the templates are built (part of every cache key).

    Attributes:
        canonical: pose of the canonical templates ("star", "rest" or a CanonicalPose).
        upsample_vertices: target vertex count of the upsampled template; the number of midpoint
            steps whose count is closest is taken (0 or fewer than the base: no subdivision).
        max_influences: bone influences kept per upsampled vertex (top-K, renormalised).
    """

    canonical: CanonicalPose = dataclasses.field(default_factory=CanonicalPose)
    upsample_vertices: int = 50_000
    max_influences: int = 9

    def __post_init__(self) -> None:
        if self.max_influences < 1:
            raise ValueError(f"max_influences: expected at least 1, got {self.max_influences}")
        if self.upsample_vertices < 0:
            raise ValueError(f"upsample_vertices: expected a non-negative count, got {self.upsample_vertices}")


def load_body_model(
    name: str = "anny",
    *,
    device: torch.device | str = "cpu",
    dtype: torch.dtype = torch.float32,
    canonical: str | CanonicalPose = "star",
    upsample_vertices: int = 50_000,
    max_influences: int = 9,
    phenotype: Mapping[str, float] | None = None,
    model_path: str | os.PathLike | None = None,
    gender: str = "neutral",
    num_betas: int = 10,
    flame_vertex_ids: str | None = None,
    mano_vertex_ids: str | None = None,
    betas: Sequence[float] | np.ndarray | torch.Tensor | None = None,
) -> BodyModel:
    """Load a body model (see :class:`~monocloth_warp.body.base.BodyModel`).

    Args:
        name: ``"anny"`` (default, embedded), ``"smpl"`` or ``"smplx"`` (from the user's model files).
        device, dtype: where the model's tensors live and their float type (float32 or float64).
        canonical, upsample_vertices, max_influences: :class:`TemplateOptions`.
        phenotype: Anny only — phenotype values by name (gender, age, muscle, weight, height,
            proportions; each in [0, 1], 0.5 when omitted) the templates are built at.
        model_path: SMPL / SMPL-X — the model file or its folder (default: ``$MONOCLOTH_SMPL_DIR``
            for SMPL, :mod:`~monocloth_warp.body.smpl_model`; ``$MONOCLOTH_SMPLX_DIR`` for SMPL-X,
            ``SMPLX_{GENDER}.npz``).
        gender, num_betas: SMPL / SMPL-X — which model file and how many shape coefficients.
        flame_vertex_ids, mano_vertex_ids: SMPL-X only — correspondence files, if not next to the model.
        betas: SMPL / SMPL-X — the shape (at most ``num_betas`` values, zero-padded; None: the mean
            shape) the rig and templates are built at, as Anny's phenotype is; it becomes
            ``default_shape``.
    """
    options = TemplateOptions(CanonicalPose.parse(canonical), int(upsample_vertices), int(max_influences))
    if name == "anny":
        if model_path is not None or flame_vertex_ids is not None or mano_vertex_ids is not None:
            raise ValueError("model_path / flame_vertex_ids / mano_vertex_ids apply to name='smpl' or 'smplx' only")
        if betas is not None:
            raise ValueError("betas apply to name='smpl' or 'smplx' only (Anny shapes are phenotypes)")
        data, assets, space = _load_anny(anny_model.phenotype_vector(phenotype), options)
    elif name in ("smpl", "smplx"):
        if phenotype is not None:
            raise ValueError(f"phenotype applies to name='anny' only ({name} shapes are betas)")
        shape = smpl_family.betas_vector(_numpy(betas), int(num_betas), f"num_betas={num_betas}")
        if name == "smpl":
            if flame_vertex_ids is not None or mano_vertex_ids is not None:
                raise ValueError("flame_vertex_ids / mano_vertex_ids apply to name='smplx' only")
            model_file = smpl_model.find_model_file(model_path, gender)
            data, assets, space = _load_smpl(model_file, gender, int(num_betas), shape, options)
        else:
            model_file = smplx_model.find_model_file(model_path, gender)
            data, assets, space = _load_smplx(
                model_file, gender, int(num_betas), flame_vertex_ids, mano_vertex_ids, shape, options
            )
    else:
        raise ValueError(f"name: expected 'anny', 'smpl' or 'smplx', got {name!r}")
    return BodyModel(data, assets, space, device=device, dtype=dtype)


def _entry(model: str, key: str) -> Path:
    return cache.cache_root() / "body" / f"{model}-{key}.npz"


def _pack(data: BodyData, assets: Mapping[str, np.ndarray]) -> tuple[dict[str, np.ndarray], dict]:
    arrays, meta = data.to_arrays()
    return {**arrays, **{f"asset_{k}": v for k, v in assets.items()}}, meta


def _unpack(arrays: Mapping[str, np.ndarray], meta: Mapping) -> tuple[BodyData, dict[str, np.ndarray]]:
    assets = {k[len("asset_") :]: v for k, v in arrays.items() if k.startswith("asset_")}
    return BodyData.from_arrays(arrays, meta), assets


def _pack_basis(basis: ShapeBasis) -> tuple[dict[str, np.ndarray], dict]:
    arrays = {f: getattr(basis, f) for f in ("vert_dirs", "joint_dirs", "base_verts", "base_joints")}
    return {**arrays, **{f"extra_{k}": v for k, v in basis.extra.items()}}, {}


def _unpack_basis(arrays: Mapping[str, np.ndarray], _meta: Mapping) -> ShapeBasis:
    extra = {k[len("extra_") :]: v for k, v in arrays.items() if k.startswith("extra_")}
    return ShapeBasis(arrays["vert_dirs"], arrays["joint_dirs"], arrays["base_verts"], arrays["base_joints"], extra)


def _cached_model(
    model: str,
    key_parts: dict,
    shape_key_parts: dict,
    build_backend: Callable[[], tuple[BodyData, ShapeBasis]],
    options: TemplateOptions,
) -> tuple[BodyData, dict[str, np.ndarray], Callable[[], ShapeBasis]]:
    """Read or build the rig + templates entry and return a loader of the shape-basis entry.

    A build writes the shape basis too when it is missing, since the backend is loaded anyway.
    """
    template_key = dataclasses.asdict(options)
    path = _entry(model, cache.cache_key(**key_parts, template=template_key))
    shape_path = _entry(f"{model}-shape", cache.cache_key(**shape_key_parts))

    def build() -> tuple[dict[str, np.ndarray], dict]:
        data, basis = build_backend()
        if not shape_path.exists():
            cache.save(shape_path, *_pack_basis(basis), compress=False)
        assets = build_assets(data, options.canonical, options.upsample_vertices, options.max_influences)
        return _pack(data, assets)

    data, assets = _unpack(*cache.cached(path, build))

    def load_basis() -> ShapeBasis:
        return _unpack_basis(*cache.cached(shape_path, lambda: _pack_basis(build_backend()[1]), compress=False))

    return data, assets, load_basis


def _load_anny(phenotype: np.ndarray, options: TemplateOptions) -> tuple[BodyData, dict, ShapeSpace]:
    version = anny_model.anny_version()

    def build_backend() -> tuple[BodyData, ShapeBasis]:
        return anny_model.build_anny(anny_model.instantiate_anny(), phenotype)

    data, assets, load_basis = _cached_model(
        "anny",
        {"model": "anny", "version": version, "phenotype": phenotype.tolist()},
        {"model": "anny", "version": version},
        build_backend,
        options,
    )
    space = ShapeSpace(
        anny_model.PHENOTYPES, phenotype, anny_model.PHENOTYPE_BOUNDS, load_basis, anny_model.phenotype_coefficients
    )
    return data, assets, space


def _load_smpl(
    model_file: Path, gender: str, num_betas: int, betas: np.ndarray, options: TemplateOptions
) -> tuple[BodyData, dict, ShapeSpace]:
    # Files are keyed on their identity and modification time: hashing a large model file on
    # every load would cost more than the cache saves.
    source = {"model": "smpl", "version": smpl_family.smplx_version(), "gender": gender, "num_betas": num_betas}
    source["file"] = _file_identity(model_file)
    data, assets, load_basis = _cached_model(
        "smpl",
        {**source, "betas": betas.tolist()},
        source,
        lambda: smpl_model.build_smpl(model_file, gender, num_betas, betas),
        options,
    )
    return data, assets, ShapeSpace(data.shape_names, data.default_shape, None, load_basis, _linear_coefficients)


def _load_smplx(
    model_file: Path,
    gender: str,
    num_betas: int,
    flame_vertex_ids: str | None,
    mano_vertex_ids: str | None,
    betas: np.ndarray,
    options: TemplateOptions,
) -> tuple[BodyData, dict, ShapeSpace]:
    flame_file, mano_file = smplx_model.find_correspondences(model_file, flame_vertex_ids, mano_vertex_ids)
    source = {"model": "smplx", "version": smpl_family.smplx_version(), "gender": gender, "num_betas": num_betas}
    source["file"] = _file_identity(model_file)
    correspondences = {"flame": _file_identity(flame_file), "mano": _file_identity(mano_file)}
    data, assets, load_basis = _cached_model(
        "smplx",
        {**source, **correspondences, "betas": betas.tolist()},
        source,
        lambda: smplx_model.build_smplx(model_file, gender, num_betas, flame_file, mano_file, betas),
        options,
    )
    return data, assets, ShapeSpace(data.shape_names, data.default_shape, None, load_basis, _linear_coefficients)


def _numpy(values: Sequence[float] | np.ndarray | torch.Tensor | None) -> np.ndarray | None:
    if isinstance(values, torch.Tensor):
        return values.detach().cpu().double().numpy()
    return None if values is None else np.asarray(values, dtype=np.float64)


def _file_identity(path: Path | None) -> list | None:
    if path is None:
        return None
    stat = path.stat()
    return [str(path.resolve()), stat.st_size, stat.st_mtime_ns]


def _linear_coefficients(shape: torch.Tensor, _basis: Mapping[str, torch.Tensor]) -> torch.Tensor:
    return shape

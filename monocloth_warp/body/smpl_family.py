"""What the SMPL and SMPL-X backends share: finding the user's model file, checking its arrays, and
the rig of a model the ``smplx`` package has read, built at given betas.

Both models are read by the ``smplx`` package and posed by pure linear blend skinning of the shaped
template (pose-corrective blendshapes are not applied; the avatar's Gaussians are skinned the same
way, so body and avatar agree).
"""

from __future__ import annotations

import importlib.metadata
import os
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np

from .rig import SEMANTIC_JOINTS, BodyData, ShapeBasis

# An array's expected shape: ints are exact sizes, strings name sizes that must agree across arrays,
# None is any size.
ArraySpec = tuple[int | str | None, ...]


def check_gender(gender: str) -> None:
    if gender not in ("neutral", "male", "female"):
        raise ValueError(f"gender: expected 'neutral', 'male' or 'female', got {gender!r}")


def find_file(
    model_path: str | os.PathLike | None,
    label: str,
    env_dir: str,
    filenames: Sequence[str],
    subfolder: str,
    error: Callable[[str], Exception],
) -> Path:
    """The ``label`` model file: ``model_path`` (or ``$env_dir``) itself when a file, else the first
    of ``filenames`` found in it or in its ``subfolder``; ``error(message)`` is raised otherwise."""
    given = model_path if model_path is not None else os.environ.get(env_dir)
    names = " or ".join(filenames)
    if not given:
        raise error(f"No {label} model given: expected {names} via model_path or ${env_dir}")
    root = Path(given).expanduser()
    if root.is_file():
        return root
    candidates = [folder / name for folder in (root, root / subfolder) for name in filenames]
    for path in candidates:
        if path.is_file():
            return path
    raise error(f"{label} model file not found: expected {names} in {root} or {root / subfolder}")


def check_arrays(
    path: Path, arrays: Mapping[str, np.ndarray], required: Mapping[str, ArraySpec], layout: str, error: type
) -> dict[str, int]:
    """Check the arrays a model file must hold and their shapes; returns the named sizes (``V``, …).

    Raises ``error`` naming the missing arrays or the first mis-shaped one, and faces indexing
    vertices that do not exist.
    """
    missing = sorted(set(required) - set(arrays))
    if missing:
        raise error(f"{path} lacks the {layout} arrays {missing}; expected a {layout} model file")
    sizes: dict[str, int] = {}
    for key, spec in required.items():
        shape = np.shape(arrays[key])
        ok = len(shape) == len(spec)
        for want, got in zip(spec, shape, strict=False):
            if isinstance(want, int):
                ok &= got == want
            elif isinstance(want, str):
                ok &= sizes.setdefault(want, got) == got
        if not ok:
            raise error(f"{path}: array {key!r} has shape {list(shape)}, expected {list(spec)} ({layout} layout)")
    faces = np.asarray(arrays["f"])
    if faces.min() < 0 or faces.max() >= sizes["V"]:
        raise error(f"{path}: array 'f' indexes vertices outside [0, {sizes['V']})")
    return sizes


def sparse_weights(dense: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every non-zero weight of ``[V, J]`` as ``[V, K]`` indices / weights, K the most per vertex."""
    k = max(1, int((dense > 0).sum(1).max()))
    order = np.argsort(-dense, axis=1, kind="stable")[:, :k]
    return order.astype(np.int64), np.take_along_axis(dense, order, axis=1)


def betas_vector(betas: Sequence[float] | np.ndarray | None, num_betas: int, what: str) -> np.ndarray:
    """``[num_betas]`` float64 betas, zero-padded (zeros beyond ``num_betas`` dropped); None is the mean shape."""
    values = np.zeros(0) if betas is None else np.asarray(betas, dtype=np.float64).reshape(-1)
    if len(values) > num_betas and not values[num_betas:].any():
        values = values[:num_betas]
    if len(values) > num_betas:
        raise ValueError(f"betas: {len(values)} values, but {what} has {num_betas} shape coefficients (num_betas)")
    if not np.isfinite(values).all():
        raise ValueError("betas: expected finite values")
    return np.concatenate([values, np.zeros(num_betas - len(values))])


def smplx_version() -> str:
    return importlib.metadata.version("smplx")


def rig_and_basis(
    model,
    name: str,
    source: str,
    joint_names: tuple[str, ...],
    part_labels: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray],
    betas: np.ndarray,
) -> tuple[BodyData, ShapeBasis]:
    """The rig of a model read by the ``smplx`` package (``smplx.SMPL`` or a subclass), at ``betas``.

    Args:
        model: the ``smplx`` model (float64 buffers).
        part_labels: ``(rest_verts [V, 3], skin_indices, skin_weights) -> [V]`` part codes.
        betas: ``[S]`` the shape the rig and its templates are built at (its ``default_shape``).

    The shape basis is that of the mean shape (zero betas), so any betas pose from it.
    """
    v_template = model.v_template.numpy()
    regressor = model.J_regressor.numpy()
    vert_dirs = np.moveaxis(model.shapedirs.numpy(), -1, 0)  # [S, V, 3]
    if betas.shape != (len(vert_dirs),):
        raise ValueError(f"betas: expected {len(vert_dirs)} values, got {betas.shape}")
    rest_verts = v_template + np.einsum("c,cvx->vx", betas, vert_dirs)
    skin_indices, skin_weights = sparse_weights(model.lbs_weights.numpy())
    data = BodyData(
        name=name,
        source=source,
        joint_names=joint_names,
        parents=tuple(int(p) for p in model.parents.numpy()),
        rest_verts=rest_verts,
        rest_joints=regressor @ rest_verts,
        faces=np.asarray(model.faces, dtype=np.int64),
        skin_indices=skin_indices,
        skin_weights=skin_weights,
        part_labels=part_labels(rest_verts, skin_indices, skin_weights),
        semantic_joints={joint: (joint, joint) for joint in SEMANTIC_JOINTS},
        shape_names=tuple(f"beta{i}" for i in range(len(vert_dirs))),
        default_shape=betas,
        shape_bounds=None,
    )
    basis = ShapeBasis(
        vert_dirs=vert_dirs,
        joint_dirs=np.einsum("jv,cvx->cjx", regressor, vert_dirs),
        base_verts=v_template,
        base_joints=regressor @ v_template,
    )
    return data, basis

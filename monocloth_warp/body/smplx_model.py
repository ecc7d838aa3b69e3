"""The SMPL-X backend, from model files the user supplies (registration-only upstream).

The model is read by the ``smplx`` package from ``SMPLX_{GENDER}.npz``: pass ``model_path`` (the
file, or a folder holding it or a ``smplx/`` folder holding it) or set ``$MONOCLOTH_SMPLX_DIR``.
SMPL-X's own frame is the project's (y up, facing +z, x toward the body's left), its rest pose is
the T-pose with flat hands, and its 55 joints are :data:`SMPLX_JOINTS`.

Bodies are pure linear blend skinning of the shaped template: SMPL-X's pose-corrective
blendshapes and facial expressions are not applied (the avatar's Gaussians are skinned the same
way, so body and avatar agree).

Parts: hands from the user's ``MANO_SMPLX_vertex_ids.pkl`` and the head from
``SMPL-X__FLAME_vertex_ids.npy`` (both from the SMPL-X download page) when found next to the model
or given explicitly; otherwise from the skinning weights (hand: wrist and finger joints; head:
head, jaw and eye joints). The face is the front of the head in either case.
"""

from __future__ import annotations

import importlib.metadata
import os
import pickle
from pathlib import Path

import numpy as np
import torch

from . import parts
from .rig import SEMANTIC_JOINTS, BodyData, ShapeBasis

SMPLX_URL = "https://smpl-x.is.tue.mpg.de"
ENV_DIR = "MONOCLOTH_SMPLX_DIR"
FLAME_IDS_FILE = "SMPL-X__FLAME_vertex_ids.npy"
MANO_IDS_FILE = "MANO_SMPLX_vertex_ids.pkl"


def _joint_names() -> tuple[str, ...]:
    from smplx.joint_names import JOINT_NAMES

    return tuple(JOINT_NAMES[:55])


SMPLX_JOINTS = _joint_names()
_HAND_JOINTS = {
    side: {f"{side}_wrist"} | {n for n in SMPLX_JOINTS if n.startswith(f"{side}_") and n[-1].isdigit()}
    for side in ("left", "right")
}
_HEAD_JOINTS = {"head", "jaw", "left_eye_smplhf", "right_eye_smplhf"}
_REQUIRED = {
    "v_template": ("V", 3),
    "f": ("F", 3),
    "J_regressor": (55, "V"),
    "kintree_table": (2, 55),
    "weights": ("V", 55),
    "shapedirs": ("V", 3, None),
    "posedirs": ("V", 3, 486),
    "hands_componentsl": (None, 45),
    "hands_componentsr": (None, 45),
    "hands_meanl": (45,),
    "hands_meanr": (45,),
    "lmk_faces_idx": (None,),
    "lmk_bary_coords": (None, 3),
}


class SmplxFileError(FileNotFoundError):
    """A SMPL-X model file is missing or malformed."""


def _where_to_get(expected: str) -> str:
    return (
        f"{expected}. SMPL-X cannot be shipped with this package: register at {SMPLX_URL}, download the "
        f"SMPL-X model (npz), and pass model_path=<file or folder> or set ${ENV_DIR} to the folder holding "
        "SMPLX_NEUTRAL.npz (or SMPLX_MALE.npz / SMPLX_FEMALE.npz)"
    )


def find_model_file(model_path: str | os.PathLike | None, gender: str) -> Path:
    """The SMPL-X ``.npz`` to read, from ``model_path`` or ``$MONOCLOTH_SMPLX_DIR``."""
    if gender not in ("neutral", "male", "female"):
        raise ValueError(f"gender: expected 'neutral', 'male' or 'female', got {gender!r}")
    filename = f"SMPLX_{gender.upper()}.npz"
    given = model_path if model_path is not None else os.environ.get(ENV_DIR)
    if not given:
        raise SmplxFileError(_where_to_get(f"No SMPL-X model given: expected {filename} via model_path or ${ENV_DIR}"))
    root = Path(given).expanduser()
    if root.is_file():
        return root
    candidates = [root / filename, root / "smplx" / filename]
    for path in candidates:
        if path.is_file():
            return path
    raise SmplxFileError(_where_to_get(f"SMPL-X model file not found: expected {' or '.join(map(str, candidates))}"))


def validate_model_file(path: Path) -> None:
    """Check that ``path`` is an SMPL-X ``.npz`` with the arrays ``smplx`` reads, of consistent shapes."""
    try:
        # Only the numeric arrays are read, so no pickled object in the file is ever unpickled here.
        with np.load(path, allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files if k in _REQUIRED}
    except (OSError, ValueError) as err:
        message = f"{path} is not a readable .npz file ({err}); expected an SMPL-X model"
        raise SmplxFileError(_where_to_get(message)) from err
    missing = sorted(set(_REQUIRED) - set(arrays))
    if missing:
        raise SmplxFileError(_where_to_get(f"{path} lacks the SMPL-X arrays {missing}; expected an SMPLX_*.npz model"))
    sizes: dict[str, int] = {}
    for key, spec in _REQUIRED.items():
        shape = arrays[key].shape
        ok = len(shape) == len(spec)
        for want, got in zip(spec, shape, strict=False):
            if isinstance(want, int):
                ok &= got == want
            elif isinstance(want, str):
                ok &= sizes.setdefault(want, got) == got
        if not ok:
            raise SmplxFileError(
                f"{path}: array {key!r} has shape {list(shape)}, expected {list(spec)} (SMPL-X layout)"
            )
    faces = arrays["f"]
    if faces.min() < 0 or faces.max() >= sizes["V"]:
        raise SmplxFileError(f"{path}: array 'f' indexes vertices outside [0, {sizes['V']})")


def _sparse_weights(dense: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every non-zero weight of ``[V, J]`` as ``[V, K]`` indices / weights, K the most per vertex."""
    k = max(1, int((dense > 0).sum(1).max()))
    order = np.argsort(-dense, axis=1, kind="stable")[:, :k]
    return order.astype(np.int64), np.take_along_axis(dense, order, axis=1)


def find_correspondences(
    model_file: Path, flame_ids: str | os.PathLike | None, mano_ids: str | os.PathLike | None
) -> tuple[Path | None, Path | None]:
    """The FLAME and MANO correspondence files: the given ones (which must exist), else those found
    next to the model file or one folder up, else None."""

    def pick(given: str | os.PathLike | None, filename: str) -> Path | None:
        if given is not None:
            path = Path(given).expanduser()
            if not path.is_file():
                raise SmplxFileError(_where_to_get(f"correspondence file not found: {path} (expected {filename})"))
            return path
        for folder in (model_file.parent, model_file.parent.parent):
            if (folder / filename).is_file():
                return folder / filename
        return None

    return pick(flame_ids, FLAME_IDS_FILE), pick(mano_ids, MANO_IDS_FILE)


def _id_mask(ids: np.ndarray, num_verts: int, source: Path) -> np.ndarray:
    ids = np.asarray(ids).reshape(-1).astype(np.int64)
    if ids.size == 0 or ids.min() < 0 or ids.max() >= num_verts:
        raise SmplxFileError(f"{source}: vertex ids must index the {num_verts} SMPL-X vertices")
    mask = np.zeros(num_verts, dtype=bool)
    mask[ids] = True
    return mask


def build_smplx(
    model_file: Path,
    gender: str,
    num_betas: int,
    flame_file: Path | None = None,
    mano_file: Path | None = None,
) -> tuple[BodyData, ShapeBasis]:
    """The rig and shape basis of an SMPL-X model file, read through ``smplx.SMPLX``.

    ``flame_file`` / ``mano_file``: correspondence files (:func:`find_correspondences`), or None to
    derive the head and hands from the skinning weights.
    """
    import smplx

    validate_model_file(model_file)
    model = smplx.SMPLX(
        model_path=str(model_file),
        gender=gender,
        ext="npz",
        num_betas=num_betas,
        use_pca=False,
        flat_hand_mean=True,
        dtype=torch.float64,
    )
    v_template = model.v_template.numpy()
    regressor = model.J_regressor.numpy()
    dense = model.lbs_weights.numpy()
    parents = model.parents.numpy().astype(np.int64)
    faces = np.asarray(model.faces, dtype=np.int64)
    skin_indices, skin_weights = _sparse_weights(dense)
    num_verts = len(v_template)

    if mano_file is not None:
        with open(mano_file, "rb") as f:
            mano = pickle.load(f, encoding="latin1")
        if not isinstance(mano, dict) or not {"left_hand", "right_hand"} <= set(mano):
            raise SmplxFileError(f"{mano_file}: expected a dict with 'left_hand' and 'right_hand' vertex ids")
        left, right = (_id_mask(mano[k], num_verts, mano_file) for k in ("left_hand", "right_hand"))
    else:
        left, right = (
            parts.region_from_weights(skin_indices, skin_weights, SMPLX_JOINTS, _HAND_JOINTS[side])
            for side in ("left", "right")
        )
    if flame_file is not None:
        head = _id_mask(np.load(flame_file), num_verts, flame_file)
    else:
        head = parts.region_from_weights(skin_indices, skin_weights, SMPLX_JOINTS, _HEAD_JOINTS)
    face = parts.front_of_head(v_template, head) & ~left & ~right

    shapedirs = model.shapedirs.numpy()  # [V, 3, C]
    vert_dirs = np.moveaxis(shapedirs, -1, 0)
    data = BodyData(
        name="smplx",
        source=f"smplx {smplx_version()} file {model_file.resolve()} ({gender}, {num_betas} betas)",
        joint_names=SMPLX_JOINTS,
        parents=tuple(int(p) for p in parents),
        rest_verts=v_template,
        rest_joints=regressor @ v_template,
        faces=faces,
        skin_indices=skin_indices,
        skin_weights=skin_weights,
        part_labels=parts.compose_labels(num_verts, face, left, right),
        semantic_joints={name: (name, name) for name in SEMANTIC_JOINTS},
        shape_names=tuple(f"beta{i}" for i in range(vert_dirs.shape[0])),
        default_shape=np.zeros(vert_dirs.shape[0]),
        shape_bounds=None,
    )
    basis = ShapeBasis(
        vert_dirs=vert_dirs,
        joint_dirs=np.einsum("jv,cvx->cjx", regressor, vert_dirs),
        base_verts=v_template,
        base_joints=regressor @ v_template,
    )
    return data, basis


def smplx_version() -> str:
    return importlib.metadata.version("smplx")

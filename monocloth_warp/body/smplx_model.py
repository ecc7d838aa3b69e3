"""The SMPL-X backend, from model files the user supplies (registration-only upstream).

The model is read by the ``smplx`` package from ``SMPLX_{GENDER}.npz``: pass ``model_path`` (the
file, or a folder holding it or a ``smplx/`` folder holding it) or set ``$MONOCLOTH_SMPLX_DIR``.
SMPL-X's own frame is the project's (y up, facing +z, x toward the body's left), its rest pose is
the T-pose with flat hands, and its 55 joints are :data:`SMPLX_JOINTS`.

Bodies are pure linear blend skinning of the shaped template (built at the ``betas`` given to
:func:`build_smplx`): SMPL-X's pose-corrective blendshapes and facial expressions are not applied
(the avatar's Gaussians are skinned the same way, so body and avatar agree). What SMPL shares with
it lives in :mod:`~monocloth_warp.body.smpl_family`.

Parts: hands from the user's ``MANO_SMPLX_vertex_ids.pkl`` and the head from
``SMPL-X__FLAME_vertex_ids.npy`` (both from the SMPL-X download page) when found next to the model
or given explicitly; otherwise from the skinning weights (hand: wrist and finger joints; head:
head, jaw and eye joints). The face is the front of the head in either case.
"""

from __future__ import annotations

import os
import pickle
from pathlib import Path

import numpy as np
import torch

from . import parts, smpl_family
from .rig import BodyData, ShapeBasis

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
    smpl_family.check_gender(gender)
    filename = f"SMPLX_{gender.upper()}.npz"
    return smpl_family.find_file(
        model_path, "SMPL-X", ENV_DIR, [filename], "smplx", lambda message: SmplxFileError(_where_to_get(message))
    )


def validate_model_file(path: Path) -> None:
    """Check that ``path`` is an SMPL-X ``.npz`` with the arrays ``smplx`` reads, of consistent shapes."""
    try:
        # Only the numeric arrays are read, so no pickled object in the file is ever unpickled here.
        with np.load(path, allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files if k in _REQUIRED}
    except (OSError, ValueError) as err:
        message = f"{path} is not a readable .npz file ({err}); expected an SMPL-X model"
        raise SmplxFileError(_where_to_get(message)) from err
    smpl_family.check_arrays(path, arrays, _REQUIRED, "SMPL-X", SmplxFileError)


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
    betas: np.ndarray | None = None,
) -> tuple[BodyData, ShapeBasis]:
    """The rig and shape basis of an SMPL-X model file, read through ``smplx.SMPLX``.

    ``flame_file`` / ``mano_file``: correspondence files (:func:`find_correspondences`), or None to
    derive the head and hands from the skinning weights. ``betas``: the shape the rig is built at
    (zero-padded; None: the mean shape).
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
    betas = smpl_family.betas_vector(betas, model.num_betas, str(model_file))

    def part_labels(rest_verts: np.ndarray, skin_indices: np.ndarray, skin_weights: np.ndarray) -> np.ndarray:
        num_verts = len(rest_verts)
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
        face = parts.front_of_head(rest_verts, head) & ~left & ~right
        return parts.compose_labels(num_verts, face, left, right)

    source = f"smplx {smplx_version()} file {model_file.resolve()} ({gender}, {model.num_betas} betas)"
    return smpl_family.rig_and_basis(model, "smplx", source, SMPLX_JOINTS, part_labels, betas)


smplx_version = smpl_family.smplx_version

"""The SMPL backend, from the model file the user supplies (registration-only upstream).

The model is read by the ``smplx`` package (its ``SMPL`` class) from ``SMPL_{GENDER}.pkl`` or
``.npz``, or the release's own names (``basicModel_neutral_lbs_10_207_0_v1.0.0.pkl``,
``basicmodel_m_lbs_10_207_0_v1.0.0.pkl``, ``basicModel_f_lbs_10_207_0_v1.0.0.pkl``): pass
``model_path`` (the file, or a folder holding it or a ``smpl/`` folder holding it) or set
``$MONOCLOTH_SMPL_DIR``. SMPL's frame is the project's (y up, facing +z, x toward the body's left),
its rest pose the T-pose, and its 24 joints are :data:`SMPL_JOINTS`: the 22 SMPL-X body joints, then
``left_hand`` and ``right_hand``.

The official ``.pkl`` files are Python-2 pickles holding ``chumpy`` arrays and ``scipy`` sparse
matrices. They are read without chumpy by a restricted unpickler (:func:`read_pickle`) that maps
chumpy's classes to a stub keeping the array, builds the sparse matrices from their arrays, and
refuses any other class.

Bodies are pure linear blend skinning of the shaped template: SMPL's pose-corrective blendshapes
are not applied (:mod:`~monocloth_warp.body.smpl_family`). Parts come from the skinning weights
(hands: wrist and hand joints; head: the head joint), the face being the front of the head.
"""

from __future__ import annotations

import contextlib
import io
import os
import pickle
from pathlib import Path

import numpy as np
import scipy.sparse as sp
import torch

from . import parts, smpl_family
from .rig import SEMANTIC_JOINTS, BodyData, ShapeBasis

SMPL_URL = "https://smpl.is.tue.mpg.de"
ENV_DIR = "MONOCLOTH_SMPL_DIR"
SMPL_JOINTS: tuple[str, ...] = (*SEMANTIC_JOINTS, "left_hand", "right_hand")
RELEASE_NAMES = {
    "neutral": "basicModel_neutral_lbs_10_207_0_v1.0.0.pkl",
    "male": "basicmodel_m_lbs_10_207_0_v1.0.0.pkl",
    "female": "basicModel_f_lbs_10_207_0_v1.0.0.pkl",
}
_HAND_JOINTS = {side: {f"{side}_wrist", f"{side}_hand"} for side in ("left", "right")}
_HEAD_JOINTS = {"head"}
_REQUIRED = {
    "v_template": ("V", 3),
    "f": ("F", 3),
    "J_regressor": (24, "V"),
    "kintree_table": (2, 24),
    "weights": ("V", 24),
    "shapedirs": ("V", 3, None),
    "posedirs": ("V", 3, 207),
}


class SmplFileError(FileNotFoundError):
    """A SMPL model file is missing or malformed."""


def _where_to_get(expected: str) -> str:
    return (
        f"{expected}. SMPL cannot be shipped with this package: register at {SMPL_URL}, download the SMPL "
        f"model (pkl), and pass model_path=<file or folder> or set ${ENV_DIR} to the folder holding "
        "SMPL_NEUTRAL.pkl (or SMPL_MALE / SMPL_FEMALE, .pkl or .npz, or the release's basicModel_*.pkl)"
    )


def model_filenames(gender: str) -> list[str]:
    """The file names looked for, in order, for one gender."""
    smpl_family.check_gender(gender)
    stem = f"SMPL_{gender.upper()}"
    return [f"{stem}.pkl", f"{stem}.npz", RELEASE_NAMES[gender]]


def find_model_file(model_path: str | os.PathLike | None, gender: str) -> Path:
    """The SMPL model file to read, from ``model_path`` or ``$MONOCLOTH_SMPL_DIR``."""
    names = model_filenames(gender)
    return smpl_family.find_file(
        model_path, "SMPL", ENV_DIR, names, "smpl", lambda message: SmplFileError(_where_to_get(message))
    )


# ---------------------------------------------------------------------------------- the pickle


class _ChumpyArray:
    """Stands in for a pickled ``chumpy`` object: keeps the array of its ``x`` term."""

    state = None

    def __setstate__(self, state) -> None:
        self.state = state[0] if isinstance(state, tuple) else state

    def array(self, path: Path, key: str) -> np.ndarray:
        if not isinstance(self.state, dict) or not isinstance(self.state.get("x"), np.ndarray):
            raise SmplFileError(f"{path}: array {key!r} is a chumpy expression, not a stored array")
        return self.state["x"]


class _SparseMatrix:
    """Stands in for a pickled ``scipy.sparse`` matrix (CSC or CSR, :attr:`build`): keeps its arrays."""

    build = sp.csc_matrix
    state = None

    def __setstate__(self, state) -> None:
        self.state = state

    def array(self, path: Path, key: str) -> np.ndarray:
        s = self.state if isinstance(self.state, dict) else {}
        shape = s.get("_shape", s.get("shape"))
        if shape is None or not {"data", "indices", "indptr"} <= set(s):
            raise SmplFileError(f"{path}: array {key!r} is not a readable sparse matrix")
        return type(self).build((s["data"], s["indices"], s["indptr"]), shape=tuple(shape)).toarray()


class _CsrMatrix(_SparseMatrix):
    build = sp.csr_matrix


def _multiarray(name: str):
    try:
        from numpy._core import multiarray
    except ImportError:  # NumPy 1.x
        from numpy.core import multiarray
    return getattr(multiarray, name)


class _Refused(pickle.UnpicklingError):
    """A class the SMPL pickle names but :class:`_SmplUnpickler` does not resolve."""


_BUILTINS = frozenset(
    [("copyreg", "_reconstructor"), ("copy_reg", "_reconstructor"), ("_codecs", "encode")]
    + [(m, n) for m in ("builtins", "__builtin__") for n in ("object", "set", "frozenset")]
)


class _SmplUnpickler(pickle.Unpickler):
    """Resolves only the classes a SMPL model pickle holds; anything else is refused.

    Python-2 pickles name ``copy_reg`` / ``__builtin__`` and ``numpy.core``; they reach
    :meth:`find_class` under those names. ``_codecs.encode`` is how Python 3 pickles bytes at
    protocol 2 (an array's buffer).
    """

    def find_class(self, module: str, name: str):
        if module == "chumpy" or module.startswith("chumpy."):
            return _ChumpyArray
        if module.startswith("scipy.sparse") and name in ("csc_matrix", "csr_matrix"):
            return _SparseMatrix if name == "csc_matrix" else _CsrMatrix
        if module == "numpy" and name in ("ndarray", "dtype"):
            return getattr(np, name)
        if module in ("numpy.core.multiarray", "numpy._core.multiarray") and name in ("_reconstruct", "scalar"):
            return _multiarray(name)
        if (module, name) in _BUILTINS:
            return super().find_class(module, name)
        raise _Refused(f"{module}.{name}")


def read_pickle(path: Path) -> dict[str, np.ndarray]:
    """The arrays of a SMPL ``.pkl`` (chumpy-era Python-2 pickle or a plain one), without chumpy.

    Only numpy arrays, chumpy arrays (their stored ``x``), CSC/CSR sparse matrices (made dense)
    and plain Python values are accepted; a pickle naming any other class is refused unread.
    """
    try:
        with open(path, "rb") as f:
            raw = _SmplUnpickler(f, encoding="latin1").load()
    except _Refused as err:
        raise SmplFileError(
            f"{path}: the pickle holds {err}, which is not part of a SMPL model; refusing to load it"
        ) from err
    except (pickle.UnpicklingError, OSError, EOFError, ValueError, TypeError, AttributeError) as err:
        raise SmplFileError(_where_to_get(f"{path} is not a readable SMPL pickle ({err})")) from err
    if not isinstance(raw, dict):
        raise SmplFileError(f"{path}: expected a pickled dict of SMPL arrays, got {type(raw).__name__}")
    arrays = {}
    for key in _REQUIRED:
        if key in raw:
            value = raw[key]
            arrays[key] = value.array(path, key) if isinstance(value, _ChumpyArray | _SparseMatrix) else value
    return arrays


def read_model_file(path: Path) -> dict[str, np.ndarray]:
    """The arrays of a SMPL ``.pkl`` or ``.npz``, checked (names and shapes)."""
    if path.suffix == ".npz":
        try:
            with np.load(path, allow_pickle=False) as npz:
                arrays = {k: npz[k] for k in npz.files if k in _REQUIRED}
        except (OSError, ValueError) as err:
            raise SmplFileError(_where_to_get(f"{path} is not a readable .npz file ({err})")) from err
    else:
        arrays = read_pickle(path)
    for key, value in arrays.items():
        if not isinstance(value, np.ndarray) or not np.issubdtype(value.dtype, np.number):
            raise SmplFileError(f"{path}: array {key!r} is a {type(value).__name__}, expected a numeric array")
    smpl_family.check_arrays(path, arrays, _REQUIRED, "SMPL", SmplFileError)
    return arrays


def build_smpl(
    model_file: Path, gender: str, num_betas: int, betas: np.ndarray | None = None
) -> tuple[BodyData, ShapeBasis]:
    """The rig and shape basis of a SMPL model file, read through ``smplx.SMPL``, at ``betas``
    (zero-padded; None: the mean shape)."""
    import smplx
    from smplx.utils import Struct

    arrays = read_model_file(model_file)
    with contextlib.redirect_stdout(io.StringIO()):  # smplx prints a warning for 10-beta files
        model = smplx.SMPL(
            model_path=str(model_file), data_struct=Struct(**arrays), num_betas=num_betas, dtype=torch.float64
        )
    betas = smpl_family.betas_vector(betas, model.num_betas, str(model_file))

    def part_labels(rest_verts: np.ndarray, skin_indices: np.ndarray, skin_weights: np.ndarray) -> np.ndarray:
        left, right = (
            parts.region_from_weights(skin_indices, skin_weights, SMPL_JOINTS, _HAND_JOINTS[side])
            for side in ("left", "right")
        )
        head = parts.region_from_weights(skin_indices, skin_weights, SMPL_JOINTS, _HEAD_JOINTS)
        face = parts.front_of_head(rest_verts, head) & ~left & ~right
        return parts.compose_labels(len(rest_verts), face, left, right)

    source = f"smplx {smpl_family.smplx_version()} SMPL file {model_file.resolve()} ({gender}, {model.num_betas} betas)"
    return smpl_family.rig_and_basis(model, "smpl", source, SMPL_JOINTS, part_labels, betas)

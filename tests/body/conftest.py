"""Body-model fixtures: tiny synthetic SMPL and SMPL-X model files (the Anny fixtures are in ``tests/conftest.py``)."""

from __future__ import annotations

import pickle
import sys
import types
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp

# ---------------------------------------------------------------------------------------- SMPL-X

SMPLX_PARENTS = [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 15, 15, 15]
SMPLX_PARENTS += [20, 25, 26, 20, 28, 29, 20, 31, 32, 20, 34, 35, 20, 37, 38]
SMPLX_PARENTS += [21, 40, 41, 21, 43, 44, 21, 46, 47, 21, 49, 50, 21, 52, 53]
_LEFT_BODY = {  # joint: position (T-pose, metres; the right side mirrors x)
    1: (0.06, -0.09, 0.0),
    4: (0.10, -0.47, 0.0),
    7: (0.09, -0.86, -0.04),
    10: (0.12, -0.92, 0.08),
    13: (0.08, 0.42, 0.0),
    16: (0.17, 0.44, -0.01),
    18: (0.42, 0.42, -0.02),
    20: (0.67, 0.42, -0.01),
    23: (0.03, 0.69, 0.09),
}
_CENTRE = {0: (0, 0, 0), 3: (0, 0.11, -0.01), 6: (0, 0.24, 0), 9: (0, 0.30, 0.01), 12: (0, 0.51, -0.02)}
_CENTRE |= {15: (0, 0.64, 0.02), 22: (0, 0.60, 0.05)}
_FINGERS = {"index": 0.03, "middle": 0.01, "pinky": -0.03, "ring": -0.01}


def synthetic_smplx_joints() -> np.ndarray:
    """``[55, 3]`` joint positions of a T-posed stick figure in SMPL-X joint order."""
    joints = np.zeros((55, 3))
    for j, p in _CENTRE.items():
        joints[j] = p
    for j, p in _LEFT_BODY.items():
        joints[j] = p
        joints[j + 1] = (-p[0], p[1], p[2])
    for side, wrist, first in (("left", 20, 25), ("right", 21, 40)):
        sign = 1.0 if side == "left" else -1.0
        for f, z in enumerate(_FINGERS.values()):
            for k in range(3):
                joints[first + 3 * f + k] = joints[wrist] + (sign * (0.09 + 0.03 * k), 0.0, z)
        for k in range(3):
            joints[first + 12 + k] = joints[wrist] + (sign * (0.03 + 0.02 * k), -0.01, 0.05)
    return joints


def _octahedra(joints: np.ndarray, parents: list[int], head: int, seed: int, num_shapes: int) -> dict[str, np.ndarray]:
    """An octahedron of vertices per joint, skinned 0.7 to its joint and 0.3 to the parent; the joint
    regressor averages each cluster (so joints are the cluster centres); ``num_shapes`` smooth random
    shape directions."""
    rng = np.random.default_rng(seed)
    num_joints = len(joints)
    octa = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
    octa_faces = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]])
    radius = np.full(num_joints, 0.02)
    radius[head] = 0.09  # a head big enough to have a front and a back
    verts, faces, weights = [], [], np.zeros((num_joints * 6, num_joints))
    for j in range(num_joints):
        verts.append(joints[j] + radius[j] * octa)
        faces.append(octa_faces + 6 * j)
        rows = slice(6 * j, 6 * j + 6)
        if j == 0:
            weights[rows, 0] = 1.0
        else:
            weights[rows, j], weights[rows, parents[j]] = 0.7, 0.3
    v_template = np.concatenate(verts)
    regressor = np.zeros((num_joints, len(v_template)))
    for j in range(num_joints):
        regressor[j, 6 * j : 6 * j + 6] = 1.0 / 6.0
    centres = rng.normal(size=(num_shapes, 3, 3))
    return {
        "v_template": v_template,
        "f": np.concatenate(faces).astype(np.int64),
        "J_regressor": regressor,
        "kintree_table": np.stack([np.array(parents) % (2**32), np.arange(num_joints)]).astype(np.int64),
        "weights": weights,
        "shapedirs": 0.01 * np.tanh(np.einsum("vx,cxy->vyc", v_template, centres)),
    }


def write_synthetic_smplx(path: Path, seed: int = 0) -> dict[str, np.ndarray]:
    """Write a tiny model in the SMPL-X ``.npz`` layout (:func:`_octahedra`): 10 betas + 10
    expressions, zero pose correctives."""
    arrays = _octahedra(synthetic_smplx_joints(), SMPLX_PARENTS, 15, seed, 20)
    arrays |= {
        "posedirs": np.zeros((len(arrays["v_template"]), 3, 486)),
        "hands_componentsl": np.eye(45),
        "hands_componentsr": np.eye(45),
        "hands_meanl": np.zeros(45),
        "hands_meanr": np.zeros(45),
        "lmk_faces_idx": np.zeros(51, dtype=np.int64),
        "lmk_bary_coords": np.full((51, 3), 1.0 / 3.0),
    }
    np.savez(path, **arrays)
    return arrays


# ------------------------------------------------------------------------------------------ SMPL

SMPL_PARENTS = [*SMPLX_PARENTS[:22], 20, 21]


def synthetic_smpl_joints() -> np.ndarray:
    """``[24, 3]``: the SMPL-X stick figure's 22 body joints, then a hand joint beyond each wrist."""
    body = synthetic_smplx_joints()[:22]
    return np.concatenate([body, body[[20, 21]] + [[0.08, 0.0, 0.0], [-0.08, 0.0, 0.0]]])


class _ChumpyStubs:
    """Classes named like chumpy's (``chumpy.ch.Ch``), importable only while writing a pickle."""

    def __enter__(self):
        self.modules = {name: types.ModuleType(name) for name in ("chumpy", "chumpy.ch")}
        ch = type("Ch", (), {"__module__": "chumpy.ch"})
        self.modules["chumpy.ch"].Ch = ch
        self.previous = {name: sys.modules.get(name) for name in self.modules}
        sys.modules.update(self.modules)
        return ch

    def __exit__(self, *exc):
        for name, module in self.previous.items():
            if module is None:
                sys.modules.pop(name)
            else:
                sys.modules[name] = module


def write_synthetic_smpl(path: Path, seed: int = 0, extra=None) -> dict[str, np.ndarray]:
    """Write a tiny model (:func:`_octahedra`, 10 betas, zero pose correctives) in the SMPL layout.

    ``.npz``: plain arrays. ``.pkl``: as the official release, a protocol-2 pickle (Python-2 names)
    of ``chumpy.ch.Ch`` objects (their ``x`` term holding the array, with chumpy's other state),
    a ``scipy.sparse`` CSC joint regressor and a few non-array entries; ``extra`` adds entries (a
    dict, or a function of the stub ``Ch`` class returning one).
    """
    arrays = _octahedra(synthetic_smpl_joints(), SMPL_PARENTS, 15, seed, 10)
    arrays["posedirs"] = np.zeros((len(arrays["v_template"]), 3, 207))
    if path.suffix == ".npz":
        np.savez(path, **arrays)
        return arrays
    with _ChumpyStubs() as ch:

        def chumpy(a: np.ndarray):
            obj = ch()
            obj.__dict__.update(x=a, _dirty_vars=set(), _itr=None, _depends_on_deps={}, _make_dense=False)
            return obj

        raw = {k: chumpy(arrays[k]) for k in ("v_template", "shapedirs", "posedirs", "weights")}
        raw |= {"f": arrays["f"].astype(np.uint32), "kintree_table": arrays["kintree_table"]}
        raw |= {"J_regressor": sp.csc_matrix(arrays["J_regressor"]), "bs_style": "lbs", "bs_type": "lrotmin"}
        raw |= {"J": synthetic_smpl_joints(), "vert_sym_idxs": np.arange(len(arrays["v_template"]))}
        raw |= extra(ch) if callable(extra) else extra or {}
        with open(path, "wb") as f:
            pickle.dump(raw, f, protocol=2)
    return arrays


@pytest.fixture(scope="session")
def smplx_dir(tmp_path_factory) -> Path:
    """A folder holding a synthetic ``SMPLX_NEUTRAL.npz`` (no correspondence files)."""
    folder = tmp_path_factory.mktemp("smplx")
    write_synthetic_smplx(folder / "SMPLX_NEUTRAL.npz")
    return folder


@pytest.fixture(scope="session")
def smplx_with_correspondences(tmp_path_factory) -> Path:
    """A folder with the synthetic model and FLAME / MANO correspondence files next to it."""
    folder = tmp_path_factory.mktemp("smplx-corr")
    write_synthetic_smplx(folder / "SMPLX_NEUTRAL.npz")
    head = np.arange(6 * 15, 6 * 16)  # the head cluster only (no jaw or eyes)
    np.save(folder / "SMPL-X__FLAME_vertex_ids.npy", head)
    with open(folder / "MANO_SMPLX_vertex_ids.pkl", "wb") as f:
        pickle.dump({"left_hand": np.arange(6 * 20, 6 * 21), "right_hand": np.arange(6 * 21, 6 * 22)}, f)
    return folder


@pytest.fixture
def smplx_cache(tmp_path, monkeypatch):
    """A fresh project cache for one SMPL-X test."""
    monkeypatch.setenv("MONOCLOTH_CACHE_DIR", str(tmp_path / "cache"))
    return tmp_path / "cache"


@pytest.fixture(scope="session")
def smpl_dir(tmp_path_factory) -> Path:
    """A folder holding a synthetic, chumpy-style ``SMPL_NEUTRAL.pkl``."""
    folder = tmp_path_factory.mktemp("smpl")
    write_synthetic_smpl(folder / "SMPL_NEUTRAL.pkl")
    return folder


def smplx_lbs(reference, betas, pose, transl):
    """smplx's own LBS of ``reference`` (an ``smplx.SMPL`` / ``SMPLX`` module; rotation matrices in, since
    smplx's Rodrigues adds 1e-8 to every rotation vector; posedirs are zero in the files) → (verts, joints),
    both moved by ``transl``."""
    from smplx.lbs import lbs

    verts, joints = lbs(
        betas.expand(len(pose), -1),
        pose,
        reference.v_template,
        reference.shapedirs,
        reference.posedirs,
        reference.J_regressor,
        reference.parents,
        reference.lbs_weights,
        pose2rot=False,
    )
    return verts + transl[:, None], joints + transl[:, None]

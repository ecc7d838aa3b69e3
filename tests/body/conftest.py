"""Body-model fixtures: one Anny instantiation per session, and a tiny synthetic SMPL-X model file.

Anny's first instantiation on a machine builds ~790 MB under ``~/.cache/anny`` (about three
minutes); every Anny test shares the single instance made here. Body models are loaded through
``load_body_model`` with the project's cache in a session temporary folder and Anny's
instantiation redirected to that instance, so the loader's real code path runs.
"""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pytest

from monocloth_warp.body import anny_model, load_body_model


class AnnyCounter:
    """Hands out the session's Anny instance and counts how often the loader asked for one."""

    def __init__(self) -> None:
        self.calls = 0
        self._model = None

    def __call__(self):
        self.calls += 1
        if self._model is None:
            import anny

            self._model = anny.Anny()
        return self._model


@pytest.fixture(scope="session")
def anny_counter(tmp_path_factory):
    counter = AnnyCounter()
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("MONOCLOTH_CACHE_DIR", str(tmp_path_factory.mktemp("monocloth-cache")))
        mp.setattr(anny_model, "instantiate_anny", counter)
        yield counter


@pytest.fixture(scope="session")
def anny_instance(anny_counter):
    """The session's ``anny.Anny()``."""
    model = anny_counter()
    anny_counter.calls -= 1  # handing it to a test is not a loader request
    return model


@pytest.fixture(scope="session")
def load_anny(anny_counter):
    """``load_body_model('anny', **options)`` with the session's cache and Anny instance."""

    def load(**options):
        return load_body_model("anny", **options)

    return load


@pytest.fixture(scope="session")
def anny_star(load_anny):
    """The default model: star canonical pose, ~50k-vertex upsampled template, float32."""
    return load_anny()


@pytest.fixture(scope="session")
def anny_rest64(load_anny):
    """Canonical = rest pose, float64, no upsampling: the model that must match Anny's own forward."""
    import torch

    return load_anny(canonical="rest", upsample_vertices=0, dtype=torch.float64)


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


def write_synthetic_smplx(path: Path, seed: int = 0) -> dict[str, np.ndarray]:
    """Write a tiny model in the SMPL-X ``.npz`` layout: an octahedron of vertices per joint.

    Each cluster is skinned 0.7 to its joint and 0.3 to the parent, the joint regressor averages
    the cluster (so joints are the cluster centres), the shape space has 10 betas + 10 expressions
    of smooth random offsets, and pose correctives are zero.
    """
    rng = np.random.default_rng(seed)
    joints = synthetic_smplx_joints()
    octa = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
    octa_faces = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]])
    radius = np.full(55, 0.02)
    radius[15] = 0.09  # a head big enough to have a front and a back
    verts, faces, weights = [], [], np.zeros((55 * 6, 55))
    for j in range(55):
        verts.append(joints[j] + radius[j] * octa)
        faces.append(octa_faces + 6 * j)
        rows = slice(6 * j, 6 * j + 6)
        if j == 0:
            weights[rows, 0] = 1.0
        else:
            weights[rows, j], weights[rows, SMPLX_PARENTS[j]] = 0.7, 0.3
    v_template = np.concatenate(verts)
    regressor = np.zeros((55, len(v_template)))
    for j in range(55):
        regressor[j, 6 * j : 6 * j + 6] = 1.0 / 6.0
    centres = rng.normal(size=(20, 3, 3))
    shapedirs = 0.01 * np.tanh(np.einsum("vx,cxy->vyc", v_template, centres))
    arrays = {
        "v_template": v_template,
        "f": np.concatenate(faces).astype(np.int64),
        "J_regressor": regressor,
        "kintree_table": np.stack([np.array(SMPLX_PARENTS) % (2**32), np.arange(55)]).astype(np.int64),
        "weights": weights,
        "shapedirs": shapedirs,
        "posedirs": np.zeros((len(v_template), 3, 486)),
        "hands_componentsl": np.eye(45),
        "hands_componentsr": np.eye(45),
        "hands_meanl": np.zeros(45),
        "hands_meanr": np.zeros(45),
        "lmk_faces_idx": np.zeros(51, dtype=np.int64),
        "lmk_bary_coords": np.full((51, 3), 1.0 / 3.0),
    }
    np.savez(path, **arrays)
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

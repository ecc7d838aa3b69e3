"""Shared fixtures: every kernel test runs on every available device (CPU always, CUDA when present);
one Anny body model per session for every test that needs one; a tiny synthetic subject for the
trainer, evaluation and command-line tests.

Anny's first instantiation on a machine builds ~790 MB under ``~/.cache/anny`` (about three
minutes); every Anny test shares the single instance made here. Body models are loaded through
``load_body_model`` with the project's cache in a session temporary folder and Anny's
instantiation redirected to that instance, so the loader's real code path runs.
"""

from __future__ import annotations

import json
import os

import pytest
import torch


def _cuda_available() -> bool:
    if not torch.cuda.is_available():
        return False
    import warp as wp

    wp.init()
    return wp.is_cuda_available()


# One torch thread for the whole suite: results are then bitwise reproducible (multi-threaded CPU
# reductions are not), and on a 2-core machine the second thread mostly spin-waits.
torch.set_num_threads(1)

DEVICES = ["cpu"] + (["cuda"] if _cuda_available() else [])
DTYPES = [torch.float32, torch.float64]


@pytest.fixture(params=DEVICES)
def device(request) -> torch.device:
    # With its index: a tensor's device is cuda:0, and torch.device("cuda") does not compare equal to it.
    return torch.device("cuda", torch.cuda.current_device()) if request.param == "cuda" else torch.device("cpu")


@pytest.fixture(params=DTYPES, ids=["f32", "f64"])
def dtype(request) -> torch.dtype:
    return request.param


@pytest.fixture
def gen() -> torch.Generator:
    """A seeded CPU generator: draw on the CPU, then move, so values match across devices."""
    return torch.Generator().manual_seed(1234)


# ---------------------------------------------------------------------------------------- Anny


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
        from monocloth_warp.body import anny_model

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
    from monocloth_warp.body import load_body_model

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
    return load_anny(canonical="rest", upsample_vertices=0, dtype=torch.float64)


# ------------------------------------------------------------------------- a tiny synthetic subject

TINY_FRAMES, TINY_SIZE = 10, 48


@pytest.fixture(scope="session")
def tiny_subject(anny_star, tmp_path_factory):
    """A 10-frame, 48×48 synthetic subject: Anny turning, a striped 'shirt' that is a shell around the
    torso; 8 training frames, 2 held out at the end, 4 novel views of each, ground-truth meshes."""
    from monocloth_warp.avatar.posing import vertex_normals
    from monocloth_warp.body import builtin_motion
    from monocloth_warp.data import load_subject
    from monocloth_warp.data.cameras import CameraPath
    from monocloth_warp.data.subject import Body
    from monocloth_warp.synth.scene import SynthConfig, SynthMesh, synthesize_subject

    body = anny_star
    motion = builtin_motion("turn_and_swing", body, duration=TINY_FRAMES / 30)
    pose, transl = motion.poses[:TINY_FRAMES], motion.transl[:TINY_FRAMES]
    _, verts = body.forward(pose, transl=transl)
    tpl = body.template
    y = tpl.verts[:, 1]
    torso = (y > -0.15) & (y < 0.45) & (tpl.part_labels == 0) & (tpl.verts[:, 0].abs() < 0.2)
    faces = tpl.faces[torso[tpl.faces].all(1)]
    used = torch.unique(faces)
    remap = torch.full((tpl.num_verts,), -1)
    remap[used] = torch.arange(len(used))
    shell = (verts + 0.015 * vertex_normals(verts, tpl.faces))[:, used]
    skin = torch.tensor([0.8, 0.6, 0.5]).expand(tpl.num_verts, 3).clone()
    stripes = 0.5 + 0.4 * torch.sin(30 * shell[0][:, 1:2] + torch.tensor([0.0, 2.0, 4.0]))
    meshes = [
        SynthMesh("body", "body", verts, tpl.faces, vertex_colors=skin),
        SynthMesh("garment", "upper_garment", shell, remap[faces], vertex_colors=stripes),
    ]
    config = SynthConfig(width=TINY_SIZE, height=TINY_SIZE, camera=CameraPath("static", distance=2.6, height=0.1))
    path = tmp_path_factory.mktemp("tiny") / "subject"
    synthesize_subject(
        path, meshes, config, poses={"pose": pose.numpy(), "transl": transl.numpy()}, body=Body("anny", {})
    )
    return load_subject(path)


def pytest_sessionfinish(session, exitstatus):
    """Write the outcome counts where .ci/run asks, so CI can fail a run in which no test ran."""
    path = os.environ.get("MONOCLOTH_TEST_SUMMARY")
    if not path:
        return
    reporter = session.config.pluginmanager.get_plugin("terminalreporter")
    stats = reporter.stats if reporter is not None else {}
    counts = {key: len(stats.get(key, [])) for key in ("passed", "failed", "error", "skipped")}
    counts["exitstatus"] = int(exitstatus)
    with open(path, "w") as f:
        json.dump(counts, f)


# ------------------------------------------------------------------------- examples loaded as modules


def _load_example(relative: str):
    """``examples/<relative>`` (a script; examples/ is no package) imported as a module."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "examples" / relative
    spec = importlib.util.spec_from_file_location(path.stem + "_example", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="session")
def load_example():
    """The loader of example scripts as modules: ``load_example("benchmarks/bench_quality.py")``."""
    return _load_example


@pytest.fixture(scope="session")
def ablation():
    """``examples/ablation.py`` as a module."""
    return _load_example("ablation.py")


# ------------------------------------------------------------------------- a fitted avatar, two bodies


@pytest.fixture(scope="session")
def tiny_avatar_path(tiny_subject, anny_star, tmp_path_factory):
    """An avatar file fitted to ``tiny_subject`` for a few steps of the ``fast`` preset (a cloth set
    fixed after two), as ``Trainer.save_avatar`` writes it; for the tests of everything that uses a
    fitted avatar (animation, transfer, export, the command line). Load it per test with ``load_avatar``."""
    from monocloth_warp.training.config import preset, with_overrides
    from monocloth_warp.training.trainer import Trainer

    overrides = {"optim.steps": 4, "optim.decomposition_steps": 2, "optim.checkpoint_every": 100}
    run = tmp_path_factory.mktemp("tiny-fit")
    trainer = Trainer(with_overrides(preset("fast"), overrides), tiny_subject, anny_star, {}, run, log=lambda s: None)
    trainer.fit()
    assert trainer.avatar.cloth.any(), "the tiny fit must fix a cloth set"
    trainer.save_avatar(run / "avatar.pt")
    return run / "avatar.pt"


@pytest.fixture(scope="session")
def body_b(load_anny):
    """A second, heavier Anny body (``phenotype={"weight": 0.9, "muscle": 0.8}``, base mesh only) for
    clothing transfer between different shapes."""
    return load_anny(phenotype={"weight": 0.9, "muscle": 0.8}, upsample_vertices=0)

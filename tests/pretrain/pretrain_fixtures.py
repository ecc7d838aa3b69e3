"""Helpers of the pretraining tests (tests/ is no package: imported by name from this folder)."""

from __future__ import annotations

CORPUS_OPTIONS = ["--frames", "6", "--size", "32", "--novel-views", "0", "--quick", "--garments", "tshirt_trousers"]


def write_corpus(out, count: int = 2, *extra: str) -> int:
    """``monocloth synth-corpus`` of ``count`` tiny subjects into ``out``; the exit status."""
    from monocloth_warp.cli import main

    return main(["synth-corpus", "--count", str(count), "--out", str(out), "-q", *CORPUS_OPTIONS, *extra])


def tiny_config(**overrides):
    """The ``fast`` preset, shortened: 4 steps, the cloth set fixed after 2, checkpoints every 2."""
    from monocloth_warp.training.config import preset, with_overrides

    base = {"optim.steps": 4, "optim.decomposition_steps": 2, "optim.checkpoint_every": 2, "optim.log_every": 1}
    return with_overrides(preset("fast"), {**base, **overrides})

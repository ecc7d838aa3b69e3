"""Shared fixtures: every kernel test runs on every available device (CPU always, CUDA when present)."""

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


DEVICES = ["cpu"] + (["cuda"] if _cuda_available() else [])
DTYPES = [torch.float32, torch.float64]


@pytest.fixture(params=DEVICES)
def device(request) -> torch.device:
    return torch.device(request.param)


@pytest.fixture(params=DTYPES, ids=["f32", "f64"])
def dtype(request) -> torch.dtype:
    return request.param


@pytest.fixture
def gen() -> torch.Generator:
    """A seeded CPU generator: draw on the CPU, then move, so values match across devices."""
    return torch.Generator().manual_seed(1234)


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

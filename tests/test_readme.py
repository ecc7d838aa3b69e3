"""The README's promises that code can check: its kernel example runs as printed, and .ci/run finds its
test command."""

from __future__ import annotations

import re
from pathlib import Path

import torch

README = (Path(__file__).resolve().parents[1] / "README.md").read_text(encoding="utf-8")


def test_the_kernel_example_runs_as_printed():
    match = re.search(r"Every family on a 10×10 grid.*?```python\n(.*?)```", README, re.S)
    assert match, "README: the kernel toolkit's example block is missing"
    scope: dict = {}
    exec(compile(match.group(1), "README.md (kernel example)", "exec"), scope)
    assert scope["render"].shape == (1, 64, 64, 3) and scope["scales"].grad is not None
    assert torch.isfinite(scope["penalty"]).all() and scope["visible"].shape == (100,)


def test_the_ci_test_command_is_there():
    match = re.search(r"<!-- ci:test-command -->\s*```(?:bash|sh)?\n(.*?)```", README, re.S)
    assert match and "pytest" in match.group(1) and "torch==2.13.0" in match.group(1)

"""The wheel built from the repository installs the mapped packages and imports them."""

from __future__ import annotations

import os
import subprocess
import sys
import sysconfig
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_wheel_installs_kernels_and_training(tmp_path):
    dist = tmp_path / "dist"
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(dist), str(ROOT)],
        check=True,
    )
    (wheel,) = dist.glob("monocloth_warp-*.whl")

    env_dir = tmp_path / "venv"
    venv.create(env_dir, with_pip=False)
    python = env_dir / ("Scripts/python.exe" if os.name == "nt" else "bin/python")
    subprocess.run(
        [sys.executable, "-m", "pip", "--python", str(python), "install", "--no-deps", "-q", str(wheel)], check=True
    )

    # Dependencies (torch, warp, …) come from this interpreter's site-packages through PYTHONPATH, which
    # does not run .pth files, so the editable install of the repository stays invisible: the project
    # itself can only be found in the fresh environment.
    probe = (
        "import monocloth_warp, monocloth_warp.kernels as k, monocloth_warp.training as t;"
        "import monocloth_warp.metrics, monocloth_warp.export, monocloth_warp.evaluation, monocloth_warp.prepare;"
        "print(monocloth_warp.__file__); print(k.__file__); print(t.__file__); print(k.skin_points.__name__)"
    )
    env = {**os.environ, "PYTHONPATH": sysconfig.get_paths()["purelib"]}
    # Run from the temporary folder: with -c the current directory (the repository) would come first.
    out = subprocess.run([str(python), "-c", probe], check=True, capture_output=True, text=True, env=env, cwd=tmp_path)
    lines = out.stdout.split()
    assert len(lines) == 4 and lines[3] == "skin_points"
    for path in lines[:3]:
        assert Path(path).resolve().is_relative_to(env_dir.resolve()), path
    assert lines[1].endswith(os.path.join("monocloth_warp", "kernels", "__init__.py"))
    assert lines[2].endswith(os.path.join("monocloth_warp", "training", "__init__.py"))

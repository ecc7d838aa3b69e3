"""Fixtures for the cloth tests: a coarse proxy body (see proxy_body.py) and garments built on it."""

from __future__ import annotations

import pytest
from proxy_body import proxy_body

from monocloth_warp.cloth import make_garment


@pytest.fixture(scope="session")
def body():
    return proxy_body(cell=0.035)


@pytest.fixture(scope="session")
def garments(body):
    """Every garment at a coarse spacing (a few hundred vertices each), built once."""
    return {name: make_garment(name, body, spacing=0.05) for name in ("skirt", "dress", "shorts", "trousers", "tshirt")}

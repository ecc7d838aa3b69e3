"""Fixtures shared by the avatar tests."""

from __future__ import annotations

import pytest

from monocloth_warp.avatar import template_from_body


@pytest.fixture(scope="module")
def template(anny_star):
    """The body model's base template (13,718 vertices), as the ``default`` preset uses it."""
    return template_from_body(anny_star, upsampled=False)

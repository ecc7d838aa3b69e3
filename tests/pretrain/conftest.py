"""A tiny corpus (two synthetic subjects of different bodies, 6 frames of 32², painted clothes) for the
pretraining tests, written once per session by ``monocloth synth-corpus`` with the session's Anny."""

from __future__ import annotations

import pytest
from pretrain_fixtures import write_corpus


@pytest.fixture(scope="session")
def tiny_corpus(anny_counter, tmp_path_factory):
    out = tmp_path_factory.mktemp("corpus") / "corpus"
    assert write_corpus(out) == 0
    return out

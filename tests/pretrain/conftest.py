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


@pytest.fixture(scope="session")
def tiny_prior(tiny_corpus, tmp_path_factory):
    """A prior folder pretrained for 4 steps (the cloth set fixed after 2) on :func:`tiny_corpus`."""
    from pretrain_fixtures import tiny_config

    from monocloth_warp.training.pretrain import Pretrainer, find_subjects

    out = tmp_path_factory.mktemp("prior") / "prior"
    Pretrainer(tiny_config(), find_subjects(tiny_corpus), out, log=lambda _: None).fit()
    return out

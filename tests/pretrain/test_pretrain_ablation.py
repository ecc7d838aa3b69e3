"""``examples/ablation.py --prior``: the row with the Stage-1 prior (the paper's "w/o pretraining" pair)."""

from __future__ import annotations

import json

import pytest

TINY = ["--", "--set", "optim.steps=4", "--set", "optim.decomposition_steps=2", "--set", "optim.checkpoint_every=2"]


def test_the_prior_row_fits_from_the_prior(ablation, tiny_corpus, tiny_prior, tmp_path):
    out = tmp_path / "abl"
    subject = str(tiny_corpus / "subject_0001")
    args = [
        subject,
        "--preset",
        "fast",
        "--out",
        str(out),
        "-q",
        "--variants",
        "full",
        "prior",
        "--prior",
        str(tiny_prior),
    ]
    assert ablation.main([*args, *TINY]) == 0
    assert json.loads((out / "prior" / "run.json").read_text())["prior"].startswith(str(tiny_prior.resolve()))
    assert "prior" not in json.loads((out / "full" / "run.json").read_text()) or (
        json.loads((out / "full" / "run.json").read_text())["prior"] is None
    )
    result = json.loads((out / "ablation.json").read_text())
    assert list(result["rows"]) == ["full", "prior"]
    assert "| with Stage-1 pretraining (--prior, fine-tuned) |" in (out / "ablation.md").read_text()


def test_the_prior_row_needs_a_prior(ablation, capsys):
    with pytest.raises(SystemExit):
        ablation.parse(["--variants", "prior"])
    assert "needs --prior DIR" in capsys.readouterr().err
    args, _ = ablation.parse([])
    assert "prior" not in args.variants and "full" in args.variants
    args, _ = ablation.parse(["--prior", "somewhere"])
    assert args.variants[-1] == "prior"

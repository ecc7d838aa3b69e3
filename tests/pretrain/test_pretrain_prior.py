"""Stage 2: ``monocloth fit --prior`` (frozen or fine-tuned shared networks), the prior's one-line
errors, and a fit without a prior exactly as before."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import pytest
import torch

from monocloth_warp.cli import main
from monocloth_warp.errors import UserError
from monocloth_warp.training.config import preset
from monocloth_warp.training.pretrain import PRIOR_FILE, SHARED
from monocloth_warp.training.trainer import Trainer

FIT = ["--preset", "fast", "--steps", "3", "--no-eval", "-q"]


def fit(subject, out, *extra: str) -> int:
    return main(["fit", str(subject), *FIT, "--out", str(out), *extra])


def networks(state: dict, name: str) -> dict[str, torch.Tensor]:
    return {k.removeprefix(f"{name}."): v for k, v in state.items() if k.startswith(f"{name}.")}


@pytest.mark.parametrize("freeze", [True, False], ids=["frozen", "fine-tuned"])
def test_fit_from_a_prior(tiny_corpus, tiny_prior, tmp_path, freeze):
    run = tmp_path / "run"
    assert (
        fit(tiny_corpus / "subject_0001", run, "--prior", str(tiny_prior), *(["--freeze-prior"] if freeze else [])) == 0
    )
    prior = torch.load(tiny_prior / PRIOR_FILE, weights_only=True)
    state = torch.load(run / "avatar.pt", weights_only=False)["state"]
    config = json.loads((run / "config.json").read_text())
    assert config["model"]["avatar"]["latent_dim"] == 64
    assert sorted(config["optim"]["frozen"]) == (sorted(SHARED) if freeze else [])
    assert json.loads((run / "run.json").read_text())["prior"] == str((tiny_prior / PRIOR_FILE).resolve())
    for name in SHARED:
        same = all(torch.equal(v, prior["networks"][name][k]) for k, v in networks(state, name).items())
        # Before the cloth set is fixed (step 4 of the fast preset) only CloSim and the body offsets are unused.
        assert same == (freeze or name in ("closim", "body_mlp")), name
    assert not torch.equal(state["latent"], prior["latents"].mean(0)), "the subject's code is learned"
    assert state["triplane.planes"].abs().sum() > 0, "the subject's own planes learn a residual"


def test_prior_errors_are_one_line(tiny_corpus, tiny_prior, tmp_path, capsys):
    subject = tiny_corpus / "subject_0000"
    (tmp_path / "empty").mkdir()
    garbage = tmp_path / "garbage"
    garbage.mkdir()
    (garbage / PRIOR_FILE).write_bytes(b"not a torch file")
    doctored = tmp_path / "doctored"
    doctored.mkdir()
    doc = torch.load(tiny_prior / PRIOR_FILE, weights_only=True)
    torch.save({**doc, "pose_width": doc["pose_width"] + 1}, doctored / PRIOR_FILE)
    foreign = tmp_path / "foreign"
    shutil.copytree(tiny_prior, foreign)
    torch.save({**doc, "format": "something-else"}, foreign / PRIOR_FILE)
    cases = [
        (["--prior", str(tmp_path / "missing")], "no such folder"),
        (["--prior", str(tmp_path / "empty")], f"holds no {PRIOR_FILE}"),
        (["--prior", str(garbage)], "not a readable prior"),
        (["--prior", str(foreign)], "not a prior of version 1"),
        (["--prior", str(tiny_prior), "--set", "model.avatar.closim.hidden=48"], "model.avatar.closim is"),
        (["--prior", str(doctored)], "pose features"),
        (["--freeze-prior"], "--freeze-prior: only applies with --prior"),
    ]
    for extra, expected in cases:
        assert fit(subject, tmp_path / "run", *extra) == 2, extra
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and expected in err, (extra, err)


def test_fit_without_prior_has_no_latent(tiny_subject, anny_star, tmp_path):
    trainer = Trainer(preset("fast"), tiny_subject, anny_star, {}, tmp_path, log=lambda _: None)
    assert not any(k.startswith(("latent", "latent_decoder.")) for k in trainer.avatar.state_dict())
    names = [g["name"] for g in trainer.optimizer.param_groups]
    assert names == ["offset", "color", "log_scale", "rotation", "opacity", "triplane", "classifier", "closim",
                     "body_mlp", "pose"]  # fmt: skip


@pytest.mark.skipif(not os.environ.get("MONOCLOTH_BASELINE_PYTHON"), reason="needs MONOCLOTH_BASELINE_PYTHON")
def test_fit_without_prior_matches_the_baseline(tiny_corpus, tmp_path):
    """The same short fit by this tree and by the code before pretraining existed (the Python of a
    checkout of it, ``MONOCLOTH_BASELINE_PYTHON``): the same avatar tensors, bit for bit, and the same log."""
    subject = tiny_corpus / "subject_0000"
    args = ["-m", "monocloth_warp.cli", "fit", str(subject), "--preset", "fast", "--steps", "6", "--no-eval", "-q"]
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    for python, run, environment in (
        (os.environ["MONOCLOTH_BASELINE_PYTHON"], "base", env),
        (sys.executable, "new", None),
    ):
        # Run from tmp_path: from the repository's root, -m would import the tree there.
        done = subprocess.run([python, *args, "--out", str(tmp_path / run)], env=environment, cwd=tmp_path,
                              capture_output=True, text=True, timeout=600)  # fmt: skip
        assert done.returncode == 0, done.stderr[-2000:]
    base, new = (torch.load(tmp_path / r / "avatar.pt", weights_only=False)["state"] for r in ("base", "new"))
    assert sorted(base) == sorted(new)
    for key in base:
        assert torch.equal(base[key], new[key]), key

    def rows(run):
        lines = (tmp_path / run / "log.jsonl").read_text().splitlines()
        return [{k: v for k, v in json.loads(line).items() if k != "seconds"} for line in lines]

    assert rows("base") == rows("new")


def test_a_checkpoint_from_before_the_new_fields_resumes(tiny_subject, anny_star, tmp_path):
    trainer = Trainer(preset("fast"), tiny_subject, anny_star, {}, tmp_path, log=lambda _: None)
    state = {**trainer.state(), "step": 0}
    old = json.loads(state["config"])
    del old["model"]["avatar"]["latent_dim"], old["model"]["avatar"]["latent_resolution"], old["optim"]["frozen"]
    trainer.load_state({**state, "config": json.dumps(old)})
    old["optim"]["steps"] += 1
    with pytest.raises(UserError, match="another configuration"):
        trainer.load_state({**state, "config": json.dumps(old)})

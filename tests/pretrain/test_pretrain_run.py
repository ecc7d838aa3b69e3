"""Stage 1 (training.pretrain): shared networks across subjects, checkpoints that resume exactly, and
two gloo ranks that step exactly as one process does."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys

import pytest
import torch
from pretrain_fixtures import tiny_config

from monocloth_warp.cli import main
from monocloth_warp.errors import UserError
from monocloth_warp.training.pretrain import PRIOR_FILE, SHARED, Pretrainer, find_subjects


def quiet(_):
    return None


def shared_state(pretrainer: Pretrainer) -> dict[str, torch.Tensor]:
    return {f"{n}.{k}": v.detach().clone() for n, m in pretrainer.shared.items() for k, v in m.state_dict().items()}


def test_subjects_share_the_networks_and_keep_their_own_codes(tiny_corpus, tmp_path):
    pre = Pretrainer(tiny_config(), find_subjects(tiny_corpus), tmp_path / "prior", log=quiet)
    a, b = (t.avatar for t in pre.trainers)
    assert all(getattr(a, name) is getattr(b, name) for name in SHARED)
    assert a.latent is not b.latent and a.latent.shape == (64,)
    assert not torch.equal(a.t_verts, b.t_verts), "two phenotypes: two templates"
    assert a.triplane.planes.abs().sum() == 0 and not a.triplane.planes.requires_grad
    before = shared_state(pre), a.latent.detach().clone(), b.offset.detach().clone()
    pre.train_step()  # a decomposition step: the decoder and the classifier learn, CloSim is not used yet
    after = shared_state(pre)
    for k, v in before[0].items():
        used = k.startswith(("latent_decoder.", "classifier."))
        assert torch.equal(v, after[k]) != used, k
    assert all(p.grad is None for p in pre.shared["closim"].parameters())
    assert not torch.equal(before[1], a.latent) and not torch.equal(before[2], b.offset)
    assert a.triplane.planes.abs().sum() == 0, "Stage 1's feature is the decoded code alone"


def test_shared_gradient_is_the_mean_over_subjects(tiny_corpus, tmp_path):
    """One step's shared gradient against each subject's own gradient, computed apart."""
    subjects = find_subjects(tiny_corpus)
    pre = Pretrainer(tiny_config(), subjects, tmp_path / "prior", log=quiet)
    alone = []
    for i, path in enumerate(subjects):
        one = Pretrainer(tiny_config(seed=i), [path], tmp_path / f"alone{i}", log=quiet)
        for p, q in zip(one.shared_parameters(), pre.shared_parameters(), strict=True):
            p.data.copy_(q.data)
        one.trainers[0].avatar.latent.data.copy_(pre.trainers[i].avatar.latent.data)
        one.optimizer.zero_grad()
        total, _ = one.trainers[0].step_loss()
        total.backward()
        alone.append([None if p.grad is None else p.grad.clone() for p in one.shared_parameters()])
    reduce, seen = pre._reduce_gradients, []

    def keep():
        reduce()
        seen.extend(None if p.grad is None else p.grad.clone() for p in pre.shared_parameters())

    pre._reduce_gradients = keep
    pre.train_step()
    assert any(g is None for g in seen) and any(g is not None for g in seen)
    for got, a, b in zip(seen, *alone, strict=True):
        if a is None and b is None:
            assert got is None
        else:
            zero = torch.zeros_like(got)
            expected = ((zero if a is None else a) + (zero if b is None else b)) / 2
            torch.testing.assert_close(got, expected, rtol=1e-5, atol=1e-8)


def test_resume_continues_exactly(tiny_corpus, tmp_path):
    subjects = find_subjects(tiny_corpus)
    straight = Pretrainer(tiny_config(), subjects, tmp_path / "a", log=quiet)
    straight.fit()
    crashing = Pretrainer(tiny_config(), subjects, tmp_path / "b", log=quiet)
    real_step = crashing.train_step

    def crash_at_three():
        if crashing.step == 3:
            raise KeyboardInterrupt
        return real_step()

    crashing.train_step = crash_at_three
    with pytest.raises(KeyboardInterrupt):
        crashing.fit()
    with pytest.raises(UserError, match="--resume"):
        Pretrainer(tiny_config(), subjects, tmp_path / "b", log=quiet).fit()
    resumed = Pretrainer(tiny_config(), subjects, tmp_path / "b", log=quiet)
    resumed.fit(resume=True)
    assert resumed.step == 4
    for k, v in shared_state(straight).items():
        torch.testing.assert_close(shared_state(resumed)[k], v, rtol=0, atol=0, msg=lambda m, k=k: f"{k}: {m}")
    for s, r in zip(straight.trainers, resumed.trainers, strict=True):
        for (k, a), (_, b) in zip(s.avatar.state_dict().items(), r.avatar.state_dict().items(), strict=True):
            torch.testing.assert_close(a, b, rtol=0, atol=0, msg=lambda m, k=k: f"{k}: {m}")
    assert [row["loss"] for row in resumed.history] == [row["loss"] for row in straight.history]
    prior = torch.load(tmp_path / "b" / PRIOR_FILE, weights_only=True)
    assert prior["subjects"] == ["subject_0000", "subject_0001"] and prior["latents"].shape == (2, 64)
    torch.testing.assert_close(prior["latents"][1], straight.trainers[1].avatar.latent.detach(), rtol=0, atol=0)


def test_resume_past_a_truncated_checkpoint_continues_exactly(tiny_corpus, tmp_path):
    subjects = find_subjects(tiny_corpus)
    straight = Pretrainer(tiny_config(), subjects, tmp_path, log=quiet)
    straight.fit()
    newest = tmp_path / "checkpoints" / "step_0000004.pt"
    newest.write_bytes(newest.read_bytes()[:1000])
    stale = tmp_path / "checkpoints" / ".step_0000004.pt.tmp4242"
    stale.write_bytes(b"PK")
    lines = []
    resumed = Pretrainer(tiny_config(), subjects, tmp_path, log=lines.append)
    resumed.fit(resume=True)
    assert f"removed {stale}: a temporary file left by an interrupted write" in lines
    assert any(line.startswith(f"resume: skipped {newest}: truncated (1000 bytes") for line in lines), lines
    assert f"resumed from {tmp_path / 'checkpoints' / 'step_0000002.pt'} at step 2" in lines
    for k, v in shared_state(straight).items():
        torch.testing.assert_close(shared_state(resumed)[k], v, rtol=0, atol=0, msg=lambda m, k=k: f"{k}: {m}")


def test_two_gloo_ranks_step_as_one_process(tiny_corpus, tmp_path):
    """torchrun, 2 CPU processes, one subject each, one step: the shared networks as one process's step."""
    args = ["pretrain", str(tiny_corpus), "--preset", "fast", "--steps", "1", "-q",
            "--set", "optim.decomposition_steps=0"]  # fmt: skip
    assert main([*args, "--out", str(tmp_path / "one")]) == 0
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    command = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2",
               "-m", "monocloth_warp.cli", *args, "--out", str(tmp_path / "two")]  # fmt: skip
    done = subprocess.run(command, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    one, two = (torch.load(tmp_path / d / PRIOR_FILE, weights_only=True) for d in ("one", "two"))
    start = Pretrainer(tiny_config(**{"optim.decomposition_steps": 0}), find_subjects(tiny_corpus),
                       tmp_path / "start", log=quiet)  # fmt: skip
    changed = set()
    for name in SHARED:
        initial = getattr(start.trainers[0].avatar, name).state_dict()
        for key, value in one["networks"][name].items():
            torch.testing.assert_close(two["networks"][name][key], value, rtol=1e-6, atol=1e-7)
            if not torch.equal(value, initial[key]):
                changed.add(name)
    # The cloth set is fixed at step 0: CloSim, the body offsets and the decoder learn (the classifier is done).
    assert changed == {"closim", "body_mlp", "latent_decoder"}
    torch.testing.assert_close(two["latents"], one["latents"], rtol=1e-6, atol=1e-7)


def test_a_corpus_without_subjects_is_a_one_line_error(tmp_path, capsys):
    (tmp_path / "empty" / "nothing").mkdir(parents=True)
    assert main(["pretrain", str(tmp_path / "empty"), "--out", str(tmp_path / "p")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "holds no subject folder" in err


def test_two_ranks_resume_from_rank_0s_checkpoint(tiny_corpus, tmp_path):
    """2 gloo ranks to step 4; the same run with its step-4 checkpoint and prior lost, resumed from step 2
    on 2 ranks: the same prior, bit for bit."""
    args = ["-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2", "-m", "monocloth_warp.cli",
            "pretrain", str(tiny_corpus), "--preset", "fast", "--steps", "4", "-q", "--set",
            "optim.decomposition_steps=2", "--set", "optim.checkpoint_every=2"]  # fmt: skip
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    done = subprocess.run([sys.executable, *args, "--out", str(tmp_path / "a")], env=env, capture_output=True,
                          text=True, timeout=600)  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    shutil.copytree(tmp_path / "a", tmp_path / "b")
    (tmp_path / "b" / "checkpoints" / "step_0000004.pt").unlink()
    (tmp_path / "b" / PRIOR_FILE).unlink()
    done = subprocess.run([sys.executable, *args, "--out", str(tmp_path / "b"), "--resume"], env=env,
                          capture_output=True, text=True, timeout=600)  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    a, b = (torch.load(tmp_path / d / PRIOR_FILE, weights_only=True) for d in ("a", "b"))
    for name in SHARED:
        for key, value in a["networks"][name].items():
            assert torch.equal(b["networks"][name][key], value), f"{name}.{key}"
    assert torch.equal(a["latents"], b["latents"])


def test_ranks_share_gpus_round_robin_through_gloo():
    from monocloth_warp.cli.pretrain import rank_device

    assert rank_device("cpu", 1, 2, 0) == ("cpu", "gloo")
    # one GPU per rank: NCCL
    assert [rank_device("cuda", r, 4, 4) for r in range(4)] == [(f"cuda:{r}", "nccl") for r in range(4)]
    # four ranks on one GPU, or on two: they share them, gloo all-reduces
    assert [rank_device("cuda", r, 4, 1) for r in range(4)] == [("cuda:0", "gloo")] * 4
    assert [rank_device("cuda", r, 4, 2)[0] for r in range(4)] == ["cuda:0", "cuda:1", "cuda:0", "cuda:1"]
    assert rank_device("cuda", 3, 4, 2)[1] == "gloo"
    with pytest.raises(UserError, match="no CUDA device"):
        rank_device("cuda", 0, 2, 0)

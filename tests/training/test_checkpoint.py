"""Checkpoints (training.checkpoint): atomic writes that leave nothing behind when they fail, a resume that
skips damaged checkpoints and stale temporary files, and a full disk that ends a fit resumably."""

from __future__ import annotations

import errno
import pathlib
import re

import pytest
import torch
from test_trainer import tiny_config

from monocloth_warp.cli import main
from monocloth_warp.data.files import TEMPORARY_NAME, atomic_output
from monocloth_warp.errors import UserError
from monocloth_warp.training import checkpoint
from monocloth_warp.training.checkpoint import (
    list_checkpoints,
    load_checkpoint,
    load_latest,
    remove_temporaries,
    save_atomic,
    save_checkpoint,
    write_json_atomic,
)
from monocloth_warp.training.trainer import Trainer


def disk_full(monkeypatch, after: int = 100) -> None:
    """Every file opened for writing under a temporary name fails with ENOSPC after ``after`` bytes."""
    real_open = pathlib.Path.open

    class Full:
        def __init__(self, f):
            self.f, self.written = f, 0

        def write(self, data):
            self.written += len(data)
            if self.written > after:
                raise OSError(errno.ENOSPC, "No space left on device")
            return self.f.write(data)

        def __getattr__(self, name):
            return getattr(self.f, name)

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.f.close()

    def open_(self, mode="r", *args, **kwargs):
        f = real_open(self, mode, *args, **kwargs)
        return Full(f) if "w" in mode and ".tmp" in self.name else f

    monkeypatch.setattr(pathlib.Path, "open", open_)


def leftovers(folder: pathlib.Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


# ----- atomic writes ------------------------------------------------------------------------------


def test_save_atomic_writes_and_leaves_no_temporary(tmp_path):
    save_atomic({"step": 3, "x": torch.arange(4)}, tmp_path / "a" / "step_0000003.pt")
    assert torch.equal(load_checkpoint(tmp_path / "a" / "step_0000003.pt")["x"], torch.arange(4))
    assert leftovers(tmp_path / "a") == []


def test_a_full_disk_reaches_save_atomic_as_enospc_and_leaves_the_old_file(tmp_path, monkeypatch):
    path = tmp_path / "step_0000001.pt"
    save_atomic({"step": 1}, path)
    before = path.read_bytes()
    disk_full(monkeypatch)
    with pytest.raises(OSError) as caught:  # through torch's own writer, not a stand-in for torch.save
        save_atomic({"step": 2, "x": torch.zeros(10_000)}, path)
    assert caught.value.errno == errno.ENOSPC
    assert path.read_bytes() == before and leftovers(tmp_path) == []


@pytest.mark.parametrize(
    "error",
    [OSError(errno.ENOSPC, "No space left on device"), RuntimeError("[enforce fail at inline_container.cc:672] . "
                                                                    "unexpected pos 704 vs 598")],
    ids=["enospc", "torch-writer"],
)  # fmt: skip
def test_save_atomic_removes_its_temporary_when_torch_save_fails(error, tmp_path, monkeypatch):
    def failing(obj, f):
        f.write(b"PK\x03\x04 half a checkpoint")
        raise error

    monkeypatch.setattr(torch, "save", failing)
    with pytest.raises(type(error)) as caught:
        save_atomic({"step": 1}, tmp_path / "step_0000001.pt")
    assert caught.value is error and list(tmp_path.iterdir()) == []


def test_write_json_atomic_removes_its_temporary_when_the_write_fails(tmp_path, monkeypatch):
    write_json_atomic(tmp_path / "config.json", {"a": 1})
    with pytest.raises(TypeError):
        write_json_atomic(tmp_path / "config.json", {"a": object()})
    disk_full(monkeypatch, after=3)
    with pytest.raises(OSError, match="No space left"):
        write_json_atomic(tmp_path / "config.json", {"a": 2})
    assert (tmp_path / "config.json").read_text() == '{\n  "a": 1\n}'
    assert leftovers(tmp_path) == []


def test_save_checkpoint_on_a_full_disk_keeps_the_older_checkpoints(tmp_path, monkeypatch):
    for step in (1, 2):
        save_checkpoint(tmp_path, step, {"x": torch.full((3,), float(step))})
    with monkeypatch.context() as m:
        disk_full(m)
        with pytest.raises(UserError) as caught:
            save_checkpoint(tmp_path, 3, {"x": torch.zeros(10_000)})
    message = str(caught.value)
    assert message.startswith(f"{tmp_path}: the disk is full (writing step_0000003.pt: No space left on device)")
    assert "--resume (the newest checkpoint there is step_0000002.pt)" in message and "\n" not in message
    assert [p.name for p in list_checkpoints(tmp_path)] == ["step_0000001.pt", "step_0000002.pt"]
    assert leftovers(tmp_path) == []
    save_checkpoint(tmp_path, 3, {"x": torch.zeros(3)})  # space again: the rotation goes on (keep=2)
    assert [p.name for p in list_checkpoints(tmp_path)] == ["step_0000002.pt", "step_0000003.pt"]


def test_save_checkpoint_sees_the_full_disk_behind_torchs_runtime_error(tmp_path, monkeypatch):
    def failing(obj, f):  # as torch.save fails when a write into f does: its writer's error masks it
        try:
            f.write(b"PK\x03\x04")
            raise OSError(errno.ENOSPC, "No space left on device")
        except OSError:
            raise RuntimeError("[enforce fail at inline_container.cc:672] . unexpected pos 64 vs 0") from None

    monkeypatch.setattr(torch, "save", failing)
    with pytest.raises(
        UserError, match=re.escape("the disk is full (writing step_0000001.pt: No space left on device)")
    ):
        save_checkpoint(tmp_path, 1, {})
    assert list(tmp_path.iterdir()) == []


def test_save_checkpoint_passes_other_errors_on(tmp_path, monkeypatch):
    def failing(obj, f):
        raise RuntimeError("unexpected pos 704 vs 598")

    monkeypatch.setattr(torch, "save", failing)
    with pytest.raises(RuntimeError, match="unexpected pos"):
        save_checkpoint(tmp_path, 1, {})
    assert list(tmp_path.iterdir()) == []


# ----- loading and resuming -----------------------------------------------------------------------


def damage(path: pathlib.Path, how: str) -> None:
    if how == "truncated":
        path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    elif how == "empty":
        path.write_bytes(b"")
    elif how == "foreign":
        path.write_text("not a torch file\n")
    else:  # a torch file, but not a checkpoint
        torch.save([1, 2], path)


@pytest.mark.parametrize(
    "how, reason",
    [
        ("truncated", r"truncated \(\d+ bytes, the end of the archive is missing\)"),
        ("empty", r"empty \(0 bytes\)"),
        ("foreign", r"not a readable checkpoint \(.+\)"),
        ("no-step", r"not a checkpoint \(it holds no step\)"),
    ],
)
def test_load_checkpoint_says_why_a_file_does_not_load(how, reason, tmp_path):
    path = save_checkpoint(tmp_path, 1, {"x": torch.zeros(1000)})
    damage(path, how)
    with pytest.raises(ValueError, match=f"^{re.escape(str(path))}: {reason}$"):
        load_checkpoint(path)


def test_load_latest_skips_damaged_checkpoints_and_refuses_when_none_loads(tmp_path):
    assert load_latest(tmp_path / "nowhere", print) is None
    for step in (1, 2):
        save_checkpoint(tmp_path, step, {"x": torch.zeros(1000)})
    damage(tmp_path / "step_0000002.pt", "truncated")
    lines = []
    path, state = load_latest(tmp_path, lines.append)
    assert path.name == "step_0000001.pt" and state["step"] == 1
    assert len(lines) == 1 and lines[0].startswith(f"resume: skipped {tmp_path / 'step_0000002.pt'}: truncated (")
    damage(tmp_path / "step_0000001.pt", "foreign")
    with pytest.raises(UserError) as caught:
        load_latest(tmp_path, lines.append)
    message = str(caught.value)
    assert message.startswith(f"{tmp_path}: no checkpoint there loads (step_0000002.pt: truncated (")
    assert "; step_0000001.pt: not a readable checkpoint (" in message and "\n" not in message
    assert len(lines) == 3


def test_remove_temporaries_removes_only_temporaries(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    names = [".step_0000005.pt.tmp4242", ".config.json.tmp17", ".log.0123456789ab.tmp.jsonl", ".x.0123456789ab.tmp"]
    kept = ["step_0000005.pt", "config.json", ".hidden", "notes.tmp12"]
    for name in names + kept:
        (run / name).write_bytes(b"x")
    for name in ("log.jsonl", "step_0000005.pt", "selection"):  # the names atomic_output really gives
        with atomic_output(tmp_path / name) as tmp:
            assert TEMPORARY_NAME.fullmatch(tmp.name), tmp.name
    lines = []
    remove_temporaries(run, lines.append)
    assert sorted(p.name for p in run.iterdir()) == sorted(kept)
    assert lines == [f"removed {run / n}: a temporary file left by an interrupted write" for n in sorted(names)]


# ----- a fit --------------------------------------------------------------------------------------


def test_resume_past_a_truncated_checkpoint_continues_exactly(tiny_subject, anny_star, tmp_path):
    # Bitwise: the suite runs torch on one thread (tests/conftest.py); multi-threaded reductions are not.
    straight = Trainer(tiny_config(), tiny_subject, anny_star, {}, tmp_path, log=lambda s: None)
    straight.fit()
    damage(tmp_path / "checkpoints" / "step_0000010.pt", "truncated")
    stale = [tmp_path / "checkpoints" / ".step_0000010.pt.tmp4242", tmp_path / ".config.json.tmp4242"]
    for path in stale:
        path.write_bytes(b"PK\x03\x04")
    lines = []
    resumed = Trainer(tiny_config(), tiny_subject, anny_star, {}, tmp_path, log=lines.append)
    resumed.fit(resume=True)
    assert f"removed {stale[0]}: a temporary file left by an interrupted write" in lines
    assert f"removed {stale[1]}: a temporary file left by an interrupted write" in lines
    skipped = [line for line in lines if line.startswith("resume: skipped")]
    assert len(skipped) == 1 and skipped[0].startswith(f"resume: skipped {tmp_path}/checkpoints/step_0000010.pt: trunc")
    assert f"resumed from {tmp_path}/checkpoints/step_0000005.pt at step 5" in lines
    assert resumed.step == 10
    for (k, a), (_, b) in zip(straight.avatar.state_dict().items(), resumed.avatar.state_dict().items(), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0, msg=lambda m, k=k: f"{k}: {m}")
    assert [row["total"] for row in resumed.history] == [row["total"] for row in straight.history]
    assert load_checkpoint(tmp_path / "checkpoints" / "step_0000010.pt")["step"] == 10
    assert leftovers(tmp_path) == [] and leftovers(tmp_path / "checkpoints") == []


def test_a_fresh_fit_removes_stale_temporaries_and_resume_refuses_when_no_checkpoint_loads(
    tiny_subject, anny_star, tmp_path
):
    config = tiny_config(**{"optim.steps": 5})
    stale = tmp_path / "checkpoints" / ".step_0000005.pt.tmp4242"  # a kill during the first checkpoint
    stale.parent.mkdir()
    stale.write_bytes(b"PK")
    lines = []
    Trainer(config, tiny_subject, anny_star, {}, tmp_path, log=lines.append).fit()
    assert f"removed {stale}: a temporary file left by an interrupted write" in lines
    assert leftovers(tmp_path / "checkpoints") == []
    damage(tmp_path / "checkpoints" / "step_0000005.pt", "empty")
    again = Trainer(config, tiny_subject, anny_star, {}, tmp_path, log=lambda s: None)
    with pytest.raises(UserError, match=f"^{re.escape(str(tmp_path / 'checkpoints'))}: no checkpoint there loads"):
        again.fit(resume=True)


def test_a_full_disk_ends_the_fit_resumably(tiny_subject, anny_star, tmp_path, monkeypatch):
    straight = Trainer(tiny_config(), tiny_subject, anny_star, {}, tmp_path / "a", log=lambda s: None)
    straight.fit()
    real_save = checkpoint.save_atomic

    def full_at_step_10(obj, path):
        if obj.get("step") == 10:
            disk_full(monkeypatch)
        real_save(obj, path)

    run = tmp_path / "b"
    monkeypatch.setattr(checkpoint, "save_atomic", full_at_step_10)
    with pytest.raises(UserError, match=f"^{re.escape(str(run / 'checkpoints'))}: the disk is full"):
        Trainer(tiny_config(), tiny_subject, anny_star, {}, run, log=lambda s: None).fit()
    monkeypatch.undo()
    assert [p.name for p in list_checkpoints(run / "checkpoints")] == ["step_0000005.pt"]
    assert leftovers(run / "checkpoints") == []
    resumed = Trainer(tiny_config(), tiny_subject, anny_star, {}, run, log=lambda s: None)
    resumed.fit(resume=True)
    for (k, a), (_, b) in zip(straight.avatar.state_dict().items(), resumed.avatar.state_dict().items(), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0, msg=lambda m, k=k: f"{k}: {m}")


def test_fit_command_on_a_full_disk_exits_2_with_one_line(tiny_subject, tmp_path, monkeypatch, capsys):
    out = tmp_path / "run"
    args = ["fit", str(tiny_subject.root), "--preset", "fast", "--out", str(out), "-q", "--no-eval"]
    args += ["--set", "optim.steps=4", "--set", "optim.decomposition_steps=2", "--set", "optim.checkpoint_every=2"]
    real_save = checkpoint.save_atomic

    def full_at_step_4(obj, path):
        if obj.get("step") == 4:
            disk_full(monkeypatch)
        real_save(obj, path)

    monkeypatch.setattr(checkpoint, "save_atomic", full_at_step_4)
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"monocloth fit: error: {out / 'checkpoints'}: the disk is full"), err
    monkeypatch.undo()
    assert [p.name for p in list_checkpoints(out / "checkpoints")] == ["step_0000002.pt"]
    assert main([*args, "--resume"]) == 0
    assert [p.name for p in list_checkpoints(out / "checkpoints")] == ["step_0000002.pt", "step_0000004.pt"]

"""Model selection on held-back training frames: options, placement, the best state kept, early
stopping, exact resumes (also with a garment mesh) and the same rendering as evaluation."""

from __future__ import annotations

import dataclasses
import json

import pytest
import torch
from test_trainer import GARMENT, crash_and_resume, tiny_config

from monocloth_warp.errors import UserError
from monocloth_warp.evaluation.protocol import EvalConfig, evaluate
from monocloth_warp.training.checkpoint import list_checkpoints
from monocloth_warp.training.config import OptimConfig, with_overrides
from monocloth_warp.training.trainer import Trainer
from monocloth_warp.training.validation import SELECTION_FILE, Selection, hold_back

# The tiny subject's training split is frames 0–7: two held back are frames 2 and 5.
VALIDATION = {"optim.validation_frames": 2, "optim.validate_every": 2}


def quiet(config, subject, body, run_dir, lines=None) -> Trainer:
    return Trainer(config, subject, body, {}, run_dir, log=(lambda s: None) if lines is None else lines.append)


def scripted(trainer: Trainer, values: list[float]) -> list[dict]:
    """Make ``trainer.validate`` return ``values`` in turn; returns the avatar states it saw (copies)."""
    seen, queue = [], list(values)

    def validate():
        seen.append({k: v.clone() for k, v in trainer.avatar.state_dict().items()})
        return queue.pop(0)

    trainer.validate = validate
    return seen


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("validation_frames", -1, "optim.validation_frames: expected an integer ≥ 0, got -1"),
        ("validation_frames", 1.5, "optim.validation_frames: expected an integer ≥ 0, got 1.5"),
        ("validate_every", 0, "optim.validate_every: expected an integer ≥ 1, got 0"),
        ("early_stopping_patience", -2, "optim.early_stopping_patience: expected an integer ≥ 0, got -2"),
        ("early_stopping_patience", True, "optim.early_stopping_patience: expected an integer ≥ 0, got True"),
    ],
)
def test_options_are_validated(field, value, message):
    with pytest.raises(ValueError, match=message):
        OptimConfig(**{field: value})


def test_held_back_frames_are_spread_inside_the_split_and_deterministic():
    assert hold_back(torch.arange(100), 4).tolist() == [20, 40, 60, 80]
    assert hold_back(torch.arange(100), 0).tolist() == []
    assert hold_back(torch.zeros(0, dtype=torch.int64), 0).tolist() == []  # off needs no training frames
    # The split's time order, whatever order it is given in, and its own frame numbers.
    train = torch.tensor([30, 10, 0, 20, 40, 50, 60])
    assert hold_back(train, 2).tolist() == [20, 40]
    assert torch.equal(hold_back(train, 3), hold_back(train, 3))
    for size in range(1, 40):
        split = torch.arange(size) * 3 + 7
        for count in range((size - 1) // 2 + 1):
            held = hold_back(split, count)
            assert held.unique().numel() == count, (size, count)
            assert split[0] not in held and split[-1] not in held, (size, count)
            gaps = torch.diff(torch.cat([split[:1] - 3, held, split[-1:] + 3])) // 3
            assert int(gaps.max() - gaps.min()) <= 1, (size, count, held)  # evenly spread


def test_too_many_held_back_frames_is_a_user_error(tiny_subject, anny_star, tmp_path):
    with pytest.raises(UserError, match=r"optim.validation_frames: expected at most 3 .* 8 training frames.*got 4"):
        quiet(tiny_config(**{"optim.validation_frames": 4}), tiny_subject, anny_star, tmp_path)
    with pytest.raises(UserError, match="expected at most 0 for a subject with 2 training frames"):
        hold_back(torch.tensor([0, 1]), 1)


def test_held_back_frames_never_train(tiny_subject, anny_star, tmp_path):
    trainer = quiet(tiny_config(**VALIDATION, **{"loss.flow": 1.0}), tiny_subject, anny_star, tmp_path)
    assert trainer.selection.frames.tolist() == [2, 5]
    assert trainer.data.train.tolist() == [0, 1, 3, 4, 6, 7]
    assert sorted(trainer.flow) == [0, 3, 6]  # flow between consecutive training frames only
    supervised = set()
    for _ in range(300):
        supervised.add(trainer.sample_window()[1])
    assert supervised == {0, 1, 3, 4, 6, 7}
    # In windows held-back frames enter with their stored poses: their corrections take no gradient.
    pose, transl = trainer.frame_poses([1, 2, 3])
    (pose.sum() + transl.sum()).backward()
    rows = trainer.corrections.rotations.grad.abs().sum((1, 2))
    assert rows[2] == 0 and rows[1] > 0 and rows[3] > 0
    trainer.fit()
    corrections = trainer.corrections
    assert corrections.rotations[[2, 5]].abs().max() == 0 and corrections.translations[[2, 5]].abs().max() == 0
    assert corrections.rotations[trainer.data.train].abs().max() > 0


def test_validation_renders_as_evaluation_does(tiny_subject, anny_star, tmp_path):
    trainer = quiet(tiny_config(**VALIDATION), tiny_subject, anny_star, tmp_path / "run")
    trainer.fit()
    # The held-back frames as the held-out split of a subject whose training split is what the fit trained on.
    splits = {"train": trainer.data.train, "test": trainer.selection.frames}
    held_out = dataclasses.replace(tiny_subject, splits=splits)
    config = EvalConfig(cloth_samples=10, sheet_frames=0, sheet_novel_views=0)
    metrics = evaluate(
        trainer.avatar, anny_star, held_out, tmp_path / "eval", config, window=trainer.window,
        corrections=trainer.corrections, log=lambda s: None,
    )  # fmt: skip
    assert trainer.validate() == pytest.approx(metrics["heldout"]["psnr_masked"], abs=1e-9)


def test_the_best_state_is_kept_and_recorded(tiny_subject, anny_star, tmp_path):
    run = tmp_path / "run"
    lines = []
    trainer = quiet(tiny_config(**VALIDATION), tiny_subject, anny_star, run, lines)
    seen = scripted(trainer, [10.0, 12.0, 11.0])  # validations at steps 6, 8 and 10 (cloth fixed at 4)
    trainer.fit()
    assert [row["step"] for row in trainer.selection.history] == [6, 8, 10]
    for key, value in trainer.avatar.state_dict().items():
        torch.testing.assert_close(value, seen[1][key], rtol=0, atol=0, msg=lambda m, k=key: f"{k}: {m}")
    assert not torch.equal(trainer.avatar.color, seen[2]["color"]), "the last state must differ from the best"
    assert "model selection: kept the state of step 8 (validation PSNR on the person 12.00 dB" in "\n".join(lines)
    rows = [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]
    assert [(row["step"], row["val_psnr"]) for row in rows if "val_psnr" in row] == [(6, 10.0), (8, 12.0), (10, 11.0)]
    summary = json.loads((run / SELECTION_FILE).read_text())
    assert summary["kept_step"] == 8 and summary["frames"] == [2, 5] and summary["stopped_early_at"] is None
    assert summary["frame_names"] == [tiny_subject.frames.names[2], tiny_subject.frames.names[5]]


def test_real_validations_keep_their_best(tiny_subject, anny_star, tmp_path):
    trainer = quiet(tiny_config(**VALIDATION), tiny_subject, anny_star, tmp_path)
    trainer.fit()
    best = trainer.selection.best
    assert best["val_psnr"] == max(row["val_psnr"] for row in trainer.selection.history)
    assert trainer.validate() == best["val_psnr"]  # the restored state renders its score again


def test_early_stopping_stops_and_resuming_is_a_no_op(tiny_subject, anny_star, tmp_path):
    config = tiny_config(**VALIDATION, **{"optim.early_stopping_patience": 1})
    lines = []
    trainer = quiet(config, tiny_subject, anny_star, tmp_path, lines)
    scripted(trainer, [12.0, 11.0, 10.0])
    trainer.fit()
    assert trainer.step == 8 and trainer.selection.stopped == 8
    assert "stopped early at step 8: validation PSNR on the person best at step 6 (12.00 dB)" in lines
    assert [p.name for p in list_checkpoints(tmp_path / "checkpoints")] == ["step_0000005.pt", "step_0000008.pt"]
    assert trainer.history[-1]["step"] == 8

    again = quiet(config, tiny_subject, anny_star, tmp_path)
    scripted(again, [])  # a validation now would pop from an empty list
    again.fit(resume=True)
    assert again.step == 8 and again.history == trainer.history
    assert [p.name for p in list_checkpoints(tmp_path / "checkpoints")] == ["step_0000005.pt", "step_0000008.pt"]
    for key, value in trainer.avatar.state_dict().items():
        torch.testing.assert_close(again.avatar.state_dict()[key], value, rtol=0, atol=0)


def test_no_gain_is_counted_by_patience():
    avatar, corrections = torch.nn.Linear(1, 1), torch.nn.Linear(1, 1)
    selection = Selection(torch.tensor([3]), patience=2)
    for step, value in [(1, None), (2, 5.0), (3, 5.0), (4, 6.0), (5, 4.0)]:
        selection.record(step, value, avatar, corrections)
    assert selection.best["step"] == 4 and selection.since_best == 1 and selection.stopped is None
    selection.record(6, 6.0, avatar, corrections)  # a tie is no gain
    assert selection.stopped == 6


@pytest.mark.parametrize("extra", [{}, GARMENT], ids=["template", "garment"])
def test_resume_with_validation_continues_exactly(extra, tiny_subject, anny_star, tmp_path):
    config = tiny_config(**VALIDATION, **extra)
    straight = quiet(config, tiny_subject, anny_star, tmp_path / "a")
    straight.fit()
    assert straight.avatar.has_garment == bool(extra)
    resumed = crash_and_resume(config, tiny_subject, anny_star, tmp_path / "b")
    assert resumed.selection.history == straight.selection.history and len(straight.selection.history) == 3
    assert resumed.selection.best["step"] == straight.selection.best["step"]
    for key, value in straight.avatar.state_dict().items():
        torch.testing.assert_close(resumed.avatar.state_dict()[key], value, rtol=0, atol=0, msg=lambda m, k=key: k)
    assert resumed.history == [
        {**row, "seconds": b["seconds"]} for row, b in zip(straight.history, resumed.history, strict=True)
    ]


def test_off_by_default_and_without_effect(tiny_subject, anny_star, tmp_path):
    trainer = quiet(tiny_config(), tiny_subject, anny_star, tmp_path)
    trainer.fit()
    assert not trainer.selection.enabled and trainer.selection.history == []
    assert all("val_psnr" not in row for row in trainer.history)
    assert not (tmp_path / SELECTION_FILE).exists()


def test_run_fit_records_the_kept_step(tiny_subject, tmp_path):
    from monocloth_warp.training.run import run_fit

    config = with_overrides(tiny_config(**VALIDATION), {"optim.checkpoint_every": 100})
    evaluation = EvalConfig(cloth_samples=10, sheet_frames=1, sheet_novel_views=0)
    result = run_fit(tiny_subject.root, config, tmp_path, evaluation=evaluation, log=lambda s: None, progress=False)
    selection = result.metrics["selection"]
    assert selection["kept_step"] == result.trainer.selection.best["step"] and selection["frames"] == [2, 5]
    assert json.loads((tmp_path / "metrics.json").read_text())["selection"] == selection

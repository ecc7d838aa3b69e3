"""``monocloth fit … --viewer``: the trainer's hook hands snapshots to a viewer thread that shows them."""

from __future__ import annotations

import pytest
import torch

pytest.importorskip("viser", reason="the viewer extra (viser) is not installed: pip install -e '.[viewer]'")

from monocloth_warp.cli import main
from monocloth_warp.training.config import preset, with_overrides
from monocloth_warp.training.trainer import Trainer
from monocloth_warp.viewer.live import LiveFit, cloned


def test_snapshots_are_copies():
    data = {"state": {"w": torch.zeros(3)}, "cloth": [torch.ones(2)], "name": "x"}
    copy = cloned(data)
    data["state"]["w"] += 1
    assert torch.equal(copy["state"]["w"], torch.zeros(3)) and copy["name"] == "x"


def test_a_fit_feeds_the_viewer_every_n_steps(tiny_subject, anny_star, tmp_path):
    overrides = {"optim.steps": 4, "optim.decomposition_steps": 2, "optim.checkpoint_every": 100}
    config = with_overrides(preset("fast"), overrides)
    trainer = Trainer(config, tiny_subject, anny_star, {}, tmp_path / "run", log=lambda s: None)
    live = LiveFit(every=2, port=0, log=lambda s: None)
    steps = []
    try:

        def hook(t):
            steps.append(t.step)
            live(t)

        trainer.fit(progress=False, on_step=hook)
        assert steps == [1, 2, 3, 4]
        assert live.wait_shown(4, timeout=300), live.errors
        viewer = live.viewer
        assert viewer is not None and live.errors == [] and viewer.errors == []
        assert viewer.sequence.num_frames == len(tiny_subject)
        assert viewer.cache.wait(0, timeout=120) is not None
        # The last snapshot is the fitted avatar: its cloth set (fixed at step 2) reached the viewer.
        assert torch.equal(viewer.avatar.cloth, trainer.avatar.cloth)
        assert "step **4**" in live.gui_step.content
    finally:
        live.close()


def test_viewer_option_errors(capsys, tmp_path):
    assert main(["fit", "--viewer", "0", "--out", str(tmp_path / "run")]) == 2
    assert "--viewer: expected an update every N ≥ 1 steps, got 0" in capsys.readouterr().err


def test_fit_with_the_viewer_option(tiny_subject, tmp_path, capsys):
    run = tmp_path / "run"
    argv = ["fit", str(tiny_subject.root), "--preset", "fast", "--steps", "2", "--viewer", "1", "--viewer-port", "0"]
    assert main([*argv, "--no-eval", "--out", str(run), "-q"]) == 0
    assert (run / "avatar.pt").is_file()
    assert capsys.readouterr().out.strip() == str(run / "avatar.pt")  # stdin is no terminal: it does not wait

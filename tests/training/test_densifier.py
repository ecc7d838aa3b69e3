"""Densification during a fit: statistics from the real gradients, the cap, pruning, resume, config."""

from __future__ import annotations

import pytest
import torch
from test_trainer import crash_and_resume, tiny_config

from monocloth_warp.avatar.io import load_avatar
from monocloth_warp.errors import UserError
from monocloth_warp.kernels import edges_from_faces
from monocloth_warp.training.config import DensifyConfig, OptimConfig, with_overrides
from monocloth_warp.training.trainer import Trainer

ON = {
    "optim.densify.every": 3,
    "optim.densify.start": 3,
    "optim.densify.grad_threshold": 1e-9,  # every drawn Gaussian qualifies: the cap decides
    "optim.densify.max_added": 0.05,
}


def quiet(config, subject, body, run_dir) -> Trainer:
    return Trainer(config, subject, body, {}, run_dir, log=lambda s: None)


def test_statistics_are_the_screen_space_gradient(tiny_subject, anny_star, tmp_path):
    trainer = quiet(tiny_config(**ON), tiny_subject, anny_star, tmp_path)
    seen = []
    watch = trainer.densifier.watch

    def keep(meta, *args):
        meta["means2d"].retain_grad()
        seen.append(meta)
        watch(meta, *args)

    trainer.densifier.watch = keep
    for _ in range(2):
        total, _ = trainer.losses()
        trainer.optimizer.zero_grad(set_to_none=True)
        total.backward()
    half = torch.tensor([trainer.data.width / 2, trainer.data.height / 2])
    visible = [(m["radii"][0] > 0).all(-1) for m in seen]
    norms = [(m["means2d"].grad[0] * half).norm(dim=-1) * v for m, v in zip(seen, visible, strict=True)]
    d = trainer.densifier
    torch.testing.assert_close(d.grad, norms[0] + norms[1])
    torch.testing.assert_close(d.seen, visible[0].float() + visible[1].float())
    assert bool((d.mean_gradient()[d.seen > 0] > 0).any()) and bool((d.grad[d.seen == 0] == 0).all())


def test_fit_grows_to_the_cap_with_a_valid_mesh_and_saves(tiny_subject, anny_star, tmp_path):
    trainer = quiet(tiny_config(**ON), tiny_subject, anny_star, tmp_path)
    initial = trainer.avatar.num_gaussians
    trainer.fit()
    av = trainer.avatar
    assert av.num_gaussians == initial + int(0.05 * initial)
    assert torch.equal(av.t_edges.sort(1).values.unique(dim=0), edges_from_faces(av.t_faces))
    assert av.t_edges.shape[0] == edges_from_faces(av.t_faces).shape[0]
    assert trainer.densifier.parents.shape == (av.num_gaussians, 2)
    assert all(p.shape == trainer.optimizer.state[p]["exp_avg"].shape for p in (av.offset, av.color))
    # Rows made before the decomposition (step 3 < 4) were classified with the rest: the cloth graph has them.
    made = torch.nonzero(trainer.densifier.parents[:, 0] >= 0)[:, 0]
    assert bool(av.cloth[made].any())
    assert torch.equal(av.cloth_index, torch.nonzero(av.cloth)[:, 0])
    trainer.save_avatar(tmp_path / "avatar.pt")
    loaded, _ = load_avatar(tmp_path / "avatar.pt")
    assert loaded.num_gaussians == av.num_gaussians and torch.equal(loaded.t_faces, av.t_faces)


def test_resume_with_densification_continues_exactly(tiny_subject, anny_star, tmp_path):
    config = tiny_config(**ON)  # events at steps 3, 6 and 9; the crash loses steps 6 and 7
    straight = quiet(config, tiny_subject, anny_star, tmp_path / "a")
    straight.fit()
    resumed = crash_and_resume(config, tiny_subject, anny_star, tmp_path / "b")
    assert resumed.avatar.num_gaussians == straight.avatar.num_gaussians
    for (k, a), (_, b) in zip(straight.avatar.state_dict().items(), resumed.avatar.state_dict().items(), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0, msg=lambda m, k=k: f"{k}: {m}")
    for name in ("parents", "grad", "seen"):
        assert torch.equal(getattr(straight.densifier, name), getattr(resumed.densifier, name)), name
    assert [row["total"] for row in resumed.history] == [row["total"] for row in straight.history]


def test_pruning_merges_faded_split_gaussians_back(tiny_subject, anny_star, tmp_path):
    config = tiny_config(**{**ON, "optim.steps": 3, "optim.densify.prune_opacity": 0.01})
    trainer = quiet(config, tiny_subject, anny_star, tmp_path)
    initial = trainer.avatar.num_gaussians
    trainer.fit()
    av, d = trainer.avatar, trainer.densifier
    grown = av.num_gaussians
    made = torch.nonzero(d.parents[:, 0] >= 0)[:, 0]
    assert made.numel() == grown - initial
    faded = made[:20]
    with torch.no_grad():
        av.opacity[faded] = -10.0
        av.opacity[:10] = -10.0  # template vertices are never pruned
    kept_colour = av.color.detach()[made[20:]].clone()
    d.grad.zero_()  # nothing to split: the event only prunes
    trainer.step = 6
    d.densify(trainer)
    assert av.num_gaussians == grown - 20
    assert torch.equal(av.t_edges.sort(1).values.unique(dim=0), edges_from_faces(av.t_faces))
    assert bool((av.opacities()[:10] < 0.01).all())
    torch.testing.assert_close(av.color.detach()[initial:], kept_colour)
    assert d.parents.shape == (av.num_gaussians, 2) and int(d.parents.max()) < av.num_gaussians
    assert trainer.optimizer.state[av.color]["exp_avg"].shape == av.color.shape
    total, _ = trainer.losses()  # the pruned avatar still trains
    total.backward()
    trainer.optimizer.step()


@pytest.mark.parametrize(
    ("field", "value"),
    [("every", -1), ("start", 1.5), ("grad_threshold", 0.0), ("max_added", -0.1), ("prune_opacity", 1.0)],
)
def test_bad_densify_values_name_the_field(field, value):
    with pytest.raises(ValueError, match=rf"optim\.densify\.{field}"):
        DensifyConfig(**{field: value})
    with pytest.raises(ValueError, match=r"optim\.densify\.stop"):
        DensifyConfig(start=10, stop=5)
    with pytest.raises(ValueError, match=rf"optim\.densify\.{field}"):
        with_overrides(tiny_config(), {f"optim.densify.{field}": value})
    assert not OptimConfig().densify.enabled


def test_densification_with_a_garment_layer_is_refused(tiny_subject, anny_star, tmp_path):
    with pytest.raises(UserError, match=r"model\.garment\.layer=template"):
        quiet(tiny_config(**ON, **{"model.garment.layer": "garment"}), tiny_subject, anny_star, tmp_path)


def test_model_selection_restores_a_best_state_from_before_a_densification(tiny_subject, anny_star, tmp_path):
    from test_validation import scripted

    # One densification event, at step 9; validations at 6, 8 and 10 (the cloth set is fixed at 4).
    config = tiny_config(**{**ON, "optim.densify.start": 8, "optim.validation_frames": 2, "optim.validate_every": 2})
    trainer = quiet(config, tiny_subject, anny_star, tmp_path)
    scripted(trainer, [12.0, 11.0, 10.0])  # the best is step 6's state
    kept = {}
    record = trainer.selection.record

    def remember(step, value, avatar, corrections):
        if step == 6:
            kept["rows"] = avatar.num_gaussians
            kept["color"] = avatar.color.detach().clone()
        return record(step, value, avatar, corrections)

    trainer.selection.record = remember
    trainer.fit()
    assert trainer.densifier.parents.shape[0] > kept["rows"], "a later event grew the avatar"
    av = trainer.avatar
    assert av.num_gaussians == kept["rows"] and torch.equal(av.color.detach(), kept["color"])
    assert torch.equal(av.t_edges.sort(1).values.unique(dim=0), edges_from_faces(av.t_faces))
    assert torch.equal(av.cloth_index, torch.nonzero(av.cloth)[:, 0])
    trainer.save_avatar(tmp_path / "avatar.pt")
    loaded, _ = load_avatar(tmp_path / "avatar.pt")
    assert loaded.num_gaussians == kept["rows"]

"""The fitting loop on a tiny subject: it runs, improves, checkpoints, resumes exactly, saves an avatar."""

from __future__ import annotations

import copy
import dataclasses
import json
import math

import pytest
import torch

from monocloth_warp.avatar import render
from monocloth_warp.avatar.cloth_skinning import leg_bones
from monocloth_warp.avatar.drive import drive_frame, window_indices
from monocloth_warp.avatar.io import load_avatar
from monocloth_warp.errors import UserError
from monocloth_warp.kernels import body_collision_energy, body_signed_distance
from monocloth_warp.training.config import from_json, preset, to_json, with_overrides
from monocloth_warp.training.trainer import Trainer


def tiny_config(**overrides):
    config = with_overrides(
        preset("fast"),
        {"optim.steps": 10, "optim.decomposition_steps": 4, "optim.checkpoint_every": 5, "optim.log_every": 1},
    )
    return with_overrides(config, overrides)


def crash_and_resume(config, subject, body, run_dir) -> Trainer:
    """Fit into ``run_dir``, crash at step 7 (the step-5 checkpoint is on disk, two more steps are
    lost), then resume there to the end; returns the resumed trainer."""
    crashing = Trainer(config, subject, body, {}, run_dir, log=lambda s: None)
    real_losses = crashing.losses

    def crash_after_checkpoint():
        if crashing.step == 7:
            raise KeyboardInterrupt
        return real_losses()

    crashing.losses = crash_after_checkpoint
    with pytest.raises(KeyboardInterrupt):
        crashing.fit()
    resumed = Trainer(config, subject, body, {}, run_dir, log=lambda s: None)
    resumed.fit(resume=True)
    return resumed


def test_fit_runs_and_checkpoints(tiny_subject, anny_star, tmp_path):
    trainer = Trainer(tiny_config(), tiny_subject, anny_star, {}, tmp_path / "run", log=lambda s: None)
    trainer.fit()
    assert trainer.step == 10 and len(trainer.history) == 10
    assert all(math.isfinite(v) for row in trainer.history for v in row.values())
    assert trainer.avatar.cloth.any(), "the decomposition stage must have produced a cloth set"
    assert "cloth" in trainer.history[-1] and "classifier" in trainer.history[0]
    assert sorted(p.name for p in (tmp_path / "run" / "checkpoints").iterdir()) == [
        "step_0000005.pt",
        "step_0000010.pt",
    ]
    assert from_json((tmp_path / "run" / "config.json").read_text()) == trainer.config
    trainer.save_avatar(tmp_path / "avatar.pt")
    avatar, info = load_avatar(tmp_path / "avatar.pt")
    assert torch.equal(avatar.cloth, trainer.avatar.cloth)
    assert info["subject"]["fps"] == tiny_subject.fps


def test_resume_continues_exactly(tiny_subject, anny_star, tmp_path):
    # Bitwise: the suite runs torch on one thread (tests/conftest.py); multi-threaded reductions are not.
    straight = Trainer(tiny_config(), tiny_subject, anny_star, {}, tmp_path / "a", log=lambda s: None)
    straight.fit()

    resumed = crash_and_resume(tiny_config(), tiny_subject, anny_star, tmp_path / "b")
    assert resumed.step == 10
    for (k, a), (_, b) in zip(straight.avatar.state_dict().items(), resumed.avatar.state_dict().items(), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0, msg=lambda m, k=k: f"{k}: {m}")
    assert [row["total"] for row in resumed.history] == [row["total"] for row in straight.history]
    # The crashed run had logged steps 6 and 7 after its checkpoint; the resumed log holds each step once.
    logged = [json.loads(line) for line in (tmp_path / "b" / "log.jsonl").read_text().splitlines()]
    assert [row["step"] for row in logged] == list(range(1, 11))
    assert [row["total"] for row in logged] == [row["total"] for row in straight.history]


def test_a_checkpoint_of_the_planes_layout_resumes_with_its_triplane_moments(tiny_subject, anny_star, tmp_path):
    # Checkpoints written while the triplane's learned tensor was planes [3, C, R, R] (no "triplane_moments"
    # entry) hold its Adam moments in that order; they resume as the texels' [3, R, R, C].
    trainer = Trainer(tiny_config(), tiny_subject, anny_star, {}, tmp_path / "a", log=lambda s: None)
    trainer.fit()
    state = trainer.state()
    texels = trainer.avatar.triplane.texels
    want = {k: v.clone() for k, v in trainer.optimizer.state[texels].items() if v.dim() == 4}
    assert want and all(v.abs().sum() > 0 for v in want.values())
    old = {"step": trainer.step, **state, "optimizer": copy.deepcopy(state["optimizer"])}
    del old["triplane_moments"]
    index = next(
        i for i, p in enumerate(p for group in trainer.optimizer.param_groups for p in group["params"]) if p is texels
    )
    for key in want:
        old["optimizer"]["state"][index][key] = want[key].permute(0, 3, 1, 2).contiguous()
    resumed = Trainer(tiny_config(), tiny_subject, anny_star, {}, tmp_path / "b", log=lambda s: None)
    resumed.load_state(old)
    moments = resumed.optimizer.state[resumed.avatar.triplane.texels]
    for key, value in want.items():
        torch.testing.assert_close(moments[key], value, rtol=0, atol=0)
        assert moments[key].is_contiguous()


def test_knotted_pose_corrections_train_and_resume(tiny_subject, anny_star, tmp_path):
    config = tiny_config(**{"optim.pose_knots": 3})
    straight = Trainer(config, tiny_subject, anny_star, {}, tmp_path / "a", log=lambda s: None)
    straight.fit()
    knots = straight.corrections.rotations
    assert knots.shape[0] == -(-(len(tiny_subject) - 1) // 3) + 1 and knots.abs().max() > 0
    resumed = crash_and_resume(config, tiny_subject, anny_star, tmp_path / "b")
    torch.testing.assert_close(resumed.corrections.rotations, knots, rtol=0, atol=0)
    with pytest.raises(ValueError, match=r"optim\.pose_knots"):
        tiny_config(**{"optim.pose_knots": 0})


def test_fresh_run_refuses_a_directory_with_checkpoints(tiny_subject, anny_star, tmp_path):
    Trainer(tiny_config(**{"optim.steps": 5}), tiny_subject, anny_star, {}, tmp_path, log=lambda s: None).fit()
    before = (tmp_path / "checkpoints" / "step_0000005.pt").read_bytes()
    again = Trainer(tiny_config(**{"optim.steps": 5}), tiny_subject, anny_star, {}, tmp_path, log=lambda s: None)
    with pytest.raises(UserError, match="checkpoints of an earlier run; continue it with --resume"):
        again.fit()
    assert (tmp_path / "checkpoints" / "step_0000005.pt").read_bytes() == before


def test_resume_refuses_another_config(tiny_subject, anny_star, tmp_path):
    Trainer(tiny_config(**{"optim.steps": 5}), tiny_subject, anny_star, {}, tmp_path, log=lambda s: None).fit()
    other = Trainer(tiny_config(**{"loss.l1": 0.5}), tiny_subject, anny_star, {}, tmp_path, log=lambda s: None)
    with pytest.raises(UserError, match="another configuration"):
        other.fit(resume=True)


def test_training_improves_the_fit(tiny_subject, anny_star, tmp_path):
    config = tiny_config(**{"optim.steps": 60, "optim.decomposition_steps": 20})
    trainer = Trainer(config, tiny_subject, anny_star, {}, tmp_path, log=lambda s: None)
    trainer.fit()
    first = sum(row["l1"] for row in trainer.history[:5]) / 5
    last = sum(row["l1"] for row in trainer.history[-5:]) / 5
    assert last < 0.8 * first


@pytest.mark.parametrize("flag", ["no_closim", "no_temporal", "no_geometry", "no_physics", "no_pose_refinement"])
def test_ablations_run(flag, tiny_subject, anny_star, tmp_path):
    config = tiny_config(**{f"ablation.{flag}": True, "optim.steps": 6, "optim.decomposition_steps": 3})
    trainer = Trainer(config, tiny_subject, anny_star, {}, tmp_path, log=lambda s: None)
    trainer.fit()
    last = trainer.history[-1]
    assert math.isfinite(last["total"])
    if flag == "no_geometry":
        assert "normal" not in last and "silhouette" not in last
    if flag == "no_physics":
        assert "collision" not in last and "stretch" not in last
    if flag == "no_closim":
        assert "temporal" not in last


def test_config_json_and_overrides():
    config = preset("default")
    assert from_json(to_json(config)) == config
    changed = with_overrides(config, {"optim.steps": 7, "model.avatar.closim.hidden": 64})
    assert changed.optim.steps == 7 and changed.model.avatar.closim.hidden == 64
    with pytest.raises(ValueError, match="no field 'nope'"):
        with_overrides(config, {"optim.nope": 1})
    with pytest.raises(ValueError, match=r"unknown fields \['bogus'\]"):
        from_json(json.dumps({"bogus": 1}))
    with pytest.raises(ValueError, match="preset: expected"):
        preset("huge")
    # One entry of a mapping field, the others kept; its value type and its key are checked.
    scaled = with_overrides(config, {"optim.lr_scale.pose": 5.0})
    assert scaled.optim.lr_scale == {**config.optim.lr_scale, "pose": 5.0}
    with pytest.raises(ValueError, match="expected a number"):
        with_overrides(config, {"optim.lr_scale.pose": "fast"})
    with pytest.raises(ValueError, match=r"unknown groups \['posture'\]"):
        with_overrides(config, {"optim.lr_scale.posture": 5.0})


def test_the_bare_config_is_the_default_preset_and_a_file_fills_gaps_with_class_defaults():
    from monocloth_warp.training.config import DataConfig, FitConfig, LossConfig, ModelConfig, OptimConfig

    assert FitConfig() == preset("default")
    assert FitConfig().optim.steps == 400 and FitConfig().loss.stretch == 0.0
    assert FitConfig().model.upsampled == "auto" and ModelConfig().upsampled is True  # the paper's: upsampled
    for name in ("fast", "default", "paper"):
        assert from_json(to_json(preset(name))) == preset(name)
    # What a config file leaves out is what it meant when it was written: the classes' defaults (a
    # lever added since is off), for a missing field and for a missing section alike.
    doc = json.loads(to_json(preset("default")))
    del doc["loss"]["offset"], doc["data"]
    read = from_json(json.dumps(doc))
    assert read.loss.offset == LossConfig().offset != preset("default").loss.offset
    assert read.data == DataConfig() != preset("default").data
    assert read.optim == preset("default").optim != OptimConfig()


@pytest.mark.parametrize("shading", ["none", "lambert"])
def test_steady_steps_rebuild_no_index_plans(shading, tiny_subject, anny_star, tmp_path, monkeypatch):
    """Index plans (sort orders, CSR offsets, the body's and the shadows' BVHs, range checks) are built
    once per run: a plan cache too small for one step's plans would rebuild all of them every step."""
    from monocloth_warp.kernels import bridge

    config = tiny_config(**{"optim.steps": 6, "model.avatar.shading.model": shading})
    trainer = Trainer(config, tiny_subject, anny_star, {}, tmp_path, log=lambda s: None)
    trainer.fit()  # through the decomposition (step 4) and two steps with the cloth set
    builds = []
    real_get = bridge.IndexPlanCache.get

    def counting_get(self, tag, index, extra, build):
        return real_get(self, tag, index, extra, lambda: builds.append(tag) or build())

    monkeypatch.setattr(bridge.IndexPlanCache, "get", counting_get)
    trainer.config = tiny_config(**{"optim.steps": 9, "model.avatar.shading.model": shading})
    trainer.fit()
    assert trainer.step == 9 and builds == []


def test_tensorboard_logging(tiny_subject, anny_star, tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    trainer = Trainer(tiny_config(**{"optim.steps": 3}), tiny_subject, anny_star, {}, tmp_path, log=lambda s: None)
    trainer.fit(tensorboard=True)
    events = EventAccumulator(str(tmp_path / "tensorboard"))
    events.Reload()
    total = events.Scalars("train/total")
    assert [e.step for e in total] == [1, 2, 3]
    assert [e.value for e in total] == pytest.approx([row["total"] for row in trainer.history])
    assert "train/psnr" in events.Tags()["scalars"]


def test_tensorboard_missing_is_a_user_error(tiny_subject, anny_star, tmp_path, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "torch.utils.tensorboard", None)
    trainer = Trainer(tiny_config(**{"optim.steps": 3}), tiny_subject, anny_star, {}, tmp_path, log=lambda s: None)
    with pytest.raises(UserError, match=r"--tensorboard: needs the tensorboard package .*pip install"):
        trainer.fit(tensorboard=True)
    assert trainer.step == 0


def test_log_rows_are_interval_means_and_resume_exactly(tiny_subject, anny_star, tmp_path):
    """Rows average the steps since the previous row; a checkpoint inside an interval carries the sums."""
    config = tiny_config(**{"optim.log_every": 3})  # rows at 3, 6, 9, 10; checkpoints at 5, 10
    straight = Trainer(config, tiny_subject, anny_star, {}, tmp_path / "a", log=lambda s: None)
    steps = []
    real_losses = straight.losses

    def recording_losses():
        total, values = real_losses()
        steps.append({k: float(v) for k, v in values.items()})
        return total, values

    straight.losses = recording_losses
    straight.fit()
    assert [row["step"] for row in straight.history] == [3, 6, 9, 10]
    for row, chunk in zip(straight.history, [steps[0:3], steps[3:6], steps[6:9], steps[9:10]], strict=True):
        for key in ("total", "l1", "psnr"):
            assert row[key] == pytest.approx(sum(s[key] for s in chunk) / len(chunk), rel=1e-6)
    # "classifier" is logged before the decomposition (step 4) only: row 6 averages its one step there.
    assert "classifier" in straight.history[1] and "classifier" not in straight.history[2]

    resumed = crash_and_resume(config, tiny_subject, anny_star, tmp_path / "b")
    assert resumed.history == [
        {**row, "seconds": got["seconds"]} for row, got in zip(straight.history, resumed.history, strict=True)
    ]


def test_hips_cloth_skinning_rigs_the_garment_saves_and_resumes(tiny_subject, anny_star, tmp_path):
    config = tiny_config(**{"model.cloth_skinning": "hips"})
    body_skinning = anny_star.template.skin_indices.clone()  # the fast preset uses the base mesh
    straight = Trainer(config, tiny_subject, anny_star, {}, tmp_path / "a", log=lambda s: None)
    before = straight.avatar.t_skin_indices.clone()
    straight.fit()
    assert torch.equal(anny_star.template.skin_indices, body_skinning), "the body model's skinning changed"
    av = straight.avatar
    legs, _ = leg_bones(anny_star)
    assert bool(av.cloth.any())
    assert not bool(legs[av.t_skin_indices[av.cloth]].any()), "a cloth Gaussian still follows a leg bone"
    assert torch.equal(av.t_skin_indices[~av.cloth], before[~av.cloth])
    changed = (av.t_skin_indices != before).any(1)
    assert bool(changed.any()) and bool(av.cloth[changed].all())
    assert torch.equal(av.cloth_skin_indices, av.t_skin_indices[av.cloth])
    straight.save_avatar(tmp_path / "avatar.pt")
    loaded, _ = load_avatar(tmp_path / "avatar.pt")
    assert torch.equal(loaded.t_skin_indices, av.t_skin_indices)
    assert torch.equal(loaded.cloth_skin_indices, av.cloth_skin_indices)  # derived again on load

    resumed = crash_and_resume(config, tiny_subject, anny_star, tmp_path / "b")
    assert torch.equal(resumed.avatar.cloth_skin_indices, av.cloth_skin_indices)
    for (k, a), (_, b) in zip(av.state_dict().items(), resumed.avatar.state_dict().items(), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0, msg=lambda m, k=k: f"{k}: {m}")


def test_cloth_skinning_auto_reads_the_video_not_the_record(tiny_subject, anny_star, tmp_path):
    def trainer(subject, name):
        return Trainer(tiny_config(), subject, anny_star, {}, tmp_path / name, log=lambda s: None)

    # The tiny subject's shirt leaves the legs bare: the space between them is background.
    plain = trainer(tiny_subject, "a")
    assert plain.cloth_skinning == "body" and plain.leg_gap.points >= plain.leg_gap.min_points
    assert plain.leg_gap.covered == 0
    # A synthetic subject's record of its garment is ground truth: a fit never reads it.
    dressed = dataclasses.replace(tiny_subject, metadata={**tiny_subject.metadata, "garment": {"name": "dress"}})
    assert trainer(dressed, "b").cloth_skinning == "body"
    # Cloth labels over the gap between the legs (a skirt's) give the hips' skinning.
    frames = tiny_subject.frames
    cloth = tiny_subject.label_map[tiny_subject.cloth_classes[0]]
    skirted = dataclasses.replace(
        tiny_subject, frames=dataclasses.replace(frames, labels=torch.full_like(frames.labels, cloth))
    )
    t = trainer(skirted, "c")
    assert t.cloth_skinning == "hips" and t.leg_gap.covered == t.leg_gap.points
    assert trainer(skirted, "d").leg_gap == t.leg_gap  # deterministic
    with pytest.raises(ValueError, match=r"model\.cloth_skinning"):
        tiny_config(**{"model.cloth_skinning": "legs"})


def test_upsampled_auto_picks_the_template_from_the_video(tiny_subject, anny_star, tmp_path):
    def trainer(subject, name):
        config = tiny_config(**{"model.upsampled": "auto"})
        return Trainer(config, subject, anny_star, {}, tmp_path / name, log=lambda s: None)

    # The tiny subject's legs stand bare (background between them): the upsampled template.
    plain = trainer(tiny_subject, "a")
    assert plain.upsampled is True and plain.avatar.num_gaussians == anny_star.upsampled.num_verts
    # Cloth labels over the gap between the legs (a skirt's): the base mesh.
    frames = tiny_subject.frames
    cloth = tiny_subject.label_map[tiny_subject.cloth_classes[0]]
    skirted = dataclasses.replace(
        tiny_subject, frames=dataclasses.replace(frames, labels=torch.full_like(frames.labels, cloth))
    )
    t = trainer(skirted, "b")
    assert t.upsampled is False and t.avatar.num_gaussians == anny_star.template.num_verts
    assert tiny_config().model.upsampled is False and trainer(skirted, "c").leg_gap == t.leg_gap
    with pytest.raises(ValueError, match=r"model\.upsampled: expected true, false or 'auto'"):
        tiny_config(**{"model.upsampled": "dense"})


def test_a_subject_without_normals_gets_geometry_priors_on_its_training_frames(tiny_subject, anny_star, tmp_path):
    bare = dataclasses.replace(
        tiny_subject,
        frames=dataclasses.replace(tiny_subject.frames, normals=None, depths=None),
        channel_sources={"labels": tiny_subject.channel_sources["labels"]},
    )
    lines = []
    t = Trainer(tiny_config(), bare, anny_star, {}, tmp_path / "a", log=lines.append)
    assert any(line.startswith("geometry priors: the subject has no normals") for line in lines)
    normals, depths, masks = t.data.normals, t.data.depths[..., 0], t.data.masks[..., 0] > 0.5
    train = torch.zeros(len(bare), dtype=torch.bool)
    train[t.data.train] = True
    length = normals.norm(dim=-1)
    assert torch.allclose(length[train][masks[train]], torch.ones(()), atol=1e-4)
    assert (length[~masks] == 0).all() and (length[~train] == 0).all() and (depths[~train] == 0).all()
    # The tiny subject is the same body in the same poses: on its skin the priors are its own normals
    # and depths; on its cloth they are a guess that only has to face the camera.
    truth_n, truth_d = tiny_subject.frames.normals, tiny_subject.frames.depths
    skin = train[:, None, None] & (depths > 0)
    assert skin.sum() > 0.3 * (train[:, None, None] & masks & (t.data.cloth_masks[..., 0] < 0.5)).sum()
    assert (normals * truth_n).sum(-1)[skin].median() > 0.99
    assert (depths - truth_d).abs()[skin].median() < 2e-3
    assert (normals[..., 2][train[:, None, None] & masks] < 0).float().mean() > 0.98  # facing the camera
    t.fit()  # the normal term runs on them
    off = Trainer(tiny_config(**{"data.geometry_priors": "off"}), bare, anny_star, {}, tmp_path / "b", log=lines.append)
    assert off.data.normals is None and off.data.depths is None
    own = Trainer(tiny_config(), tiny_subject, anny_star, {}, tmp_path / "c", log=lambda s: None)
    assert torch.equal(own.data.normals, tiny_subject.frames.normals)
    with pytest.raises(ValueError, match=r"data\.geometry_priors: expected auto or off"):
        tiny_config(**{"data.geometry_priors": "yes"})


GARMENT = {
    "model.garment.layer": "garment",
    "model.garment.spacing": 0.06,
    "model.garment.hem_shifts": [0.0, 0.1],
    "model.garment.flares": [0.0, 0.4],
    "model.garment.search_frames": 2,
    "model.garment.substeps": 2,
    "model.garment.settle_seconds": 0.2,
}


@pytest.mark.parametrize("shading", ["none", "lambert"])
def test_garment_layer_fits_saves_and_resumes_exactly(shading, tiny_subject, anny_star, tmp_path):
    config = tiny_config(**GARMENT, **{"model.avatar.shading.model": shading})
    lines = []
    straight = Trainer(config, tiny_subject, anny_star, {}, tmp_path / "a", log=lines.append)
    n = straight.avatar.num_gaussians
    straight.fit()
    av = straight.avatar
    assert any(line.startswith("garment mesh:") for line in lines), lines
    assert av.has_garment and int(av.garment_start) == n and torch.equal(av.cloth, torch.arange(av.num_gaussians) >= n)
    assert straight.track.shape == (len(tiny_subject), av.garment_index.numel(), 3)
    assert all(math.isfinite(v) for row in straight.history for v in row.values())
    assert "inertia" in straight.history[-1] and "collision" in straight.history[-1]
    straight.save_avatar(tmp_path / "avatar.pt")
    loaded, _ = load_avatar(tmp_path / "avatar.pt")
    assert loaded.has_garment and torch.equal(loaded.garment_faces, av.garment_faces)

    # The checkpoint at step 5 holds the grown avatar, its optimiser and the simulated garment.
    resumed = crash_and_resume(config, tiny_subject, anny_star, tmp_path / "b")
    assert torch.equal(resumed.track, straight.track)
    for (k, a), (_, b) in zip(av.state_dict().items(), resumed.avatar.state_dict().items(), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0, msg=lambda m, k=k: f"{k}: {m}")
    assert [row["total"] for row in resumed.history] == [row["total"] for row in straight.history]


def test_a_cloth_set_no_garment_fits_stays_on_the_template(tiny_subject, anny_star, tmp_path):
    config = tiny_config(**{**GARMENT, "model.garment.hem_shifts": [-5.0]})  # every hem above the top
    lines = []
    trainer = Trainer(config, tiny_subject, anny_star, {}, tmp_path / "a", log=lines.append)
    trainer.fit()
    assert not trainer.avatar.has_garment and bool(trainer.avatar.cloth.any()) and trainer.track is None
    assert any("no garment mesh" in line for line in lines), lines


def test_flow_term_compares_screen_motion_with_the_video(tiny_subject, anny_star, tmp_path):
    trainer = Trainer(
        tiny_config(**{"loss.flow": 1.0}), tiny_subject, anny_star, {}, tmp_path / "a", log=lambda s: None
    )
    train = set(tiny_subject.splits["train"].tolist())
    assert set(trainer.flow) == {a for a in train if a + 1 in train}, "pairs of training frames only"
    # One term by hand: its gradient reaches the pose corrections of the frame and of the next one.
    data, t = trainer.data, 3
    window = window_indices(t, trainer.window, len(tiny_subject))
    pose, transl = trainer.frame_poses([*window, t])
    frame = drive_frame(trainer.avatar, trainer.body, pose[:3], pose[3:], transl[3:], 0.5)
    motion = trainer.screen_motion(frame, window, t)
    assert motion.shape == (trainer.avatar.num_gaussians, 2)
    bg = torch.ones(3)
    out = render(frame.gaussians, data.viewmats[t : t + 1], data.Ks[t : t + 1], data.width, data.height, bg,
                 extra=motion)  # fmt: skip
    assert out.extra.shape == (1, data.height, data.width, 2)
    (grad,) = torch.autograd.grad(trainer.flow_term(out.extra, t), trainer.corrections.translations)
    moved = grad.abs().sum(1) > 0
    assert bool(moved[t]) and bool(moved[t + 1]) and not bool(moved[t + 2])
    trainer.fit()
    logged = [row["flow"] for row in trainer.history if "flow" in row]  # not when t + 1 is held out
    assert len(logged) >= 5 and all(math.isfinite(v) for v in logged)


def test_fit_with_shading_estimates_the_light_resumes_exactly_and_saves_it(tiny_subject, anny_star, tmp_path):
    config = tiny_config(**{"model.avatar.shading.model": "lambert"})
    lines = []
    straight = Trainer(config, tiny_subject, anny_star, {}, tmp_path / "a", log=lines.append)
    straight.fit()
    assert any(line.startswith("light estimated from") for line in lines)
    assert "shading" in {group["name"] for group in straight.optimizer.param_groups}
    light = straight.avatar.shading.direction().detach()
    assert not torch.allclose(light, torch.tensor([0.0, 1.0, 0.0]))  # estimated, then trained
    resumed = crash_and_resume(config, tiny_subject, anny_star, tmp_path / "b")
    for (k, a), (_, b) in zip(straight.avatar.state_dict().items(), resumed.avatar.state_dict().items(), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0, msg=lambda m, k=k: f"{k}: {m}")
    assert [row["total"] for row in resumed.history] == [row["total"] for row in straight.history]
    straight.save_avatar(tmp_path / "avatar.pt")
    avatar, _ = load_avatar(tmp_path / "avatar.pt")
    assert avatar.config.shading.model == "lambert"
    torch.testing.assert_close(avatar.shading.direction(), light)


def test_shading_off_leaves_the_fit_as_it_was(tiny_subject, anny_star, tmp_path):
    """The default (no shading model) adds no parameters, no optimiser group and no state entries."""
    trainer = Trainer(tiny_config(**{"optim.steps": 2}), tiny_subject, anny_star, {}, tmp_path, log=lambda s: None)
    assert trainer.avatar.shading is None
    assert "shading" not in {group["name"] for group in trainer.optimizer.param_groups}
    assert not any(key.startswith("shading.") for key in trainer.avatar.state_dict())


def test_l2_term_is_the_weighted_mean_squared_error_and_trains(tiny_subject, anny_star, tmp_path):
    off = Trainer(tiny_config(), tiny_subject, anny_star, {}, tmp_path / "off", log=lambda s: None)
    assert "l2" not in off.terms()[0], "off by default"
    config = tiny_config(**{"loss.l2": 3.0, "loss.l1": 0.0, "optim.steps": 40, "optim.decomposition_steps": 10})
    trainer = Trainer(config, tiny_subject, anny_star, {}, tmp_path / "on", log=lambda s: None)
    torch.manual_seed(0)
    state = torch.random.get_rng_state(), trainer.generator.get_state()
    terms, _ = trainer.terms()
    torch.random.set_rng_state(state[0])
    trainer.generator.set_state(state[1])
    window, t, alpha = trainer.sample_window()  # the same draw as terms() made
    frame = trainer.data
    pose_w, transl_w = trainer.frame_poses([*window, t])
    driven = drive_frame(trainer.avatar, trainer.body, pose_w[:3], pose_w[3:], transl_w[3:], alpha,
                         use_closim=False, use_body_offsets=False,
                         cloth_prob=torch.sigmoid(trainer.avatar.cloth_logits()))  # fmt: skip
    bg = trainer.background()
    out = render(driven.gaussians, frame.viewmats[t : t + 1], frame.Ks[t : t + 1], frame.width, frame.height, bg)
    expected = 3.0 * (out.rgb - frame.target(t, bg)).square().mean()
    assert float(terms["l2"].detach()) == pytest.approx(float(expected.detach()), rel=1e-4)
    assert float(terms["l1"].detach()) == 0.0
    trainer.fit()
    first = sum(row["l2"] for row in trainer.history[:5]) / 5
    last = sum(row["l2"] for row in trainer.history[-5:]) / 5
    assert last < 0.8 * first
    with pytest.raises(ValueError, match=r"loss\.l2"):
        tiny_config(**{"loss.l2": -1.0})


def test_pose_smoothing_reads_the_stored_poses_low_passed_and_saves_it(tiny_subject, anny_star, tmp_path):
    from monocloth_warp.body.motion import smooth_poses
    from monocloth_warp.data.poses import body_poses

    config = tiny_config(**{"data.pose_smoothing": 0.1, "optim.steps": 2})
    trainer = Trainer(config, tiny_subject, anny_star, {}, tmp_path / "run", log=lambda s: None)
    pose, transl = body_poses(tiny_subject, anny_star)
    want_pose, want_transl = smooth_poses(pose.double(), transl.double(), 0.1 * tiny_subject.fps)
    torch.testing.assert_close(trainer.data.pose, want_pose.float())
    torch.testing.assert_close(trainer.data.transl, want_transl.float())
    # the pose corrections start at the low-passed poses: step 0 of a fit draws the smoothed body
    _, fixed_transl = trainer.corrections(trainer.data.train)
    torch.testing.assert_close(fixed_transl, want_transl.float()[trainer.data.train])
    trainer.fit()
    trainer.save_avatar(tmp_path / "avatar.pt")
    assert load_avatar(tmp_path / "avatar.pt")[1]["pose_smoothing"] == 0.1
    for bad in (-0.1, float("nan"), float("inf")):
        with pytest.raises(ValueError, match=r"data\.pose_smoothing"):
            tiny_config(**{"data.pose_smoothing": bad})


def test_pose_smoothing_auto_leaves_exact_poses_and_smooths_jittered_ones(tiny_subject, anny_star, tmp_path):
    import dataclasses as dc

    import roma

    lines = []
    config = tiny_config(**{"data.pose_smoothing": "auto"})
    exact = Trainer(config, tiny_subject, anny_star, {}, tmp_path / "a", log=lines.append)
    assert exact.smoothing == 0.0 and any(line.startswith("pose smoothing auto:") for line in lines)
    g = torch.Generator().manual_seed(0)
    pose = tiny_subject.poses["pose"].clone()
    pose[:, :22] = pose[:, :22] @ roma.rotvec_to_rotmat(0.05 * torch.randn(pose.shape[0], 22, 3, generator=g)).to(pose)
    jittered = dc.replace(tiny_subject, poses={**tiny_subject.poses, "pose": pose})
    trainer = Trainer(config, jittered, anny_star, {}, tmp_path / "b", log=lambda s: None)
    assert trainer.smoothing > 0
    trainer.fit()
    trainer.save_avatar(tmp_path / "b.pt")
    assert load_avatar(tmp_path / "b.pt")[1]["pose_smoothing"] == trainer.smoothing


@pytest.mark.parametrize("shading", ["none", "lambert"])
def test_collision_references(shading, tiny_subject, anny_star, tmp_path):
    # loss.collision_reference: 'skinned' charges the clearance CloSim's offsets take away from the
    # skinned cloth (0 without offsets, even where the fitted cloth sits inside the body); 'canonical'
    # what a cloth Gaussian loses below its clearance in the canonical pose; 'body' every cloth
    # Gaussian nearer the body than the margin.
    config = tiny_config(**{"optim.steps": 5, "loss.collision_margin": 0.02, "model.avatar.shading.model": shading})
    trainer = Trainer(config, tiny_subject, anny_star, {}, tmp_path / "run", log=lambda s: None)
    trainer.fit()
    av = trainer.avatar
    t = int(trainer.data.train[0])
    window = window_indices(t, 1, len(tiny_subject))
    pose_w, transl_w = trainer.frame_poses([*window, t])
    with torch.no_grad():
        frame = drive_frame(av, anny_star, pose_w[:3], pose_w[3:], transl_w[3:], 0.5, use_closim=False)
    posed = frame.gaussians.means[av.cloth_index]
    unoffset = trainer.cloth_without_offsets(frame.bone_transforms, t)
    torch.testing.assert_close(unoffset, posed, rtol=0, atol=1e-5)
    # The canonical clearance is the physics terms' rest shape's signed distance from the canonical body.
    clearance, rest = trainer.cloth_clearance(), trainer.cloth_rest()
    expected = body_signed_distance(rest, anny_star.canonical_verts()[0], anny_star.template.faces)
    torch.testing.assert_close(clearance, expected)

    def collision(reference: str, inward: float, positions: torch.Tensor = posed) -> float:
        trainer.config = with_overrides(config, {"loss.collision_reference": reference})
        offsets = torch.zeros(3, posed.shape[0], 9)
        moved = positions - inward * frame.gaussians.normals[av.cloth_index]
        terms = trainer.physics(offsets, window, pose_w[:3], transl_w[:3], moved, frame.body_verts[0], lambda: unoffset)
        return float(terms["collision"])

    assert collision("skinned", 0.0) == 0.0
    assert collision("skinned", 0.01) > 0.0  # pushed 1 cm into the body: charged
    assert collision("body", 0.0) > 0.0  # a 2 cm margin from the body: the skin-tight cloth is charged
    # 'body' is the collision kernel's own energy.
    kernel = body_collision_energy(posed, frame.body_verts[0], anny_star.template.faces, margin=0.02)
    assert collision("body", 0.0) == pytest.approx(float(config.loss.collision * kernel.sum()), rel=1e-5)
    # In the canonical pose the cloth keeps its canonical clearance: free; 1 cm deeper: charged.
    trainer.config = with_overrides(config, {"loss.collision_reference": "canonical"})
    body = anny_star.canonical_verts()[0]
    normals = torch.nn.functional.normalize(rest - body[anny_star.template.faces].mean(1).mean(0), dim=1)

    def at_rest(inward: float) -> float:
        moved = rest - inward * normals
        zeros = torch.zeros(3, rest.shape[0], 9)
        return float(trainer.physics(zeros, window, pose_w[:3], transl_w[:3], moved, body, lambda: rest)["collision"])

    assert at_rest(0.0) == 0.0
    assert at_rest(0.01) > 0.0
    with pytest.raises(ValueError, match=r"loss\.collision_reference: expected one of canonical, skinned, body"):
        with_overrides(config, {"loss.collision_reference": "garment"})


def test_normal_weight_decays_after_the_hand_over(tiny_subject, anny_star, tmp_path):
    config = tiny_config(**{"loss.normal_final": 0.01})
    trainer = Trainer(config, tiny_subject, anny_star, {}, tmp_path, log=lambda s: None)
    factors = {}
    for step in (0, 4, 7, 10, 12):
        trainer.step = step
        factors[step] = trainer.normal_decay()
    assert factors[0] == factors[4] == 1.0
    assert factors[7] == pytest.approx(0.1) and factors[10] == factors[12] == pytest.approx(0.01)
    trainer.config = tiny_config()
    trainer.step = 7
    assert trainer.normal_decay() == 1.0


def test_normal_weight_before_the_hand_over(tiny_subject, anny_star, tmp_path):
    config = tiny_config(**{"loss.normal_initial": 0.0, "loss.normal_final": 0.01})
    trainer = Trainer(config, tiny_subject, anny_star, {}, tmp_path, log=lambda s: None)
    factors = {}
    for step in (0, 3, 4, 10):
        trainer.step = step
        factors[step] = trainer.normal_decay()
    assert factors[0] == factors[3] == 0.0  # the static phase: off
    assert factors[4] == 1.0 and factors[10] == pytest.approx(0.01)  # then λ_N, decaying as before
    with pytest.raises(ValueError, match=r"loss\.normal_initial"):
        tiny_config(**{"loss.normal_initial": -1.0})


def test_erode_removes_the_masks_rim():
    from monocloth_warp.training.losses import erode

    mask = torch.zeros(1, 9, 10, 1)
    mask[:, 2:8, 1:9] = 1.0  # 6 × 8
    assert torch.equal(erode(mask, 0), mask)
    inner = erode(mask, 1)
    expected = torch.zeros_like(mask)
    expected[:, 3:7, 2:8] = 1.0
    assert torch.equal(inner, expected)
    assert erode(mask, 3).sum() == 0  # thinner than 2·3 + 1 pixels: nothing left
    # An image border is not an edge of the mask.
    full = torch.ones(1, 5, 5, 1)
    assert torch.equal(erode(full, 2), full)


def test_normal_rim_leaves_the_edge_to_the_silhouette(tiny_subject, anny_star, tmp_path):
    normal_terms = []
    for rim in (0, 1, 10_000):
        torch.manual_seed(0)
        trainer = Trainer(tiny_config(**{"loss.normal_rim": rim}), tiny_subject, anny_star, {}, tmp_path / str(rim),
                          log=lambda s: None)  # fmt: skip
        assert trainer.data.normals is not None  # the synthetic subject carries normal maps
        normal_terms.append(float(trainer.terms()[0]["normal"].detach()))
    full, rim1, nothing = normal_terms
    assert full > 0 and nothing == 0.0 and rim1 != full
    with pytest.raises(ValueError, match=r"loss\.normal_rim"):
        tiny_config(**{"loss.normal_rim": -2})


def test_checkpoints_from_before_the_collision_reference_keep_theirs():
    from monocloth_warp.training.trainer import _parsed

    doc = json.loads(to_json(preset("default")))
    assert doc["loss"]["collision_reference"] == "canonical"
    del doc["loss"]["collision_reference"]
    assert _parsed(json.dumps(doc)).loss.collision_reference == "body"
    assert from_json(json.dumps(doc)).loss.collision_reference == "canonical"  # a user's --config: the default


def _turned(subject, frames, angle=0.2, shift=0.04):
    """``subject`` with the stored root of ``frames`` turned by ``angle`` rad about the vertical and
    moved ``shift`` m sideways: estimates that are off, as a monocular video's are."""
    import roma

    pose, transl = subject.poses["pose"].clone(), subject.poses["transl"].clone()
    turn = roma.rotvec_to_rotmat(torch.tensor([0.0, angle, 0.0])).to(pose)
    pose[frames, 0] = turn @ pose[frames, 0]
    transl[frames, 0] += shift
    return dataclasses.replace(subject, poses={**subject.poses, "pose": pose, "transl": transl})


def test_pose_refit_fits_the_training_poses_to_their_images_and_resumes_exactly(tiny_subject, anny_star, tmp_path):
    from monocloth_warp.evaluation.protocol import EvalConfig, fit_frame_poses
    from monocloth_warp.metrics import on_background, psnr

    off = [2, 5]
    subject = _turned(tiny_subject, off)
    config = tiny_config(**{"optim.steps": 24, "optim.decomposition_steps": 8, "optim.checkpoint_every": 6,
                            "optim.pose_refit": [8, 18], "optim.pose_refit_steps": 20,
                            "optim.validation_frames": 1})  # fmt: skip
    lines = []
    trainer = Trainer(config, subject, anny_star, {}, tmp_path / "a", log=lines.append)
    refits = []
    real = trainer.refit_poses

    def watched():
        with torch.no_grad():
            before = trainer.corrections()
        real()
        refits.append((trainer.step, before, trainer.corrections.rotations.detach().clone()))

    trainer.refit_poses = watched
    trainer.fit()
    fits = [line for line in lines if line.startswith("pose fitting of 7 training (step")]
    assert [step for step, _, _ in refits] == [8, 18] and len(fits) == 2
    for line in fits:  # "loss A → B": every refit lowers its loss
        first, last = (float(x) for x in line.split("loss ")[1].split(" (")[0].split(" → "))
        assert last < 0.95 * first, line
    held = trainer.selection.frames.tolist()
    assert held and torch.count_nonzero(trainer.corrections.rotations[held]) == 0, "held-back frames stay as stored"
    train = trainer.data.train.tolist()
    assert torch.count_nonzero(refits[0][2][train]) > 0

    # The corrections are what the test-time fit gives from the same start, composed onto the estimates.
    fresh = Trainer(with_overrides(config, {"optim.pose_refit": [], "optim.steps": 12}), subject, anny_star, {},
                    tmp_path / "c", log=lambda s: None)  # fmt: skip
    fresh.fit()
    start_pose, start_transl = (t.detach() for t in fresh.corrections())
    eval_config = EvalConfig(pose_fit=dataclasses.replace(EvalConfig().pose_fit, steps=20))
    want, want_transl, _ = fit_frame_poses(fresh.avatar, anny_star, subject, train, start_pose, start_transl,
                                           window=fresh.window, config=eval_config, log=lambda s: None)  # fmt: skip
    fresh.refit_poses()
    with torch.no_grad():
        got, got_transl = fresh.corrections(train)
    torch.testing.assert_close(got, want, atol=2e-6, rtol=0)
    torch.testing.assert_close(got_transl, want_transl, atol=1e-7, rtol=0)

    # The refit poses draw the off frames closer to their images than the estimates did.
    def person_psnr(trainer, pose, transl, frame):
        with torch.no_grad():
            driven = drive_frame(trainer.avatar, trainer.body, pose[None].expand(3, -1, -1, -1), pose[None],
                                 transl[None], 0.5, use_closim=False)  # fmt: skip
            data = trainer.data
            out = render(driven.gaussians, data.viewmats[frame : frame + 1], data.Ks[frame : frame + 1],
                         data.width, data.height, torch.ones(3))  # fmt: skip
            mask = data.masks[frame : frame + 1, ..., 0] > 0.5
            target = on_background(data.images[frame : frame + 1], mask)
            return float(psnr(on_background(out.rgb, mask), target, mask).mean())

    for frame in off:
        stored = person_psnr(fresh, fresh.data.pose[frame], fresh.data.transl[frame], frame)
        refit = person_psnr(fresh, got[train.index(frame)], got_transl[train.index(frame)], frame)
        assert refit > stored + 0.5, (frame, stored, refit)

    # a crash after the step-12 checkpoint resumes through the second refit bit for bit
    resumed = crash_and_resume(config, subject, anny_star, tmp_path / "b")
    torch.testing.assert_close(resumed.corrections.rotations, trainer.corrections.rotations, rtol=0, atol=0)
    for (k, a), (_, b) in zip(trainer.avatar.state_dict().items(), resumed.avatar.state_dict().items(), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0, msg=lambda m, k=k: f"{k}: {m}")


def test_pose_refit_bad_settings(tiny_subject, anny_star, tmp_path):
    for bad, match in (([0], "steps between 1 and"), ([10], "steps between 1 and"), ([3, 3], "each step once"),
                       (["4"], "steps between 1 and")):  # fmt: skip
        with pytest.raises(ValueError, match=rf"optim\.pose_refit: expected {match}"):
            tiny_config(**{"optim.pose_refit": bad})
    with pytest.raises(ValueError, match=r"optim\.pose_refit: fits one correction per frame"):
        tiny_config(**{"optim.pose_refit": [4], "optim.pose_knots": 3})
    with pytest.raises(ValueError, match=r"optim\.pose_refit_steps"):
        tiny_config(**{"optim.pose_refit_steps": 0})
    config = tiny_config(**{"optim.pose_refit": [4], "ablation.no_pose_refinement": True})
    with pytest.raises(UserError, match="--no-pose-refinement"):
        Trainer(config, tiny_subject, anny_star, {}, tmp_path, log=lambda s: None)

"""The study scripts of ``examples/benchmarks`` on the tiny subject: the prior variants and the step profile."""

from __future__ import annotations

import json

import numpy as np
import pytest


def test_prior_variants_replace_only_the_geometry_channels(load_example, tiny_subject, tmp_path):
    from monocloth_warp.data import load_subject
    from monocloth_warp.data.geometry_priors import SOURCE

    script = load_example("benchmarks/prior_variants.py")
    root = tiny_subject.root
    assert script.main([str(root), str(tmp_path / "bs"), "body-silhouette"]) == 0
    bs = load_subject(tmp_path / "bs")
    assert bs.channel_sources["normals"] == f"study: {SOURCE}" and bs.channel_sources["labels"] == "ground truth"
    np.testing.assert_array_equal(bs.frames.images.numpy(), tiny_subject.frames.images.numpy())
    masks = bs.frames.masks.numpy()
    assert np.allclose(np.linalg.norm(bs.frames.normals.numpy(), axis=-1)[masks], 1.0, atol=1e-3)
    # The tiny subject's body is the fit's body in the same poses: on its skin the priors are its normals.
    skin = bs.frames.depths.numpy() > 0
    cos = (bs.frames.normals.numpy() * tiny_subject.frames.normals.numpy()).sum(-1)[skin]
    assert skin.any() and np.median(cos) > 0.99
    assert script.main([str(root), str(tmp_path / "strip"), "strip"]) == 0
    strip = load_subject(tmp_path / "strip")
    assert strip.frames.normals is None and strip.frames.depths is None and "normals" not in strip.channel_sources
    assert script.main([str(root), str(tmp_path / "n"), "normals-only"]) == 0
    only = load_subject(tmp_path / "n")
    np.testing.assert_allclose(only.frames.normals.numpy(), tiny_subject.frames.normals.numpy(), atol=1e-4)
    assert not only.frames.depths.numpy().any()
    with pytest.raises(FileExistsError):
        script.main([str(root), str(tmp_path / "n"), "normals-only"])


def test_step_profile_splits_both_phases(load_example, tiny_subject, anny_star, tmp_path, capsys):
    script = load_example("benchmarks/profile_step.py")
    out = tmp_path / "profile.json"
    args = [str(tiny_subject.root), "--preset", "fast", "--warmup", "1", "--steps", "2", "--json", str(out)]
    assert script.main(args) == 0
    table = capsys.readouterr().out
    for stage in (*script.STAGES, "step"):
        assert f"| {stage} |" in table
    record = json.loads(out.read_text())
    for phase in ("static", "dynamic"):
        times = record[phase]
        assert times["step"] > 0 and times["render"] > 0 and times["backward"] > 0
        assert sum(times[k] for k in script.STAGES) == pytest.approx(times["step"], rel=0.05)
    assert record["dynamic"]["physics"] > 0 and record["static"]["physics"] == 0


def test_step_profile_times_launches_and_alternates_settings(load_example, tiny_subject, anny_star, tmp_path, capsys):
    from monocloth_warp.kernels import bridge

    script = load_example("benchmarks/profile_step.py")
    launch, before = bridge.launch_tensors, bridge.cpu_threads()
    base = [str(tiny_subject.root), "--preset", "fast", "--warmup", "1", "--steps", "2"]
    out = tmp_path / "launches.json"
    assert script.main([*base, "--launches", "--json", str(out)]) == 0
    assert "| Warp work of the dynamic phase |" in capsys.readouterr().out
    assert json.loads(out.read_text())["launches_ms"]
    assert bridge.launch_tensors is launch  # the timing wrappers are taken off again
    out = tmp_path / "alternate.json"
    assert script.main([*base, "--alternate", "1,2", "--json", str(out)]) == 0
    medians = json.loads(out.read_text())["median_ms"]
    assert set(medians) == {"static", "dynamic"} and all(set(m) == {"1", "2"} for m in medians.values())
    bridge.set_cpu_threads(before)
    out = tmp_path / "matmul.json"
    assert script.main([*base, "--alternate-matmul", "--json", str(out)]) == 0
    assert "| CloSim float32, ms | CloSim bfloat16, ms |" in capsys.readouterr().out
    medians = json.loads(out.read_text())["median_ms"]
    assert all(set(m) == {"float32", "bfloat16"} for m in medians.values())

"""The camera of a folder of frames without cameras.npz: ``fov_deg`` / ``focal_px`` in ``load_subject`` and
``--fov`` / ``--focal`` on ``monocloth fit`` and ``monocloth eval``; refused where a layout has its own cameras."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from subject_fixtures import H, W, frames_folder, neuman_scene, peoplesnapshot_original, peoplesnapshot_subject

from monocloth_warp.cli import main
from monocloth_warp.data import load_subject
from monocloth_warp.errors import UserError


def _K(f: float) -> torch.Tensor:
    return torch.tensor([[f, 0, W / 2], [0, f, H / 2], [0, 0, 1]], dtype=torch.float64)


def test_fov_and_focal_give_the_camera(tmp_path):
    frames_folder(tmp_path / "mine")
    by_focal = load_subject(tmp_path / "mine", focal_px=40.0)
    assert torch.equal(by_focal.frames.Ks, _K(40.0).expand(3, 3, 3))
    assert torch.equal(by_focal.frames.viewmats, torch.eye(4, dtype=torch.float64).expand(3, 4, 4))
    by_fov = load_subject(tmp_path / "mine", fov_deg=60.0)
    assert torch.allclose(by_fov.frames.Ks[0], _K(0.5 * H / math.tan(math.radians(30.0))))
    assert torch.equal(
        load_subject(tmp_path / "mine", focal_px=40.0, downscale=2).frames.Ks[0, 0, 0],
        torch.tensor(20.0, dtype=torch.float64),
    )
    with pytest.raises(UserError, match="fov_deg, focal_px: give one of them"):
        load_subject(tmp_path / "mine", fov_deg=60.0, focal_px=40.0)


def test_refused_where_the_layout_has_cameras(tmp_path):
    frames_folder(tmp_path / "mine")
    np.savez(tmp_path / "mine" / "cameras.npz", K=np.array([[25.0, 0, 12], [0, 25, 8], [0, 0, 1]]))
    neuman_scene(tmp_path / "bike")
    peoplesnapshot_subject(tmp_path / "ia")
    peoplesnapshot_original(tmp_path / "male-9-casual")
    for folder, fmt, where in (
        ("mine", "frames", "cameras.npz"),
        ("bike", "neuman", "sparse/cameras.txt"),
        ("ia", "peoplesnapshot", "cameras.npz"),
        ("male-9-casual", "peoplesnapshot", "camera.pkl"),
    ):
        with pytest.raises(UserError) as info:
            load_subject(tmp_path / folder, focal_px=40.0)
        assert str(info.value) == (
            f"focal_px: {tmp_path / folder} is a {fmt} subject with its own cameras ({where}); a field of view or "
            "focal length applies only to a folder of frames without cameras.npz"
        )


# --- the command line -------------------------------------------------------------------------


class _Loaded(Exception):
    """Raised in place of retargeting or building the body model: the fit has loaded its subject, which is all we
    look at."""


@pytest.fixture
def fit_subject(monkeypatch):
    """``monocloth fit`` up to its subject: the subject run_fit loaded, without fitting anything."""
    import monocloth_warp.training.run as run

    loaded = []

    def stop(subject, *args, **kwargs):
        loaded.append(subject)
        raise _Loaded

    # the first step after loading: a SMPL subject would be retargeted onto Anny there
    monkeypatch.setattr(run, "retarget_if_needed", stop)
    monkeypatch.setenv("MONOCLOTH_TRACEBACK", "1")  # the sentinel must pass the CLI's catch-all

    def fit(*args: str):
        with pytest.raises(_Loaded):
            main(["fit", *args, "--preset", "fast", "--no-eval", "-q"])
        return loaded[-1]

    return fit


def test_cli_fit_camera_reaches_the_frames(tmp_path, fit_subject):
    frames_folder(tmp_path / "mine")
    s = fit_subject(str(tmp_path / "mine"), "--focal", "40", "--out", str(tmp_path / "run"))
    assert torch.equal(s.frames.Ks[0], _K(40.0))
    assert Path(s.root).resolve() == (tmp_path / "mine").resolve()
    assert not (tmp_path / "run").exists(), "a run stopped before it was accepted leaves no folder behind"
    s = fit_subject(str(tmp_path / "mine"), "--fov", "60", "--downscale", "2", "--out", str(tmp_path / "run2"))
    assert torch.allclose(
        s.frames.Ks[0, 1, 1], torch.tensor(0.25 * H / math.tan(math.radians(30.0)), dtype=torch.float64)
    )


def test_cli_camera_refused(tmp_path, capsys):
    neuman_scene(tmp_path / "bike")
    frames_folder(tmp_path / "mine")
    assert main(["fit", str(tmp_path / "bike"), "--fov", "50", "--out", str(tmp_path / "r"), "-q"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (
        f"monocloth fit: error: --fov: {tmp_path / 'bike'} is a neuman subject with its own cameras "
        "(sparse/cameras.txt); --fov and --focal apply only to a folder of frames without cameras.npz"
    )
    assert main(["fit", "--focal", "50", "--out", str(tmp_path / "r"), "-q"]) == 2
    assert "--focal: the default subject has its own cameras" in capsys.readouterr().err
    with pytest.raises(SystemExit) as info:
        main(["fit", str(tmp_path / "mine"), "--fov", "50", "--focal", "40"])
    assert info.value.code == 2 and "argument --focal: not allowed with argument --fov" in capsys.readouterr().err
    assert main(["fit", str(tmp_path / "mine"), "--fov", "200", "--out", str(tmp_path / "r"), "-q"]) == 2
    assert "data.fov_deg: expected a field of view below 180°, got 200.0" in capsys.readouterr().err
    assert main(["eval", "nothing.pt", "--subject", str(tmp_path / "bike"), "--focal", "40", "-q"]) == 2
    assert "nothing.pt: no such avatar file" in capsys.readouterr().err  # the avatar is read first


def test_cli_eval_camera(tmp_path, monkeypatch):
    """``monocloth eval`` loads the subject with --focal, or with the camera of the fit beside the avatar."""
    import monocloth_warp.avatar.io as avatar_io
    import monocloth_warp.data as data

    frames_folder(tmp_path / "mine")
    loaded = []

    def load(*args, **kwargs):
        loaded.append(load_subject(*args, **kwargs))
        raise _Loaded

    monkeypatch.setattr(avatar_io, "load_avatar", lambda path, device: (None, {}))
    monkeypatch.setenv("MONOCLOTH_TRACEBACK", "1")  # the sentinel must pass the CLI's catch-all
    monkeypatch.setattr(data, "load_subject", load)
    run = tmp_path / "run"
    run.mkdir()
    avatar = run / "avatar.pt"
    with pytest.raises(_Loaded):
        main(["eval", str(avatar), "--subject", str(tmp_path / "mine"), "--focal", "40", "-q"])
    assert torch.equal(loaded[-1].frames.Ks[0], _K(40.0))

    (run / "run.json").write_text(json.dumps({"subject": str((tmp_path / "mine").resolve())}))
    (run / "config.json").write_text(json.dumps({"data": {"fov_deg": None, "focal_px": 33.0}}))
    with pytest.raises(_Loaded):
        main(["eval", str(avatar), "--subject", str(tmp_path / "mine"), "-q"])
    assert torch.equal(loaded[-1].frames.Ks[0], _K(33.0)), "the fit's camera"
    with pytest.raises(_Loaded):
        main(["eval", str(avatar), "--subject", str(tmp_path / "mine"), "--focal", "40", "-q"])
    assert torch.equal(loaded[-1].frames.Ks[0], _K(40.0)), "the flag wins"
    (run / "run.json").write_text(json.dumps({"subject": str(tmp_path / "elsewhere")}))
    monkeypatch.delenv("MONOCLOTH_TRACEBACK")  # user errors are one line again
    assert main(["eval", str(avatar), "--subject", str(tmp_path / "mine"), "-q"]) == 2  # another subject: no camera

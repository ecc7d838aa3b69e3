"""``monocloth animate / render / transfer / export / bench`` on a tiny fitted avatar: outputs and user errors."""

from __future__ import annotations

import json

import imageio.v3 as iio
import numpy as np
import pytest
import torch
from plyfile import PlyData
from test_cli import monocloth

from monocloth_warp.avatar import GaussianAvatar, template_from_body
from monocloth_warp.avatar.animate import pose_frame, pose_from_spec, truncate
from monocloth_warp.avatar.io import avatar_file, load_avatar, save_avatar
from monocloth_warp.body import builtin_motion
from monocloth_warp.cli import main
from monocloth_warp.export import property_names, read_gaussian_ply, read_video

TINY = ["--size", "32x24", "-q"]


@pytest.fixture(scope="module")
def b_path(tiny_avatar_path, body_b, tmp_path_factory):
    """Avatar B on the heavier body, with a garment on its shins, as an avatar file."""
    a, _ = load_avatar(tiny_avatar_path)
    torch.manual_seed(4)
    b = GaussianAvatar(template_from_body(body_b, upsampled=False), a.config)
    b.set_cloth(b.t_verts[:, 1] < -0.7)
    path = tmp_path_factory.mktemp("b") / "b.pt"
    options = {"phenotype": {"weight": 0.9, "muscle": 0.8}, "upsample_vertices": 0}
    save_avatar(path, avatar_file(b, "anny", options, {"name": "heavy", "fps": 30.0}, 0.1))
    return path


def error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


def test_help_of_every_avatar_command():
    for command, options in {
        "animate": ("--motion", "--camera", "--frames-dir", "--size", "--fps", "--device"),
        "render": ("--pose", "--camera", "--out"),
        "transfer": ("--cloth-from", "--body-from", "--refit-steps"),
        "export": ("--pose", "--frames", "--mesh-format", "--sh-degree"),
        "bench": ("--dir",),
    }.items():
        out = monocloth(command, "--help")
        assert out.returncode == 0, out.stderr
        assert "examples:" in out.stdout and all(o in out.stdout for o in options), command


def test_animate_writes_a_video_and_frames(tiny_avatar_path, tmp_path, capsys):
    video, frames = tmp_path / "a.mp4", tmp_path / "png"
    args = [str(tiny_avatar_path), "--motion", "jumping_jacks", "--max-frames", "3", "--out", str(video)]
    assert main(["animate", *args, "--frames-dir", str(frames), *TINY]) == 0
    assert capsys.readouterr().out.strip() == str(video)
    clip, fps = read_video(video)
    assert clip.shape == (3, 24, 32, 3) and fps == 30.0
    assert sorted(p.name for p in frames.iterdir()) == [f"frame_{i:05d}.png" for i in range(3)]
    assert clip[:, 12, 16].mean() < 200 and clip[:, 0, 0].min() > 240  # the subject, on white


def test_render_writes_views_alpha_and_cameras_that_read_back(tiny_avatar_path, tmp_path, capsys):
    out = tmp_path / "views"
    assert (
        main(
            [
                "render",
                str(tiny_avatar_path),
                "--pose",
                "builtin:walk:4",
                "--camera",
                "orbit:2",
                "--out",
                str(out),
                *TINY,
            ]
        )
        == 0
    )
    names = sorted(p.name for p in out.iterdir())
    assert names == ["cameras.npz", "view_000.png", "view_000_alpha.png", "view_001.png", "view_001_alpha.png"]
    alpha = iio.imread(out / "view_000_alpha.png")
    assert alpha.shape[:2] == (24, 32) and alpha.max() > 200 and alpha[0, 0] == 0
    with np.load(out / "cameras.npz") as cams:
        assert cams["K"].shape == (2, 3, 3) and int(cams["width"]) == 32 and int(cams["height"]) == 24
    capsys.readouterr()
    # The cameras file drives another render (and an animation) from the same views.
    again = tmp_path / "again"
    assert (
        main(
            [
                "render",
                str(tiny_avatar_path),
                "--pose",
                "builtin:walk:4",
                "--camera",
                str(out / "cameras.npz"),
                "--out",
                str(again),
                "-q",
            ]
        )
        == 0
    )
    np.testing.assert_array_equal(iio.imread(again / "view_001.png"), iio.imread(out / "view_001.png"))
    video = tmp_path / "per_camera.mp4"
    args = ["--motion", "walk", "--max-frames", "2", "--camera", str(out / "cameras.npz"), "--out", str(video), "-q"]
    assert main(["animate", str(tiny_avatar_path), *args]) == 0
    assert read_video(video)[0].shape == (2, 24, 32, 3)


def test_transfer_writes_an_avatar_that_animates(tiny_avatar_path, b_path, tmp_path, capsys):
    out = tmp_path / "c.pt"
    args = ["--cloth-from", str(tiny_avatar_path), "--body-from", str(b_path), "--out", str(out), "--refit-steps", "1"]
    assert main(["transfer", *args, "-q"]) == 0
    assert capsys.readouterr().out.strip() == str(out)
    a, _ = load_avatar(tiny_avatar_path)
    b, _ = load_avatar(b_path)
    c, info = load_avatar(out)
    assert info["body"]["options"]["phenotype"] == {"weight": 0.9, "muscle": 0.8}
    assert info["window_seconds"] == 0.2 and info["subject"]["name"] == "heavy wearing subject's garment"
    assert torch.equal(c.cloth, a.cloth | b.cloth) and torch.equal(c.t_verts, b.t_verts)
    assert main(["transfer", *args, "-q"]) == 2  # --out exists
    assert "exists" in error_line(capsys)
    video = tmp_path / "c.mp4"
    assert main(["animate", str(out), "--motion", "walk", "--max-frames", "2", "--out", str(video), *TINY]) == 0


def test_transfer_refuses_incompatible_avatars(tiny_avatar_path, anny_star, tmp_path, capsys):
    a, _ = load_avatar(tiny_avatar_path)
    up = GaussianAvatar(template_from_body(anny_star), a.config)
    save_avatar(tmp_path / "up.pt", avatar_file(up, "anny", {}, {}))
    args = [
        "--cloth-from",
        str(tiny_avatar_path),
        "--body-from",
        str(tmp_path / "up.pt"),
        "--out",
        str(tmp_path / "c.pt"),
    ]
    assert main(["transfer", *args]) == 2
    assert "incompatible avatars" in error_line(capsys)
    save_avatar(tmp_path / "smplx.pt", avatar_file(a, "smplx", {}, {}))
    args[3] = str(tmp_path / "smplx.pt")
    assert main(["transfer", *args]) == 2
    line = error_line(capsys)
    assert "incompatible avatars" in line or "cannot be loaded" in line  # no SMPL-X files here


def test_export_writes_ply_meshes_and_a_manifest(tiny_avatar_path, anny_star, tmp_path, capsys):
    truncate(builtin_motion("jumping_jacks", anny_star), 7).save(tmp_path / "jacks.npz")
    out = tmp_path / "export"
    args = [str(tiny_avatar_path), "--out", str(out), "--pose", "rest", "--frames", str(tmp_path / "jacks.npz")]
    assert main(["export", *args, "--every", "3", "--mesh-format", "obj", "-q"]) == 0
    assert capsys.readouterr().out.strip() == str(out)
    manifest = json.loads((out / "export.json").read_text())
    assert manifest["sh_degree"] == 3
    assert manifest["canonical"] == [
        "canonical_gaussians.ply", "canonical_cloth.obj", "canonical_body.obj", "canonical_body_model.obj",
    ]  # fmt: skip
    assert manifest["pose"]["files"][0] == "pose_gaussians.ply"
    assert [w["frame"] for w in manifest["frames"]["written"]] == [0, 3, 6]
    for name in ("canonical_gaussians.ply", "pose_gaussians.ply", "frames/frame_00003_gaussians.ply"):
        vertex = PlyData.read(str(out / name))["vertex"]
        assert vertex.count == 13718 and [p.name for p in vertex.properties] == property_names(3)  # 45 f_rest
    posed = read_gaussian_ply(out / "frames/frame_00006_gaussians.ply")
    canonical = read_gaussian_ply(out / "canonical_gaussians.ply")
    assert (posed.means - canonical.means).norm(dim=1).max() > 0.1  # arms lowered from the star


def test_export_sh_degree_round_trips(tiny_avatar_path, tmp_path, capsys):
    """--sh-degree 0 and 1 write the smaller layouts; they read back to the Gaussians of the default file."""
    assert main(["export", str(tiny_avatar_path), "--out", str(tmp_path / "default"), "-q"]) == 0
    default = read_gaussian_ply(tmp_path / "default" / "canonical_gaussians.ply")
    assert default.degree == 3 and bool((default.sh[:, 1:] == 0).all())
    for degree in (0, 1):
        out = tmp_path / f"sh{degree}"
        assert main(["export", str(tiny_avatar_path), "--out", str(out), "--sh-degree", str(degree), "-q"]) == 0
        assert json.loads((out / "export.json").read_text())["sh_degree"] == degree
        path = out / "canonical_gaussians.ply"
        assert [p.name for p in PlyData.read(str(path))["vertex"].properties] == property_names(degree)
        back = read_gaussian_ply(path)
        assert back.degree == degree and torch.equal(back.sh, default.sh[:, : (degree + 1) ** 2])
        for field in ("means", "quats", "scales", "opacities"):
            assert torch.equal(getattr(back, field), getattr(default, field)), field


def test_an_avatar_fitted_without_closim_is_posed_by_skinning(tiny_avatar_path, anny_star, tmp_path, capsys):
    avatar, info = load_avatar(tiny_avatar_path)
    with torch.no_grad():
        avatar.closim.mlp[-1].weight.mul_(300.0)  # offsets well above round-off
    for name, closim in (("with.pt", True), ("without.pt", False)):
        save_avatar(tmp_path / name, avatar_file(avatar, "anny", {}, info["subject"], 0.2, closim=closim))
        out = tmp_path / name.removesuffix(".pt")
        assert main(["export", str(tmp_path / name), "--out", str(out), "--pose", "builtin:walk:5", "-q"]) == 0
    motion, frame = pose_from_spec("builtin:walk:5", anny_star)
    skinned = pose_frame(avatar, anny_star, motion, frame, 6, use_closim=False).gaussians.means
    without = read_gaussian_ply(tmp_path / "without" / "pose_gaussians.ply").means
    with_closim = read_gaussian_ply(tmp_path / "with" / "pose_gaussians.ply").means
    torch.testing.assert_close(without, skinned, rtol=0, atol=1e-6)
    assert (with_closim - skinned).norm(dim=1).max() > 1e-3


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["animate", "{missing}", "--motion", "walk", "--out", "{tmp}/a.mp4"], "no such avatar file"),
        (["animate", "{junk}", "--motion", "walk", "--out", "{tmp}/a.mp4"], "not an avatar file"),
        (["animate", "{avatar}", "--motion", "moonwalk", "--out", "{tmp}/a.mp4"], "built-in motion"),
        (["animate", "{avatar}", "--motion", "walk", "--out", "{tmp}/a.gif"], "expected an .mp4"),
        (["animate", "{avatar}", "--motion", "walk", "--camera", "orbit:3", "--out", "{tmp}/a.mp4"], "animate takes"),
        (["animate", "{avatar}", "--motion", "walk", "--size", "big", "--out", "{tmp}/a.mp4"], "--size"),
        (["render", "{avatar}", "--pose", "sideways", "--out", "{tmp}/v"], "expected rest"),
        (["render", "{avatar}", "--camera", "{tmp}/none.npz", "--out", "{tmp}/v"], "no such camera file"),
        (["export", "{avatar}", "--out", "{tmp}/e", "--every", "0"], "--every"),
        (["export", "{avatar}", "--out", "{tmp}/e", "--sh-degree", "4"], "--sh-degree: expected one of 0, 1, 2, 3"),
        (["export", "{avatar}", "--out", "{tmp}/e", "--sh-degree", "x"], "--sh-degree: expected one of 0, 1, 2, 3"),
        (["transfer", "--cloth-from", "{avatar}", "--body-from", "{missing}", "--out", "{tmp}/c.pt"], "no such avatar"),
        (["bench", "nothing"], "no benchmark 'nothing'"),
    ],
)
def test_user_errors_are_one_line(argv, message, tiny_avatar_path, tmp_path, capsys):
    (tmp_path / "junk.pt").write_bytes(b"junk")
    names = {
        "missing": tmp_path / "missing.pt",
        "junk": tmp_path / "junk.pt",
        "avatar": tiny_avatar_path,
        "tmp": tmp_path,
    }
    assert main([a.format(**names) for a in argv]) == 2
    line = error_line(capsys)
    assert line.startswith(f"monocloth {argv[0]}: error: ") and message in line


def test_bench_lists_and_runs_scripts(tmp_path, capsys):
    assert main(["bench"]) == 0
    listed = capsys.readouterr().out
    assert "splat " in listed and "transfer_refine " in listed and "Warp against the torch reference" in listed
    (tmp_path / "bench_echo.py").write_text('"""Echo its arguments."""\nimport sys\nprint(sys.argv[1:])\nsys.exit(3)\n')
    assert main(["bench", "--dir", str(tmp_path)]) == 0
    assert capsys.readouterr().out.strip() == "echo  Echo its arguments."
    assert main(["bench", "--dir", str(tmp_path), "echo", "--", "--device", "cuda"]) == 3
    assert main(["bench", "--dir", str(tmp_path / "nowhere")]) == 2
    assert "no benchmarks folder" in error_line(capsys)

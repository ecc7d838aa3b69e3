"""The synthetic-subject generator end to end: render a tiny scene, load it back, check every field."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from monocloth_warp.data import Body, CameraPath, contact_sheet, load_subject
from monocloth_warp.kernels.raycast import Shading
from monocloth_warp.synth import SynthConfig, SynthMesh, held_out_frames, synthesize_subject, textures
from monocloth_warp.synth.shapes import tube

N, RADIUS, TOP = 6, 0.15, 1.6


def _turn(v: torch.Tensor, angle: float) -> torch.Tensor:
    c, s = math.cos(angle), math.sin(angle)
    return v @ torch.tensor([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]).T


def scene() -> list[SynthMesh]:
    """A turning textured cylinder (the body) wearing a flaring skirt-like cone (the garment)."""
    bv, bf, buv, buvf = tube([RADIUS, RADIUS], [0.0, TOP], 24, cap=True)
    gv, gf, guv, guvf = tube([0.34, 0.22, 0.17], [0.35, 0.75, 1.05], 32)
    body = torch.stack([_turn(bv, 0.5 * i) for i in range(N)])
    flare = [1.0 + 0.15 * math.sin(1.3 * i) for i in range(N)]
    garment = torch.stack([_turn(gv * torch.tensor([f, 1.0, f]), 0.5 * i) for i, f in enumerate(flare)])
    return [
        SynthMesh("body", "body", body, bf, textures.skin((64, 64), "tan"), buv, buvf),
        SynthMesh("garment", "full_garment", garment, gf, textures.checks((64, 64), period=16), guv, guvf),
    ]


CONFIG = SynthConfig(
    width=64,
    height=64,
    fps=24.0,
    camera=CameraPath("handheld", distance=3.2, height=1.0, fov_y_deg=35.0, seed=1),
    shading=Shading(shadow_samples=2, supersample=1),
    test_fraction=1 / 3,
)
BODY = Body("test-tube", {"radius": torch.tensor([RADIUS])})


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth")
    meshes = scene()
    poses = {
        "turn": torch.arange(N, dtype=torch.float64)[:, None] * 0.5,
        "flare": torch.rand(N, 2, generator=torch.Generator().manual_seed(0), dtype=torch.float64),
    }
    path = synthesize_subject(root / "s", meshes, CONFIG, poses=poses, body=BODY, metadata={"scene": "tube"})
    return path, meshes, poses


def test_round_trip_of_every_field(generated):
    path, meshes, poses = generated
    s = load_subject(path)
    assert len(s) == N and s.fps == 24.0 and s.frames.width == 64 and s.body.model == "test-tube"
    assert s.splits["train"].tolist() == [0, 1, 2, 3] and s.splits["test"].tolist() == [4, 5]
    for k, v in poses.items():
        assert torch.equal(s.poses[k], v)
    for m in meshes:
        assert torch.equal(s.meshes[m.name].verts, m.verts) and torch.equal(s.meshes[m.name].faces, m.faces)
        assert s.meshes[m.name].label == m.label
    assert s.metadata["scene"] == "tube" and s.metadata["generator"] == "monocloth_warp.synth.scene"
    v = s.frames
    assert set(v.labels.unique().tolist()) == {0, 1, 4}
    assert torch.equal(v.masks, v.labels > 0) and torch.equal(v.masks, v.depths > 0)
    assert torch.allclose(v.normals[v.masks].norm(dim=-1), torch.ones(()), atol=1e-3)
    assert (v.images[~v.masks].float().mean(0) - torch.tensor(CONFIG.shading.background) * 255).abs().max() < 1.0
    assert s.channel_sources == {"labels": "ground truth", "normals": "ground truth", "depths": "ground truth"}


def test_depth_and_normals_agree_with_the_geometry(generated):
    path, _, _ = generated
    s = load_subject(path)
    for i in range(N):
        f = s.frame(i)
        body = (f.labels == 1) & (f.depth > 0)
        rows, cols = torch.nonzero(body, as_tuple=True)
        z = f.depth[rows, cols].double()
        pix = torch.stack([cols + 0.5, rows + 0.5, torch.ones_like(z)], dim=1).double()
        cam = (torch.linalg.inv(f.K) @ pix.T).T * z[:, None]
        rot, t = f.viewmat[:3, :3], f.viewmat[:3, 3]
        world = (cam - t) @ rot  # R^T (cam − t)
        radial = world[:, [0, 2]].norm(dim=1)
        side = world[:, 1] < TOP - 1e-3
        assert ((radial[side] - RADIUS).abs() < 4e-3).all()  # a 24-gon of radius 0.15, depth in 0.1 mm
        n_world = f.normal[rows, cols].double() @ rot
        outward = torch.cat([world[:, [0]], torch.zeros_like(z)[:, None], world[:, [2]]], 1) / radial[:, None]
        assert ((n_world[side] * outward[side]).sum(1) > 0.95).all()


def test_novel_views(generated):
    path, _, _ = generated
    s = load_subject(path)
    nv = s.novel_views
    assert nv is not None and len(nv) == 8 and nv.frame_index.tolist() == [4, 4, 4, 4, 5, 5, 5, 5]
    assert nv.names[:2] == ("000004_v00", "000004_v01")
    centres = -(nv.viewmats[:, :3, :3].transpose(1, 2) @ nv.viewmats[:, :3, 3:])[..., 0]
    train_centre = -(s.frames.viewmats[4, :3, :3].T @ s.frames.viewmats[4, :3, 3])
    assert (torch.cdist(centres[:4], centres[:4]) + 10 * torch.eye(4)).min() > 1.0  # spread around the subject
    assert (centres[:4] - train_centre).norm(dim=1).min() > 1.0
    assert all(nv.masks[k].sum() > 50 for k in range(len(nv)))
    assert torch.equal(nv.masks, nv.labels > 0)


def test_deterministic(generated, tmp_path):
    path, meshes, poses = generated
    again = synthesize_subject(tmp_path / "s", meshes, CONFIG, poses=poses, body=BODY, metadata={"scene": "tube"})
    files = sorted(p.relative_to(path) for p in path.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(again) for p in again.rglob("*") if p.is_file())
    for f in files:
        assert (path / f).read_bytes() == (again / f).read_bytes(), f


def test_contact_sheet(generated, tmp_path):
    s = load_subject(generated[0])
    sheet = contact_sheet(s, frames=[0, 3], path=tmp_path / "sheet.png")
    assert sheet.shape == (4 * 64, 5 * 64, 3) and (tmp_path / "sheet.png").is_file()


def test_painted_labels_and_meshes_saved_but_not_rendered(tmp_path):
    """A label texture paints the lower half of the body as a garment; a ground-truth-only mesh (the
    body's faces under it) is written but never seen, and the subject's views are as without it."""
    body = scene()[0]
    config = SynthConfig(width=48, height=48, camera=CONFIG.camera, shading=Shading(shadow_samples=0))
    labels = torch.ones(32, 32, dtype=torch.uint8)
    labels[16:] = 3  # v < 0.5: the lower half of the tube's side (its UVs run up it)
    painted = SynthMesh(
        "body", "body", body.verts, body.faces, body.texture, body.uvs, body.uv_faces, label_texture=labels
    )
    lower = body.verts[0, :, 1] < 0.5 * TOP
    under = body.faces[lower[body.faces].all(1)]
    hidden = SynthMesh("trousers", "lower_garment", body.verts, under, render=False)
    path = synthesize_subject(tmp_path / "p", [painted, hidden], config, poses={}, body=BODY)
    s = load_subject(path)
    assert set(s.meshes) == {"body", "trousers"} and s.meshes["trousers"].label == "lower_garment"
    assert torch.equal(s.meshes["trousers"].faces, under)
    plain = load_subject(synthesize_subject(tmp_path / "q", [body], config, poses={}, body=BODY))
    assert torch.equal(s.frames.images, plain.frames.images) and torch.equal(s.frames.masks, plain.frames.masks)
    v = s.frames
    assert set(v.labels.unique().tolist()) == {0, 1, 3} and torch.equal(v.masks, v.labels > 0)
    rows = torch.arange(48)[:, None].expand(48, 48)
    assert rows[v.labels[0] == 3].float().mean() > rows[v.labels[0] == 1].float().mean() + 5  # below, in the image
    with pytest.raises(ValueError, match=r"label_texture: values \[9\] are not in the label map"):
        bad = SynthMesh("body", "body", body.verts, body.faces, uvs=body.uvs, uv_faces=body.uv_faces,
                        label_texture=torch.full((2, 2), 9))  # fmt: skip
        synthesize_subject(tmp_path / "x", [bad], config, poses={}, body=BODY)
    with pytest.raises(ValueError, match="at least one mesh to render"):
        synthesize_subject(tmp_path / "x", [hidden], config, poses={}, body=BODY)


def test_split_helper_and_bad_inputs(tmp_path):
    assert held_out_frames(10, 0.2, "tail") == [8, 9] and held_out_frames(10, 0.2, "interleaved") == [2, 7]
    assert held_out_frames(10, 0.0) == []
    meshes = scene()
    with pytest.raises(ValueError, match="not in the label map"):
        cape = SynthMesh("m", "cape", meshes[0].verts, meshes[0].faces)
        synthesize_subject(tmp_path / "x", [cape], CONFIG, poses={}, body=BODY)
    with pytest.raises(ValueError, match=r"expected \[6, V, 3\]"):
        short = SynthMesh("g", "body", meshes[1].verts[:3], meshes[1].faces)
        synthesize_subject(tmp_path / "x", [meshes[0], short], CONFIG, poses={}, body=BODY)
    assert not (tmp_path / "x").exists()
    np.testing.assert_raises(ValueError, SynthConfig, split="random")

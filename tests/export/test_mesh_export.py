"""Meshes to .ply/.obj: read back with trimesh in the same vertex order, colours, submeshes."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from monocloth_warp.export import submesh, write_mesh


def _mesh(device="cpu"):
    box = trimesh.creation.box(extents=(1.0, 2.0, 3.0))
    verts = torch.tensor(box.vertices, dtype=torch.float32, device=device)
    faces = torch.tensor(box.faces, dtype=torch.int64, device=device)
    return torch.cat([verts, verts[:1]]), faces  # a duplicate vertex trimesh would merge if it processed


@pytest.mark.parametrize("suffix", [".ply", ".obj"])
def test_round_trip_keeps_vertex_order_and_colors(tmp_path, suffix, device, gen):
    verts, faces = _mesh(device)
    colors = torch.rand(len(verts), 3, generator=gen).to(device)
    path = tmp_path / "meshes" / f"body{suffix}"
    write_mesh(path, verts, faces, colors)
    back = trimesh.load(path, process=False, maintain_order=True)
    assert np.allclose(back.vertices, verts.cpu().numpy(), atol=1e-6)
    assert np.array_equal(back.faces, faces.cpu().numpy())
    rgb = back.visual.vertex_colors[:, :3].astype(np.int64)
    assert np.abs(rgb - np.round(colors.cpu().numpy() * 255)).max() <= 1


def test_without_colors_and_uint8_colors(tmp_path):
    verts, faces = _mesh()
    write_mesh(tmp_path / "plain.obj", verts, faces)
    vertex_lines = [line.split() for line in (tmp_path / "plain.obj").read_text().splitlines() if line[:2] == "v "]
    assert len(vertex_lines) == 9 and all(len(tokens) == 4 for tokens in vertex_lines)  # no colour columns
    rgba = np.tile(np.array([[10, 20, 30, 255]], np.uint8), (len(verts), 1))
    write_mesh(tmp_path / "c.ply", verts, faces.int(), rgba)
    back = trimesh.load(tmp_path / "c.ply", process=False)
    assert (back.visual.vertex_colors == rgba).all()


def test_bad_arguments(tmp_path):
    verts, faces = _mesh()
    with pytest.raises(ValueError, match=r"expected a \.ply or \.obj file name"):
        write_mesh(tmp_path / "m.stl", verts, faces)
    with pytest.raises(ValueError, match=r"faces: expected indices in \[0, 9\)"):
        write_mesh(tmp_path / "m.ply", verts, faces + 5)
    with pytest.raises(ValueError, match=r"colors: expected \[9, 3\]"):
        write_mesh(tmp_path / "m.ply", verts, faces, torch.rand(8, 3))
    with pytest.raises(ValueError, match=r"colors: expected float colours in \[0, 1\]"):
        write_mesh(tmp_path / "m.ply", verts, faces, torch.rand(9, 3) + 1)
    assert list(tmp_path.iterdir()) == []


def test_submesh(device):
    verts = torch.arange(15, dtype=torch.float32, device=device).reshape(5, 3)
    faces = torch.tensor([[0, 1, 2], [1, 3, 2], [2, 3, 4]], device=device)
    keep = torch.tensor([False, True, True, True, True], device=device)
    sub_verts, sub_faces, index = submesh(verts, faces, keep)
    assert index.tolist() == [1, 2, 3, 4] and torch.equal(sub_verts, verts[1:])
    assert sub_faces.tolist() == [[0, 2, 1], [1, 2, 3]] and sub_faces.dtype == faces.dtype
    assert torch.equal(sub_verts[sub_faces], verts[faces[1:]])  # the same triangles
    with pytest.raises(ValueError, match=r"keep: expected a bool tensor of shape \[5\]"):
        submesh(verts, faces, keep.int())

"""Avatar export, read back with independent readers (plyfile for the 3DGS layout, trimesh for meshes)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from plyfile import PlyData

from monocloth_warp.avatar.animate import pose_frame, pose_from_spec
from monocloth_warp.avatar.io import load_avatar
from monocloth_warp.export import property_names, submesh
from monocloth_warp.export.avatar import canonical_gaussians, write_frame
from monocloth_warp.kernels.sh import C0


@pytest.fixture
def avatar(tiny_avatar_path):
    return load_avatar(tiny_avatar_path)[0]


def columns(path, *names) -> np.ndarray:
    vertex = PlyData.read(str(path))["vertex"]
    return np.stack([np.asarray(vertex[n], np.float64) for n in names], axis=1)


def test_canonical_export_is_the_inria_layout_of_the_avatar(avatar, anny_star, tmp_path):
    tpl = anny_star.template
    paths = write_frame(tmp_path, "canonical", canonical_gaussians(avatar), avatar, tpl.verts, tpl.faces)
    assert [p.name for p in paths] == [
        "canonical_gaussians.ply", "canonical_cloth.ply", "canonical_body.ply", "canonical_body_model.ply",
    ]  # fmt: skip
    ply = PlyData.read(str(paths[0]))
    vertex = ply["vertex"]
    assert [p.name for p in vertex.properties] == property_names(3) and vertex.count == avatar.num_gaussians
    assert all(p.val_dtype in ("f4", "float32", "float") for p in vertex.properties)
    with torch.no_grad():
        means = avatar.canonical_positions().double().numpy()
        log_scale = avatar.log_scale.expand(-1, 3).double().numpy()
        opacity = avatar.opacity.double().numpy()
        rgb = torch.sigmoid(avatar.color).double().numpy()
        quats = torch.nn.functional.normalize(avatar.rotation, dim=-1).double().numpy()
    np.testing.assert_allclose(columns(paths[0], "x", "y", "z"), means, atol=1e-6)
    np.testing.assert_allclose(columns(paths[0], "scale_0", "scale_1", "scale_2"), log_scale, atol=1e-5)
    np.testing.assert_allclose(columns(paths[0], "opacity")[:, 0], opacity, atol=1e-4)  # the logit itself
    np.testing.assert_allclose(columns(paths[0], "rot_0", "rot_1", "rot_2", "rot_3"), quats, atol=1e-6)
    np.testing.assert_allclose(0.5 + C0 * columns(paths[0], "f_dc_0", "f_dc_1", "f_dc_2"), rgb, atol=1e-5)
    np.testing.assert_array_equal(columns(paths[0], "nx", "ny", "nz"), 0)
    np.testing.assert_array_equal(columns(paths[0], *(f"f_rest_{i}" for i in range(45))), 0)  # degree-0 colours
    small = write_frame(tmp_path, "small", canonical_gaussians(avatar), avatar, tpl.verts, tpl.faces, sh_degree=0)
    assert [p.name for p in PlyData.read(str(small[0]))["vertex"].properties] == property_names(0)
    np.testing.assert_array_equal(columns(small[0], *property_names(0)), columns(paths[0], *property_names(0)))
    with pytest.raises(ValueError, match="sh_degree"):
        write_frame(tmp_path, "bad", canonical_gaussians(avatar), avatar, tpl.verts, tpl.faces, sh_degree=4)
    assert not list(tmp_path.glob("bad_*"))


def read_obj(path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vertices, RGB colours (the ``v x y z r g b`` extension) and faces of an OBJ, parsed by hand."""
    verts, faces = [], []
    for line in path.read_text().splitlines():
        if line.startswith("v "):
            verts.append([float(x) for x in line.split()[1:]])
        elif line.startswith("f "):
            faces.append([int(x.split("/")[0]) - 1 for x in line.split()[1:]])
    verts = np.array(verts)
    return verts[:, :3], verts[:, 3:6], np.array(faces)


@pytest.mark.parametrize("mesh_format", ["ply", "obj"])
def test_meshes_are_the_cloth_and_body_gaussians_on_the_template(avatar, anny_star, tmp_path, mesh_format):
    """Read back with plyfile (.ply) or parsed by hand (.obj)."""
    tpl = anny_star.template
    paths = write_frame(tmp_path, "c", canonical_gaussians(avatar), avatar, tpl.verts, tpl.faces, mesh_format)
    assert all(p.suffix == f".{mesh_format}" for p in paths[1:])
    means = avatar.canonical_positions().detach()
    for path, keep in ((paths[1], avatar.cloth), (paths[2], ~avatar.cloth), (paths[3], None)):
        if keep is None:  # the body model's own surface
            verts, faces, colors = tpl.verts, tpl.faces, None
        else:
            verts, faces, index = submesh(means, avatar.t_faces, keep)
            colors = torch.sigmoid(avatar.color[index]).detach().numpy()
        if mesh_format == "ply":
            ply = PlyData.read(str(path))
            got_verts = np.stack([ply["vertex"][k] for k in "xyz"], 1)
            got_faces = np.stack(ply["face"]["vertex_indices"])
            has_colors = "red" in {p.name for p in ply["vertex"].properties}
            assert has_colors == (colors is not None)
            got_colors = np.stack([ply["vertex"][k] for k in ("red", "green", "blue")], 1) / 255 if has_colors else None
        else:
            got_verts, got_colors, got_faces = read_obj(path)
            got_colors = got_colors if colors is not None else None
        np.testing.assert_allclose(got_verts, verts.numpy(), atol=1e-6)
        np.testing.assert_array_equal(got_faces, faces.numpy())
        if colors is not None:
            np.testing.assert_allclose(got_colors, colors, atol=1 / 255)


def test_posed_export_holds_the_driven_frame(avatar, anny_star, tmp_path, device):
    avatar, anny_star = avatar.to(device), anny_star.to(device)
    motion, frame = pose_from_spec("builtin:jumping_jacks:20", anny_star)
    driven = pose_frame(avatar, anny_star, motion, frame, 6)
    g = driven.gaussians
    paths = write_frame(tmp_path, "pose", g, avatar, driven.body_verts[0], anny_star.template.faces)
    np.testing.assert_allclose(columns(paths[0], "x", "y", "z"), g.means.double().cpu().numpy(), atol=1e-6)
    q = columns(paths[0], "rot_0", "rot_1", "rot_2", "rot_3")
    expected = torch.nn.functional.normalize(g.quats, dim=-1).double().cpu().numpy()
    np.testing.assert_allclose(np.abs((q * expected).sum(1)), 1.0, atol=1e-5)  # q and −q are one rotation
    np.testing.assert_allclose(
        np.exp(columns(paths[0], "scale_0", "scale_1", "scale_2")), g.scales.double().cpu().numpy(), rtol=1e-5
    )
    body = PlyData.read(str(paths[3]))
    np.testing.assert_allclose(
        np.stack([body["vertex"][k] for k in "xyz"], 1), driven.body_verts[0].cpu().numpy(), atol=1e-5
    )
    with pytest.raises(ValueError, match="mesh_format"):
        write_frame(tmp_path, "x", g, avatar, driven.body_verts[0], anny_star.template.faces, "stl")

"""Clothing transfer between avatars on one template: binding in local frames, penetration resolution."""

from __future__ import annotations

import pytest
import roma
import torch
import trimesh

from monocloth_warp.avatar.cloth_binding import (
    TransferConfig,
    bind_cloth,
    cloth_faces,
    reference_neighbours,
    resolve_penetrations,
    transfer_cloth,
    vertex_frames,
    vertex_normals,
)
from monocloth_warp.kernels import body_signed_distance

MARGIN = TransferConfig().margin


def sphere(subdivisions: int = 3, dtype=torch.float64, device="cpu"):
    mesh = trimesh.creation.icosphere(subdivisions=subdivisions)
    verts = torch.as_tensor(mesh.vertices, dtype=dtype, device=device)
    return verts, torch.as_tensor(mesh.faces, dtype=torch.int64, device=device)


def edge_lengths(points: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    p = points[faces]
    return (p - p.roll(1, dims=1)).norm(dim=-1).flatten()


# ----------------------------------------------------------------------------------- surface frames


def test_vertex_frames_are_right_handed_with_outward_normals(device, dtype):
    verts, faces = sphere(2, dtype, device)
    frames = vertex_frames(verts, faces)
    eye = torch.eye(3, dtype=dtype, device=device).expand_as(frames)
    torch.testing.assert_close(frames.transpose(-1, -2) @ frames, eye)
    torch.testing.assert_close(torch.linalg.det(frames), torch.ones(len(verts), dtype=dtype, device=device))
    radial = verts / verts.norm(dim=-1, keepdim=True)
    assert float((frames[:, :, 0] * radial).sum(-1).min()) > 0.999
    torch.testing.assert_close(frames[:, :, 0], vertex_normals(verts, faces))


def test_reference_neighbours_share_a_face_and_skip_loose_vertices():
    faces = torch.tensor([[0, 1, 2], [2, 1, 3], [4, 2, 3]])
    assert reference_neighbours(faces, 6).tolist() == [1, 2, 0, 2, 2, -1]


def test_cloth_faces_keep_whole_faces_renumbered():
    faces = torch.tensor([[0, 1, 2], [2, 1, 3], [4, 2, 3], [4, 5, 3]])
    mask = torch.tensor([False, True, True, True, True, False])
    assert cloth_faces(faces, mask).tolist() == [[1, 0, 2], [3, 1, 2]]


# ----------------------------------------------------------------------------------- binding


@pytest.mark.parametrize("scaling", ["none", "normal", "all"])
def test_binding_follows_a_similarity_of_the_template(device, scaling):
    """B = s·R·A + t: offsets turn with the surface; their length follows the chosen scaling."""
    gen = torch.Generator().manual_seed(5)
    verts_a, faces = sphere(2, torch.float64, device)
    rotation = roma.rotvec_to_rotmat(torch.tensor([0.3, -1.1, 0.7], dtype=torch.float64)).to(device)
    shift = torch.tensor([0.2, -0.1, 0.4], dtype=torch.float64, device=device)
    scale = 1.3
    verts_b = scale * verts_a @ rotation.T + shift
    offsets = (0.05 * torch.randn(len(verts_a), 3, generator=gen, dtype=torch.float64)).to(device)
    mask = (torch.rand(len(verts_a), generator=gen) < 0.6).to(device)
    bound = bind_cloth(verts_a, verts_b, faces, verts_a + offsets, mask, scaling)
    normals = vertex_normals(verts_a, faces)[mask]
    offset = offsets[mask]
    along = (offset * normals).sum(-1, keepdim=True) * normals
    expected_offset = {"none": offset, "normal": offset + (scale - 1) * along, "all": scale * offset}[scaling]
    torch.testing.assert_close(bound, verts_b[mask] + expected_offset @ rotation.T)


def test_binding_rejects_bad_inputs():
    verts, faces = sphere(1)
    mask = torch.ones(len(verts), dtype=torch.bool)
    with pytest.raises(ValueError, match=r"verts_b: expected shape \[N, 3\] with N=42"):
        bind_cloth(verts, verts[:-1], faces, verts, mask)
    with pytest.raises(ValueError, match=r"positions_a: expected shape \[N, 3\]"):
        bind_cloth(verts, verts, faces, verts[:, :2], mask)
    with pytest.raises(TypeError, match="cloth_mask: expected a bool tensor"):
        bind_cloth(verts, verts, faces, verts, mask.long())
    with pytest.raises(ValueError, match=r"cloth_mask: expected shape \[N\] with N=42"):
        bind_cloth(verts, verts, faces, verts, mask[:-1])
    with pytest.raises(ValueError, match="selects no Gaussian"):
        bind_cloth(verts, verts, faces, verts, torch.zeros_like(mask))
    with pytest.raises(ValueError, match=r"faces: expected indices in \[0, 42\)"):
        bind_cloth(verts, verts, faces + 1, verts, mask)
    with pytest.raises(TypeError, match="verts_b: expected dtype float64 like verts_a"):
        bind_cloth(verts, verts.float(), faces, verts, mask)
    with pytest.raises(ValueError, match="lie in no face"):
        loose = torch.cat([verts, torch.zeros(1, 3, dtype=verts.dtype)])
        bind_cloth(loose, loose, faces, loose, torch.ones(len(loose), dtype=torch.bool))
    with pytest.raises(ValueError, match="offset_scaling"):
        bind_cloth(verts, verts, faces, verts, mask, "tangent")
    with pytest.raises(ValueError, match="positions_a: expected finite"):
        bind_cloth(verts, verts, faces, verts * float("nan"), mask)
    for field, value in (("margin", 0.0), ("steps", -1), ("lr", 0.0), ("bending_weight", -1.0)):
        with pytest.raises(ValueError, match=field):
            TransferConfig(**{field: value})


# ----------------------------------------------------------------------------------- resolution


def test_resolution_lifts_a_sunken_sphere_evenly(device, dtype):
    """Cloth 1 cm inside a unit sphere ends up just beyond the margin everywhere, stretched evenly."""
    body, body_faces = sphere(3, dtype, device)
    cloth = 0.99 * body
    positions, report = resolve_penetrations(cloth, body_faces, body, body_faces)
    assert report.inside_before == 1.0 and report.max_depth_before == pytest.approx(0.01, rel=0.05)
    assert report.inside_after == 0.0 and report.max_depth_after == 0.0 and report.within_margin_after == 0.0
    assert report.steps == TransferConfig().steps
    dist = body_signed_distance(positions, body, body_faces)
    assert float(dist.min()) >= MARGIN and float(dist.max()) < 2.5 * MARGIN
    ratio = edge_lengths(positions, body_faces) / edge_lengths(cloth, body_faces)
    assert float((ratio - ratio.median()).abs().max()) < 0.01, "the garment should grow evenly"


def test_resolution_without_faces_frees_the_points(device):
    body, body_faces = sphere(2, torch.float32, device)
    gen = torch.Generator().manual_seed(2)
    cloth = body * (0.97 + 0.05 * torch.rand(len(body), 1, generator=gen)).to(device)
    no_faces = torch.zeros((0, 3), dtype=torch.int64, device=device)
    positions, report = resolve_penetrations(cloth, no_faces, body, body_faces)
    assert report.inside_before > 0.3 and report.inside_after == 0.0 and report.within_margin_after == 0.0
    assert float(body_signed_distance(positions, body, body_faces).min()) >= MARGIN


def test_resolution_does_nothing_when_the_cloth_is_clear(device):
    body, body_faces = sphere(2, torch.float64, device)
    cloth = 1.02 * body
    positions, report = resolve_penetrations(cloth, body_faces, body, body_faces)
    assert report.steps == 0 and report.projected == 0 and report.max_displacement == 0.0
    assert torch.equal(positions, cloth)


def test_resolution_rejects_bad_inputs():
    body, body_faces = sphere(1)
    with pytest.raises(ValueError, match=r"faces: expected indices in \[0, 10\)"):
        resolve_penetrations(body[:10], body_faces, body, body_faces)
    with pytest.raises(ValueError, match=r"positions: expected a 2-D tensor"):
        resolve_penetrations(body[None], body_faces, body, body_faces)
    with pytest.raises(TypeError, match="body_verts: expected dtype float64"):
        resolve_penetrations(body, body_faces, body.float(), body_faces)


# ----------------------------------------------------------------------------------- Anny


@pytest.fixture(scope="module")
def anny(anny_star):
    return anny_star


def torso_garment(body, gen: torch.Generator):
    """A tight top (torso, shoulders, upper arms) on the base template: 6 mm off the skin with smooth
    bumps of ±8 mm, so that a few patches sit inside the body as fitted Gaussians sometimes do."""
    tpl = body.template
    bones = ["root", "pelvis.L", "pelvis.R", "neck01", *(f"spine0{k}" for k in range(1, 6))]
    bones += [f"{b}.{s}" for b in ("clavicle", "shoulder01", "upperarm01", "upperarm02") for s in "LR"]
    mask = tpl.bone_region([body.joint_index(b) for b in bones]) & tpl.part_mask("body")
    centres = tpl.verts[mask][torch.randperm(int(mask.sum()), generator=gen)[:12].to(tpl.verts.device)]
    heights = (0.016 * (torch.rand(12, generator=gen) - 0.5)).to(tpl.verts.device)
    bumps = torch.exp(-(tpl.verts[:, None] - centres[None]).square().sum(-1) / (2 * 0.06**2))
    offset = 0.006 + (heights * bumps).sum(1)
    return tpl.verts + offset[:, None] * vertex_normals(tpl.verts, tpl.faces), mask


def test_transfer_onto_a_heavier_taller_body(anny, device):
    anny = anny.to(device)
    gen = torch.Generator().manual_seed(0)
    positions_a, mask = torso_garment(anny, gen)
    verts_a, faces = anny.template.verts, anny.template.faces
    verts_b = anny.canonical_verts(anny.shape_from_named({"weight": 0.9, "height": 0.8}))[0]
    result = transfer_cloth(verts_a, verts_b, faces, positions_a, mask, verts_b, faces)
    report = result.report

    # Direct binding already avoids most of what copying A's positions would do to B.
    copied = body_signed_distance(positions_a[mask], verts_b, faces)
    inside_a = body_signed_distance(positions_a[mask], verts_a, faces) < 0
    assert float((copied < 0).double().mean()) > 0.3
    assert report.inside_before <= float(inside_a.double().mean()) + 0.01
    # The fitted garment's patches inside the skin are pushed out, by the margin.
    assert report.inside_before > 0.02 and report.max_depth_before > 0.002
    dist = body_signed_distance(result.positions, verts_b, faces)
    assert float(dist.min()) >= 0.0 and report.inside_after == 0.0 and report.max_depth_after == 0.0
    assert float((dist < MARGIN).double().mean()) == report.within_margin_after < 0.005
    assert report.within_margin_before > 0.2
    assert report.max_displacement < 0.015
    torch.testing.assert_close(result.offsets, result.positions - verts_b[mask])
    assert result.indices.tolist() == torch.nonzero(mask).flatten().tolist()
    assert result.positions.device == verts_a.device

    # Bounded stretch: the garment's edges change about as much as the body's under them.
    garment = cloth_faces(faces, mask)
    cloth_ratio = edge_lengths(result.positions, garment) / edge_lengths(positions_a[mask], garment)
    body_ratio = edge_lengths(verts_b[mask], garment) / edge_lengths(verts_a[mask], garment)
    deviation = (cloth_ratio - body_ratio).abs()
    assert float(deviation.median()) < 0.02 and float(deviation.quantile(0.99)) < 0.15, deviation.quantile(0.99)
    strain = (edge_lengths(result.positions, garment) / edge_lengths(result.bound, garment) - 1).abs()
    assert float(strain.quantile(0.99)) < 0.15 and float(strain.median()) < 0.01
    # Away from the skin the resolution leaves the garment about where it was.
    far = body_signed_distance(result.bound, verts_b, faces) > 1.5 * MARGIN
    assert int(far.sum()) > 100
    assert float((result.positions - result.bound)[far].norm(dim=-1).max()) < 1.5e-3


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64], ids=["f32", "f64"])
def test_identity_transfer_leaves_the_garment_unchanged(anny, dtype):
    gen = torch.Generator().manual_seed(1)
    verts, faces = anny.template.verts.to(dtype), anny.template.faces
    positions = verts + 0.012 * vertex_normals(verts, faces)
    _, mask = torso_garment(anny, gen)
    # Keep the points that clear the body by the margin (a few at the armpits do not).
    mask &= body_signed_distance(positions, verts, faces) > MARGIN
    result = transfer_cloth(verts, verts, faces, positions, mask, verts, faces)
    assert result.report.steps == 0 and result.report.projected == 0
    tolerance = 1e-6 if dtype == torch.float32 else 1e-14
    assert float((result.positions - positions[mask]).abs().max()) < tolerance

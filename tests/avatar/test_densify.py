"""Mesh refinement of the avatar: edge splits and their undoing keep a valid mesh and bound Gaussians."""

from __future__ import annotations

import pytest
import torch
from test_model import SMALL

from monocloth_warp.avatar import GaussianAvatar, render
from monocloth_warp.avatar.densify import collapse_rows, collapsible, independent_edges, split_edges
from monocloth_warp.avatar.io import avatar_file, load_avatar, save_avatar
from monocloth_warp.kernels import edges_from_faces


@pytest.fixture
def avatar(template):
    torch.manual_seed(0)
    av = GaussianAvatar(template, SMALL)
    with torch.no_grad():  # distinct attributes, so interpolation is visible
        av.offset.normal_(0, 1e-3)
        av.color.normal_()
        av.log_scale.add_(0.1 * torch.randn_like(av.log_scale))
        av.opacity.normal_(2.0, 0.5)
    return av


def chosen_edges(av: GaussianAvatar, count: int, seed: int = 0) -> torch.Tensor:
    score = torch.rand(av.t_edges.shape[0], generator=torch.Generator().manual_seed(seed))
    picked = torch.nonzero(independent_edges(av.t_faces, av.t_edges, score))[:, 0]
    return av.t_edges[picked[:count]]


def assert_valid_mesh(av: GaussianAvatar) -> None:
    f = av.t_faces
    assert f.min() >= 0 and f.max() < av.num_gaussians
    assert bool(((f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])).all()), "degenerate face"
    # The stored graph is exactly the faces' edges, each once.
    assert torch.equal(av.t_edges.sort(1).values.unique(dim=0), edges_from_faces(f))
    assert av.t_edges.shape[0] == edges_from_faces(f).shape[0], "duplicate edges"
    # Conforming and manifold as the template is: each undirected edge in at most two faces, and two
    # faces on an edge traverse it in opposite directions (consistent orientation).
    directed = torch.cat([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    assert directed.unique(dim=0).shape[0] == directed.shape[0], "a directed edge twice: flipped or duplicate face"
    used = torch.zeros(av.num_gaussians, dtype=torch.bool)
    used[f.reshape(-1)] = True
    assert bool(used.all()), "a Gaussian on no face"


def canonical_faces(faces: torch.Tensor) -> set[tuple[int, ...]]:
    """Each face as a tuple starting at its smallest vertex (orientation kept)."""
    return {tuple(f.roll(-int(f.argmin()), 0).tolist()) for f in faces}


def test_independent_edges_take_one_edge_per_face(avatar):
    score = torch.rand(avatar.t_edges.shape[0], generator=torch.Generator().manual_seed(1))
    score[::3] = -torch.inf
    chosen = independent_edges(avatar.t_faces, avatar.t_edges, score)
    assert chosen.any() and not chosen[::3].any()
    stride = avatar.num_gaussians
    keys = avatar.t_edges[chosen, 0] * stride + avatar.t_edges[chosen, 1]
    f = avatar.t_faces
    face_keys = torch.minimum(f, f.roll(-1, 1)) * stride + torch.maximum(f, f.roll(-1, 1))
    assert int(torch.isin(face_keys, keys).sum(1).max()) == 1


def test_split_keeps_a_valid_mesh_and_interpolates_the_rows(avatar):
    n, faces = avatar.num_gaussians, avatar.t_faces.shape[0]
    before = {k: v.detach().clone() for k, v in avatar.state_dict().items()}
    edges = chosen_edges(avatar, 200)
    parents = split_edges(avatar, edges)
    assert torch.equal(parents, edges)
    assert avatar.num_gaussians == n + 200 and all(
        getattr(avatar, name).shape[0] == n + 200 for name in ("offset", "color", "log_scale", "t_verts", "cloth")
    )
    assert_valid_mesh(avatar)
    stride = n
    old_keys = before["t_edges"][:, 0] * stride + before["t_edges"][:, 1]
    incident = torch.isin(
        torch.minimum(before["t_faces"], before["t_faces"].roll(-1, 1)) * stride
        + torch.maximum(before["t_faces"], before["t_faces"].roll(-1, 1)),
        edges[:, 0] * stride + edges[:, 1],
    ).any(1)
    assert avatar.t_faces.shape[0] == faces + int(incident.sum())
    assert int(torch.isin(old_keys, edges[:, 0] * stride + edges[:, 1]).sum()) == 200
    new = torch.arange(n, n + 200)
    a, b = edges[:, 0], edges[:, 1]
    # The new Gaussian lies on its parents' edge (so on their faces), halfway, and is skinned by them.
    torch.testing.assert_close(avatar.t_verts[new], 0.5 * (before["t_verts"][a] + before["t_verts"][b]))
    torch.testing.assert_close(avatar.t_skin_weights[new].sum(1), torch.ones(200))
    parent_bones = torch.cat([before["t_skin_indices"][a], before["t_skin_indices"][b]], 1)
    used = avatar.t_skin_weights[new] > 0
    assert bool((avatar.t_skin_indices[new][..., None] == parent_bones[:, None]).any(-1)[used].all())
    torch.testing.assert_close(avatar.color.detach()[new], 0.5 * (before["color"][a] + before["color"][b]))
    shrunk = torch.unique(edges)
    assert bool((avatar.log_scale.detach()[shrunk] < before["log_scale"][shrunk]).all())
    untouched = torch.ones(n, dtype=torch.bool)
    untouched[shrunk] = False
    assert torch.equal(avatar.log_scale.detach()[:n][untouched], before["log_scale"][untouched])
    # Each new vertex sits in the faces split from its edge's faces: its neighbours are its parents and
    # the faces' third vertices.
    assert bool(collapsible(avatar.t_faces, new, parents).all())


def test_split_renders_nearly_the_same(anny_star, avatar):
    bt, _ = anny_star.forward(anny_star.canonical_pose[None])
    size = 96
    K = torch.tensor([[1.3 * size, 0.0, size / 2], [0.0, 1.3 * size, size / 2], [0.0, 0.0, 1.0]])[None]
    view = torch.eye(4)
    view[:3, :3] = torch.diag(torch.tensor([1.0, -1.0, -1.0]))
    view[:3, 3] = torch.tensor([0.0, 0.2, 2.6])
    bg = torch.ones(3)
    with torch.no_grad():
        before = render(avatar.posed(bt), view[None], K, size, size, bg)
        split_edges(avatar, chosen_edges(avatar, 2000))
        after = render(avatar.posed(bt), view[None], K, size, size, bg)
    person = before.alpha[0, ..., 0] > 0.5
    error = (after.rgb - before.rgb).abs()[0][person].mean()
    # (The shrink factor 0.8 is where this is smallest: 0.0025 here; 0.6 and 1.0 give 0.0035 and 0.0039.)
    assert error < 0.004, f"mean colour change on the person {error:.4f}"
    assert (after.alpha - before.alpha).abs().mean() < 0.001


def test_collapse_undoes_splits_exactly(avatar):
    faces, edges = avatar.t_faces.clone(), avatar.t_edges.clone()
    n = avatar.num_gaussians
    verts = avatar.t_verts.clone()
    parents = split_edges(avatar, chosen_edges(avatar, 300))
    rows = torch.arange(n, n + 300)
    keep = collapse_rows(avatar, rows, parents)
    assert torch.equal(keep, torch.arange(n)) and avatar.num_gaussians == n
    assert_valid_mesh(avatar)
    assert canonical_faces(avatar.t_faces) == canonical_faces(faces)
    assert torch.equal(avatar.t_edges.unique(dim=0), edges.unique(dim=0))
    torch.testing.assert_close(avatar.t_verts, verts)


def test_a_row_split_again_next_to_it_is_not_collapsible(avatar):
    n = avatar.num_gaussians
    parents = split_edges(avatar, chosen_edges(avatar, 50))
    new = torch.arange(n, n + 50)
    # Split the edges from each new vertex's first parent to a third vertex: the face then holds the
    # new vertex without either parent.
    f = avatar.t_faces
    face = torch.nonzero((f == new[0]).any(1) & (f == parents[0, 0]).any(1))[0, 0]
    third = next(v for v in f[face].tolist() if v not in (int(new[0]), int(parents[0, 0])))
    edge = torch.tensor([[min(third, int(parents[0, 0])), max(third, int(parents[0, 0]))]])
    split_edges(avatar, edge)
    ok = collapsible(avatar.t_faces, new, parents)
    assert not bool(ok[0]) and bool(ok[1:].any())
    assert_valid_mesh(avatar)


def test_densified_cloth_is_in_the_cloth_graph(avatar):
    cloth = avatar.t_parts == 0
    cloth &= avatar.t_verts[:, 1] > avatar.t_verts[:, 1].median()
    avatar.set_cloth(cloth)
    n = avatar.num_gaussians
    edges = chosen_edges(avatar, 400)
    split_edges(avatar, edges)
    new = torch.arange(n, n + 400)
    expect = cloth[edges[:, 0]] & cloth[edges[:, 1]]
    assert torch.equal(avatar.cloth[new], expect) and expect.any() and not expect.all()
    index = torch.full((avatar.num_gaussians,), -1)
    index[avatar.cloth] = torch.arange(int(avatar.cloth.sum()))
    e = avatar.t_edges
    inside = avatar.cloth[e].all(1)
    assert torch.equal(avatar.cloth_edges, index[e[inside]])
    assert torch.equal(avatar.cloth_index, torch.nonzero(avatar.cloth)[:, 0])
    assert avatar.cloth_faces.max() < int(avatar.cloth.sum())


def test_densified_avatar_saves_and_loads(avatar, tmp_path):
    split_edges(avatar, chosen_edges(avatar, 100))
    save_avatar(tmp_path / "a.pt", avatar_file(avatar, "anny", {}, {"name": "x", "fps": 30.0}))
    loaded, _ = load_avatar(tmp_path / "a.pt")
    assert loaded.num_gaussians == avatar.num_gaussians
    for (k, a), (_, b) in zip(avatar.state_dict().items(), loaded.state_dict().items(), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0, msg=lambda m, k=k: f"{k}: {m}")


def test_split_refuses_two_edges_of_one_face(avatar):
    f = avatar.t_faces[0]
    edges = torch.stack([f[[0, 1]].sort().values, f[[1, 2]].sort().values])
    with pytest.raises(ValueError, match="two edges of one face"):
        split_edges(avatar, edges)

"""The shading model: shapes, gradients, ambient-only cases, shadows built by hand, the light estimate,
and avatars with a light (posed colours, files)."""

from __future__ import annotations

import math

import pytest
import torch

from monocloth_warp.avatar import AvatarConfig, GaussianAvatar, template_from_body
from monocloth_warp.avatar.closim import CloSimConfig
from monocloth_warp.avatar.io import avatar_file, load_avatar, save_avatar
from monocloth_warp.avatar.shading import Shading, ShadingConfig, estimate_light, occluder_faces
from monocloth_warp.avatar.template import AvatarTemplate

LAMBERT = ShadingConfig(model="lambert")


def _two_sheets() -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """A 3×3 grid of points at z = 0 ("body") under a larger grid at z = 0.5 ("cloth"), both facing +z,
    with one triangle joining the two; returns ``means [18, 3]``, ``faces``, ``cloth [18]``."""
    ys, xs = torch.meshgrid(torch.arange(3.0), torch.arange(3.0), indexing="ij")
    grid = torch.stack([xs, ys, torch.zeros_like(xs)], -1).reshape(-1, 3)
    lower = 0.1 * grid + torch.tensor([0.05, 0.05, 0.0])
    upper = 0.2 * grid + torch.tensor([-0.05, -0.05, 0.5])
    quads = [(r * 3 + c, r * 3 + c + 1, r * 3 + c + 4, r * 3 + c + 3) for r in range(2) for c in range(2)]
    faces = [[a, b, c] for a, b, c, _ in quads] + [[a, c, d] for a, _, c, d in quads]
    faces = torch.tensor(faces)
    joined = torch.tensor([[0, 1, 9]])
    cloth = torch.arange(18) >= 9
    return torch.cat([lower, upper]), torch.cat([faces, faces + 9, joined]), cloth


def _shading(direction=(0.0, 0.0, 1.0), ambient: float = 0.3, **options) -> Shading:
    shading = Shading(ShadingConfig(model="lambert", **options))
    shading.set_light(torch.tensor(direction), ambient)
    return shading


def _template(verts: torch.Tensor, faces: torch.Tensor) -> AvatarTemplate:
    """A template of ``verts`` on one bone (identity transforms pose it as it is)."""
    n = verts.shape[0]
    one = torch.zeros(n, 1, dtype=torch.int64)
    return AvatarTemplate(verts, faces, one, torch.ones(n, 1), one[:, 0], torch.zeros(0, 2, dtype=torch.int64),
                          torch.ones(n, 1))  # fmt: skip


IDENTITY = torch.eye(4)[None, None]


def test_config_is_validated():
    assert ShadingConfig().model == "none"
    for bad in ({"model": "phong"}, {"gamma": 0.0}, {"shadow_rays": -1}, {"shadow_rays": 1.5},
                {"shadow_cone_deg": 90.0}, {"shadow_offset": -0.1}, {"init_ambient": 1.0}):  # fmt: skip
        with pytest.raises(ValueError, match=r"shading\."):
            ShadingConfig(**bad)


def test_occluders_drop_the_triangles_between_body_and_cloth():
    _, faces, cloth = _two_sheets()
    kept = occluder_faces(faces, cloth)
    assert torch.equal(kept, faces[:16])  # the sheets' own triangles, not the one joining them
    assert torch.equal(occluder_faces(faces, torch.zeros_like(cloth)), faces)  # before the decomposition
    shading = _shading()
    assert shading.occluders(faces, cloth) is shading.occluders(faces, cloth)  # cached while unchanged
    cloth[0] = True  # in place, as set_cloth changes it: two more triangles join body and cloth
    assert shading.occluders(faces, cloth).shape == (14, 3)


def test_shapes_and_gradients_reach_albedo_light_and_ambient():
    means, faces, cloth = _two_sheets()
    shading = _shading(direction=(1.0, 0.0, 0.3))  # from the side: both sheets lit
    albedo = torch.rand(18, 3, generator=torch.Generator().manual_seed(1)).requires_grad_(True)
    colours = shading(albedo, means, IDENTITY, _template(means, faces), cloth)
    assert colours.shape == (18, 3) and colours.dtype == torch.float32
    colours.square().sum().backward()
    grads = {"albedo": albedo.grad, "light_dir": shading.light_dir.grad, "ambient": shading.ambient.grad}
    for name, grad in grads.items():
        assert grad is not None and bool(grad.abs().sum() > 0), name
        assert bool(torch.isfinite(grad).all()), name
    # the garment's Gaussians do not train the direction (their normals are poorer evidence of it)
    shading.zero_grad()
    shading(albedo, means, IDENTITY, _template(means, faces), torch.ones_like(cloth)).square().sum().backward()
    assert shading.light_dir.grad is None or not bool(shading.light_dir.grad.any())
    assert bool(shading.ambient.grad.abs() > 0)


def test_the_surface_is_the_posed_template_at_the_body_and_the_gaussians_at_the_garment():
    means, faces, cloth = _two_sheets()
    template = _template(means, faces)
    moved = means + 0.01 * torch.randn(18, 3, generator=torch.Generator().manual_seed(4))  # learned offsets
    shift = torch.eye(4)
    shift[:3, 3] = torch.tensor([0.0, 2.0, 0.0])  # the pose: 2 m along y
    points, normals = _shading().surface(moved + shift[:3, 3], shift[None, None], template, cloth)
    torch.testing.assert_close(points[~cloth], means[~cloth] + shift[:3, 3])  # the template, posed
    torch.testing.assert_close(points[cloth], moved[cloth] + shift[:3, 3])  # the Gaussians themselves
    torch.testing.assert_close(normals[~cloth], torch.tensor([0.0, 0.0, 1.0]).expand(9, 3))
    assert not points.requires_grad


def test_no_direct_light_leaves_the_ambient_term():
    means, faces, cloth = _two_sheets()
    albedo = torch.rand(18, 3, generator=torch.Generator().manual_seed(2))
    away = torch.tensor([0.0, 0.0, -1.0]).expand(18, 3)
    shading = _shading(ambient=0.25)
    torch.testing.assert_close(shading.irradiance(means, away, faces, cloth), torch.full((18,), 0.25))
    # the light straight on the sheets: the upper one takes the full light (S = 1, the albedo), the
    # lower one lies in its shadow and keeps the ambient term
    lit = shading(albedo, means, IDENTITY, _template(means, faces), cloth)
    torch.testing.assert_close(lit[9:], albedo[9:])
    torch.testing.assert_close(lit[:9], albedo[:9] * 0.25 ** (1 / 2.2))


def test_visibility_of_a_sheet_under_another():
    means, faces, cloth = _two_sheets()
    up = torch.tensor([0.0, 0.0, 1.0]).expand(18, 3)
    vis = _shading().visibility(means, up, faces, cloth)
    assert torch.equal(vis, torch.cat([torch.zeros(9), torch.ones(9)]))  # the lower sheet is in shadow
    slanted = _shading(direction=(1.0, 0.0, 0.05)).visibility(means, up, faces, cloth)
    assert torch.equal(slanted, torch.ones(18))  # a grazing light from the side reaches under the sheet
    # without shadow rays nothing is shadowed; a surface does not shadow itself
    assert torch.equal(_shading(shadow_rays=0).visibility(means, up, faces, cloth), torch.ones(18))
    flat = torch.cat([means[:9], means[:9] + torch.tensor([0.5, 0.0, 0.0])])
    assert torch.equal(_shading().visibility(flat, up, faces[:16], torch.zeros(18, dtype=torch.bool)), torch.ones(18))


def test_estimate_light_recovers_a_synthetic_light():
    gen = torch.Generator().manual_seed(3)
    frames, count = 6, 2000
    normals = torch.nn.functional.normalize(torch.randn(frames, count, 3, generator=gen), dim=2)
    albedo = 0.2 + 0.7 * torch.rand(count, 3, generator=gen)
    light = torch.nn.functional.normalize(torch.tensor([0.45, 0.8, 0.55]), dim=0)
    irradiance = 0.25 + 0.75 * (normals @ light).clamp_min(0)
    colours = albedo * irradiance[..., None] ** (1 / 2.2)
    weights = torch.rand(frames, count, generator=gen)
    direction, ambient = estimate_light(colours, weights, normals)
    assert math.degrees(math.acos(float(direction @ light))) < 6.0
    assert ambient == 0.25


@pytest.fixture
def avatar(anny_star):
    torch.manual_seed(0)
    config = AvatarConfig(triplane_resolution=16, closim=CloSimConfig(hidden=8, mlp_hidden=8), shading=LAMBERT)
    avatar = GaussianAvatar(template_from_body(anny_star, upsampled=False), config)
    avatar.set_cloth(avatar.t_verts[:, 1] < -0.4)
    avatar.shading.set_light(torch.tensor([0.4, 0.8, 0.5]), 0.3)
    return avatar


def test_posed_colours_are_shaded_albedos(avatar, anny_star):
    bones, _ = anny_star.forward(torch.eye(3).expand(1, anny_star.num_joints, 3, 3))
    g = avatar.posed(bones)
    albedo = torch.sigmoid(avatar.color)
    points, normals = avatar.shading.surface(g.means, bones, avatar.template, avatar.cloth)
    s = avatar.shading.irradiance(points, normals, avatar.t_faces, avatar.cloth).detach()
    torch.testing.assert_close(g.colors, albedo * s[:, None] ** (1 / 2.2))
    assert float(s.min()) == pytest.approx(0.3) and float(s.max()) <= 1.0
    vis = avatar.shading.visibility(points, normals, avatar.t_faces, avatar.cloth)
    assert 0.0 < float((vis < 1).float().mean()) < 0.3  # some of the body lies in its own shadow


def test_avatar_files_with_and_without_shading_load(tmp_path, avatar):
    save_avatar(tmp_path / "lit.pt", avatar_file(avatar, "anny", {}, {}))
    loaded, info = load_avatar(tmp_path / "lit.pt")
    assert info["version"] == 3 and loaded.config.shading == LAMBERT
    torch.testing.assert_close(loaded.shading.direction(), avatar.shading.direction())
    for key, value in avatar.state_dict().items():
        assert torch.equal(loaded.state_dict()[key], value), key
    # a version-2 file (written before shading existed): no shading in its config or state
    data = avatar_file(avatar, "anny", {}, {})
    data["version"] = 2
    del data["config"]["shading"]
    data["state"] = {k: v for k, v in data["state"].items() if not k.startswith("shading.")}
    torch.save(data, tmp_path / "v2.pt")
    old, info = load_avatar(tmp_path / "v2.pt")
    assert info["version"] == 2 and old.shading is None and old.config.shading == ShadingConfig()
    assert torch.equal(old.color, avatar.color)

"""3DGS .ply: round trips, an independent plyfile read of the layout, order and activations, and a
loader written the way the original 3DGS code reads its files."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from plyfile import PlyData, PlyElement

from monocloth_warp.export import gaussian_ply as gply
from monocloth_warp.export import property_names, read_gaussian_ply, write_gaussian_ply

C0 = 0.28209479177387814
# The original 3DGS property order at its SH degree 3, spelled out rather than taken from property_names.
INRIA_DEGREE_3 = [
    *("x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"),
    *(f"f_rest_{i}" for i in range(45)),
    *("opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"),
]


def _gaussians(gen, n=7, dtype=torch.float32):
    means = torch.randn(n, 3, generator=gen, dtype=dtype)
    quats = torch.randn(n, 4, generator=gen, dtype=dtype) * 3  # not unit: the writer normalises
    scales = torch.rand(n, 3, generator=gen, dtype=dtype) * 0.1 + 1e-3
    opacities = torch.rand(n, generator=gen, dtype=dtype) * 0.98 + 0.01
    colors = torch.rand(n, 3, generator=gen, dtype=dtype)
    return means, quats, scales, opacities, colors


def load_like_3dgs(path, max_sh_degree=3) -> dict[str, np.ndarray]:
    """A .ply read as loaders built on the original 3DGS code read it (their ``load_ply``, reimplemented
    from its description): the first element's x/y/z, opacity, f_dc_*, then every f_rest_* sorted by
    index, required to number exactly ``3·(max_sh_degree + 1)² − 3`` and reshaped channel-major to
    [N, 3, bases − 1], then scale_* and rot_* sorted by index. Values stay as stored (no activation)."""
    vertex = PlyData.read(str(path)).elements[0]

    def by_prefix(prefix):
        names = [p.name for p in vertex.properties if p.name.startswith(prefix)]
        names.sort(key=lambda name: int(name.split("_")[-1]))
        return np.stack([np.asarray(vertex[name]) for name in names], axis=1) if names else np.zeros((vertex.count, 0))

    rest = by_prefix("f_rest_")
    assert rest.shape[1] == 3 * (max_sh_degree + 1) ** 2 - 3, f"{rest.shape[1]} f_rest properties"
    return {
        "xyz": np.stack([np.asarray(vertex[a]) for a in "xyz"], axis=1),
        "opacity": np.asarray(vertex["opacity"])[:, None],
        "features_dc": by_prefix("f_dc_")[:, :, None],  # [N, 3, 1]
        "features_rest": rest.reshape(vertex.count, 3, (max_sh_degree + 1) ** 2 - 1),  # [N, 3, 15]
        "scaling": by_prefix("scale_"),
        "rotation": by_prefix("rot_"),
    }


def test_layout_read_independently_with_plyfile(tmp_path, gen):
    means, quats, scales, opacities, colors = _gaussians(gen)
    quats[0] = torch.tensor([2.0, 0.0, 0.0, 0.0])  # identity rotation: w first, stored unit
    path = tmp_path / "point_cloud.ply"
    write_gaussian_ply(path, means, quats, scales, opacities, colors=colors)
    header = path.read_bytes().split(b"end_header\n")[0].decode().splitlines()
    assert header[:3] == ["ply", "format binary_little_endian 1.0", "element vertex 7"]
    assert header[3:] == [f"property float {name}" for name in INRIA_DEGREE_3]
    ply = PlyData.read(str(path))
    assert [e.name for e in ply.elements] == ["vertex"] and ply["vertex"].count == 7
    names = [p.name for p in ply["vertex"].properties]
    assert names == INRIA_DEGREE_3 == property_names(3)
    assert all(p.val_dtype == "f4" for p in ply["vertex"].properties)
    v = ply["vertex"].data
    assert all((v[f"f_rest_{i}"] == 0).all() for i in range(45))  # a plain colour: no view dependence

    def col(*keys):
        return np.stack([v[k] for k in keys], 1).astype(np.float64)

    assert np.array_equal(col("x", "y", "z"), means.double().numpy())
    assert (col("nx", "ny", "nz") == 0).all()
    assert np.allclose(col("f_dc_0", "f_dc_1", "f_dc_2"), (colors.double().numpy() - 0.5) / C0, atol=1e-6)
    op = opacities.double().numpy()
    assert np.allclose(v["opacity"], np.log(op / (1 - op)), atol=1e-5)
    assert np.allclose(col("scale_0", "scale_1", "scale_2"), np.log(scales.double().numpy()), atol=1e-6)
    q = quats.double().numpy()
    assert np.allclose(col("rot_0", "rot_1", "rot_2", "rot_3"), q / np.linalg.norm(q, axis=1, keepdims=True), atol=1e-6)
    assert np.array_equal(col("rot_0", "rot_1", "rot_2", "rot_3")[0], [1, 0, 0, 0])


def test_f_rest_is_channel_major(tmp_path, gen):
    means, quats, scales, opacities, _ = _gaussians(gen, n=3)
    k = 16  # degree 3
    sh = torch.zeros(3, k, 3)
    for b in range(k):
        for c in range(3):
            sh[:, b, c] = 100 * c + b  # basis b of channel c
    path = tmp_path / "sh3.ply"
    write_gaussian_ply(path, means, quats, scales, opacities, sh=sh)
    ply = PlyData.read(str(path))
    names = [p.name for p in ply["vertex"].properties]
    assert names == property_names(3) and len([n for n in names if n.startswith("f_rest_")]) == 45
    v = ply["vertex"].data
    for c in range(3):
        assert v[f"f_dc_{c}"][0] == 100 * c
        for b in range(1, k):
            assert v[f"f_rest_{c * (k - 1) + b - 1}"][0] == 100 * c + b
    back = read_gaussian_ply(path)
    assert back.degree == 3 and torch.equal(back.sh, sh)


def test_a_3dgs_loader_opens_the_default_file(tmp_path, gen):
    means, quats, scales, opacities, colors = _gaussians(gen, n=9)
    path = tmp_path / "point_cloud.ply"
    write_gaussian_ply(path, means, quats, scales, opacities, colors=colors)
    loaded = load_like_3dgs(path)
    np.testing.assert_array_equal(loaded["xyz"], means.numpy())
    np.testing.assert_allclose(0.5 + C0 * loaded["features_dc"][:, :, 0], colors.numpy(), atol=1e-6)
    assert loaded["features_rest"].shape == (9, 3, 15) and (loaded["features_rest"] == 0).all()
    np.testing.assert_allclose(1 / (1 + np.exp(-loaded["opacity"][:, 0])), opacities.numpy(), atol=1e-6)
    np.testing.assert_allclose(np.exp(loaded["scaling"]), scales.numpy(), rtol=1e-5)
    np.testing.assert_allclose(loaded["rotation"], torch.nn.functional.normalize(quats).numpy(), atol=1e-6)
    sh = torch.randn(9, 4, 3, generator=gen)  # degree 1, padded to the default degree 3
    write_gaussian_ply(path, means, quats, scales, opacities, sh=sh)
    rest = load_like_3dgs(path)["features_rest"]
    np.testing.assert_array_equal(rest[:, :, :3], sh[:, 1:].transpose(1, 2).numpy())  # [N, channel, basis]
    assert (rest[:, :, 3:] == 0).all()
    for degree in (0, 1, 2):  # why degree 3 is the default: such a loader refuses the smaller layouts
        write_gaussian_ply(path, means, quats, scales, opacities, colors=colors, sh_degree=degree)
        with pytest.raises(AssertionError, match=f"{3 * (degree + 1) ** 2 - 3} f_rest properties"):
            load_like_3dgs(path)


@pytest.mark.parametrize("sh_degree", [0, 1])
def test_smaller_degrees_round_trip(tmp_path, gen, sh_degree):
    means, quats, scales, opacities, _ = _gaussians(gen, n=6)
    sh = torch.randn(6, (sh_degree + 1) ** 2, 3, generator=gen)
    path = tmp_path / "g.ply"
    write_gaussian_ply(path, means, quats, scales, opacities, sh=sh, sh_degree=sh_degree)
    names = [p.name for p in PlyData.read(str(path))["vertex"].properties]
    assert names == property_names(sh_degree) and len(names) == 17 + 9 * sh_degree
    back = read_gaussian_ply(path)
    assert back.degree == sh_degree and torch.equal(back.sh, sh) and torch.equal(back.means, means)
    assert load_like_3dgs(path, max_sh_degree=sh_degree)["features_rest"].shape == (6, 3, 3 * sh_degree)


def test_degree_padding_and_truncation(tmp_path, gen):
    means, quats, scales, opacities, _ = _gaussians(gen, n=5)
    path = tmp_path / "g.ply"
    sh = torch.zeros(5, 16, 3)
    sh[:, :4] = torch.randn(5, 4, 3, generator=gen)  # degree 1 held in a degree-3 tensor
    write_gaussian_ply(path, means, quats, scales, opacities, sh=sh[:, :4])
    assert torch.equal(read_gaussian_ply(path).sh, sh)  # padded with zeros to degree 3
    write_gaussian_ply(path, means, quats, scales, opacities, sh=sh, sh_degree=1)  # drops only zeros
    assert torch.equal(read_gaussian_ply(path).sh, sh[:, :4])
    before = path.read_bytes()
    sh[2, 9, 1] = 1e-3  # one degree-3 coefficient
    for degree in (0, 1, 2):
        with pytest.raises(ValueError, match=rf"sh_degree: {degree} would drop non-zero SH coefficients of degree 3"):
            write_gaussian_ply(path, means, quats, scales, opacities, sh=sh, sh_degree=degree)
    assert path.read_bytes() == before


def test_round_trip(tmp_path, gen, device):
    means, quats, scales, opacities, colors = (t.to(device) for t in _gaussians(gen, n=50, dtype=torch.float64))
    path = tmp_path / "g.ply"
    write_gaussian_ply(path, means, quats, scales, opacities[:, None], colors=colors)  # [N, 1] opacities too
    back = read_gaussian_ply(path, device=device)
    assert len(back) == 50 and back.degree == 3 and back.sh.shape == (50, 16, 3)
    assert bool((back.sh[:, 1:] == 0).all())
    assert back.means.device == device and back.means.dtype == torch.float32
    assert torch.allclose(back.means.double(), means, atol=1e-6)
    assert torch.allclose(back.quats.double(), quats / quats.norm(dim=1, keepdim=True), atol=1e-6)
    assert torch.allclose(back.scales.double(), scales, rtol=1e-5)
    assert torch.allclose(back.opacities.double(), opacities, atol=1e-6)
    assert torch.allclose(back.colors.double(), colors, atol=1e-6)


def test_extreme_opacities_stay_finite(tmp_path, gen):
    means, quats, scales, _, colors = _gaussians(gen, n=2)
    write_gaussian_ply(tmp_path / "e.ply", means, quats, scales, torch.tensor([0.0, 1.0]), colors=colors)
    v = PlyData.read(str(tmp_path / "e.ply"))["vertex"].data
    assert np.isfinite(v["opacity"]).all() and v["opacity"][0] < -13 and v["opacity"][1] > 13


def test_reads_a_file_of_the_old_layout(tmp_path, gen):
    """Files this project wrote before the degree-3 default: degree 0, no f_rest, built here by hand."""
    means, quats, scales, opacities, colors = _gaussians(gen, n=4)
    old = ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2", "opacity",
           "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]  # fmt: skip
    q = torch.nn.functional.normalize(quats)
    values = [means, torch.zeros(4, 3), (colors - 0.5) / C0, torch.logit(opacities)[:, None], scales.log(), q]
    values = torch.cat(values, dim=1).numpy()
    vertex = np.empty(4, dtype=[(name, "<f4") for name in old])
    for i, name in enumerate(old):
        vertex[name] = values[:, i]
    PlyData([PlyElement.describe(vertex, "vertex")], byte_order="<").write(str(tmp_path / "old.ply"))
    back = read_gaussian_ply(tmp_path / "old.ply")
    assert back.degree == 0 and torch.equal(back.means, means)
    torch.testing.assert_close(back.colors, colors, rtol=0, atol=1e-6)
    torch.testing.assert_close(back.opacities, opacities, rtol=0, atol=1e-6)
    torch.testing.assert_close(back.scales, scales, rtol=1e-6, atol=0)
    write_gaussian_ply(tmp_path / "old_again.ply", means, quats, scales, opacities, colors=colors, sh_degree=0)
    assert [p.name for p in PlyData.read(str(tmp_path / "old_again.ply"))["vertex"].properties] == old


@pytest.mark.parametrize("sh_degree", [0, 1, 2, 3])
def test_reads_every_degree(tmp_path, gen, sh_degree):
    means, quats, scales, opacities, _ = _gaussians(gen, n=3)
    sh = torch.randn(3, 16, 3, generator=gen)[:, : (sh_degree + 1) ** 2]
    write_gaussian_ply(tmp_path / "g.ply", means, quats, scales, opacities, sh=sh, sh_degree=sh_degree)
    back = read_gaussian_ply(tmp_path / "g.ply")
    assert back.degree == sh_degree and torch.equal(back.sh, sh)


def test_reads_ascii_and_ignores_extra_properties(tmp_path, gen):
    means, quats, scales, opacities, colors = _gaussians(gen, n=4)
    path = tmp_path / "g.ply"
    write_gaussian_ply(path, means, quats, scales, opacities, colors=colors)
    data = PlyData.read(str(path))["vertex"].data
    extended = np.empty(4, dtype=[*data.dtype.descr, ("filter_3D", "<f4")])
    for name in data.dtype.names:
        extended[name] = data[name]
    extended["filter_3D"] = 1.0
    ascii_path = tmp_path / "ascii.ply"
    PlyData([PlyElement.describe(extended, "vertex")], text=True).write(str(ascii_path))
    a, b = read_gaussian_ply(path), read_gaussian_ply(ascii_path)
    for field in ("means", "quats", "scales", "opacities", "sh"):
        assert torch.allclose(getattr(a, field), getattr(b, field), atol=1e-6)


def test_bad_files_are_named(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"missing\.ply"):
        read_gaussian_ply(tmp_path / "missing.ply")
    (tmp_path / "junk.ply").write_bytes(b"\x00\x01 not a ply")
    with pytest.raises(ValueError, match=r"junk\.ply: not a readable PLY"):
        read_gaussian_ply(tmp_path / "junk.ply")
    cloud = np.zeros(3, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4")])
    PlyData([PlyElement.describe(cloud, "vertex")]).write(str(tmp_path / "cloud.ply"))
    with pytest.raises(ValueError, match=r"cloud\.ply: not a 3D Gaussian Splatting PLY, missing .*'opacity'"):
        read_gaussian_ply(tmp_path / "cloud.ply")
    odd = np.zeros(3, dtype=[(n, "<f4") for n in property_names(0)] + [("f_rest_0", "<f4"), ("f_rest_1", "<f4")])
    PlyData([PlyElement.describe(odd, "vertex")]).write(str(tmp_path / "odd.ply"))
    with pytest.raises(ValueError, match="got 2 f_rest properties"):
        read_gaussian_ply(tmp_path / "odd.ply")
    nan = np.zeros(3, dtype=[(n, "<f4") for n in property_names(0)])
    nan["scale_1"][2] = np.nan
    PlyData([PlyElement.describe(nan, "vertex")]).write(str(tmp_path / "nan.ply"))
    with pytest.raises(ValueError, match="'scale_1' holds NaN"):
        read_gaussian_ply(tmp_path / "nan.ply")
    PlyData([PlyElement.describe(cloud, "face")]).write(str(tmp_path / "faces.ply"))
    with pytest.raises(ValueError, match="'vertex' element"):
        read_gaussian_ply(tmp_path / "faces.ply")


def test_bad_arguments(tmp_path, gen):
    means, quats, scales, opacities, colors = _gaussians(gen, n=4)
    path = tmp_path / "g.ply"
    with pytest.raises(ValueError, match="exactly one of them"):
        write_gaussian_ply(path, means, quats, scales, opacities)
    with pytest.raises(ValueError, match="exactly one of them"):
        write_gaussian_ply(path, means, quats, scales, opacities, colors=colors, sh=colors[:, None])
    with pytest.raises(ValueError, match="scales: expected activated"):
        write_gaussian_ply(path, means, quats, -scales, opacities, colors=colors)
    with pytest.raises(ValueError, match="opacities: expected activated"):
        write_gaussian_ply(path, means, quats, scales, opacities + 1, colors=colors)
    with pytest.raises(ValueError, match="quats: expected non-zero"):
        write_gaussian_ply(path, means, torch.zeros(4, 4), scales, opacities, colors=colors)
    with pytest.raises(ValueError, match=r"sh: expected \(degree \+ 1\)²"):
        write_gaussian_ply(path, means, quats, scales, opacities, sh=torch.zeros(4, 5, 3))
    with pytest.raises(ValueError, match=r"quats: expected shape \[N, 4\] with N=4"):
        write_gaussian_ply(path, means, quats[:3], scales, opacities, colors=colors)
    with pytest.raises(ValueError, match="means: expected finite"):
        write_gaussian_ply(path, means * float("inf"), quats, scales, opacities, colors=colors)
    for bad in (4, -1, True, 2.0, "3", None):
        with pytest.raises(ValueError, match=rf"sh_degree: expected an int in \[0, 3\], got {bad!r}"):
            write_gaussian_ply(path, means, quats, scales, opacities, colors=colors, sh_degree=bad)
    assert list(tmp_path.iterdir()) == []


def test_failed_write_leaves_previous_file(tmp_path, gen, monkeypatch):
    means, quats, scales, opacities, colors = _gaussians(gen, n=4)
    path = tmp_path / "g.ply"
    write_gaussian_ply(path, means, quats, scales, opacities, colors=colors)
    before = path.read_bytes()

    def broken(self, stream):
        open(stream, "wb").write(b"ply\nhalf")
        raise OSError("disk full")

    monkeypatch.setattr(gply.PlyData, "write", broken)
    with pytest.raises(OSError, match="disk full"):
        write_gaussian_ply(path, means * 2, quats, scales, opacities, colors=colors)
    assert path.read_bytes() == before and [p.name for p in tmp_path.iterdir()] == ["g.ply"]
    assert math.isclose(read_gaussian_ply(path).means[0, 0].item(), means[0, 0].item())

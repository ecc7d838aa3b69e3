"""The project's body-model cache: atomic entries, keys, corrupt entries, and Anny loads through it."""

from __future__ import annotations

import time

import numpy as np
import pytest
import torch

from monocloth_warp.body import cache


def test_save_load_round_trip(tmp_path):
    arrays = {"faces": np.arange(12, dtype=np.int64).reshape(4, 3), "x": np.linspace(0, 1, 5)}
    cache.save(tmp_path / "e.npz", arrays, {"names": ["a", "b"]})
    loaded, meta = cache.load(tmp_path / "e.npz")
    assert meta == {"names": ["a", "b"]}
    assert loaded["faces"].dtype == np.int64  # stored as int32, read back as int64
    np.testing.assert_array_equal(loaded["faces"], arrays["faces"])
    np.testing.assert_array_equal(loaded["x"], arrays["x"])
    assert [p.name for p in tmp_path.iterdir()] == ["e.npz"]


def test_failed_write_leaves_nothing(tmp_path, monkeypatch):
    def explode(*args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr(np, "savez_compressed", explode)
    with pytest.raises(RuntimeError, match="disk full"):
        cache.save(tmp_path / "e.npz", {"x": np.zeros(3)}, {})
    assert list(tmp_path.iterdir()) == []


def test_keys():
    assert cache.cache_key(model="anny", version="0.6.2") == cache.cache_key(version="0.6.2", model="anny")
    assert cache.cache_key(model="anny", version="0.6.2") != cache.cache_key(model="anny", version="0.6.3")
    assert len(cache.cache_key(model="anny")) == 20


def test_corrupt_entry_is_rebuilt(tmp_path):
    path = tmp_path / "e.npz"
    path.write_bytes(b"truncated")
    with pytest.warns(UserWarning, match="unreadable"):
        arrays, _ = cache.cached(path, lambda: ({"x": np.ones(2)}, {}))
    np.testing.assert_array_equal(arrays["x"], np.ones(2))
    np.testing.assert_array_equal(cache.load(path)[0]["x"], np.ones(2))


def test_cache_root(monkeypatch, tmp_path):
    monkeypatch.setenv("MONOCLOTH_CACHE_DIR", str(tmp_path))
    assert cache.cache_root() == tmp_path
    monkeypatch.delenv("MONOCLOTH_CACHE_DIR")
    assert cache.cache_root().name == "monocloth_warp"


def test_anny_loads_from_cache(load_anny, anny_star, anny_counter):
    """Once built, an Anny model loads without instantiating Anny, from a few-MB entry."""
    before = anny_counter.calls
    start = time.perf_counter()
    again = load_anny()
    elapsed = time.perf_counter() - start
    assert anny_counter.calls == before
    torch.testing.assert_close(again.upsampled.verts, anny_star.upsampled.verts)
    entries = {p.name: p.stat().st_size for p in (cache.cache_root() / "body").iterdir()}
    core = [size for name, size in entries.items() if name.startswith("anny-") and "shape" not in name]
    assert core and max(core) < 6_000_000
    print(f"cached Anny load: {elapsed:.3f} s; entries {entries}")


def test_phenotype_entry_matches_shape_basis(load_anny, anny_rest64, anny_counter):
    """A model built at a phenotype equals the default model re-shaped to it through the shape basis."""
    before = anny_counter.calls
    options = dict(phenotype={"height": 0.8, "weight": 0.3}, canonical="rest", upsample_vertices=0, dtype=torch.float64)
    tall = load_anny(**options)
    assert anny_counter.calls == before + 1
    load_anny(**options)
    assert anny_counter.calls == before + 1
    shape = anny_rest64.shape_from_named({"height": 0.8, "weight": 0.3})
    torch.testing.assert_close(tall.default_shape[None], shape)
    torch.testing.assert_close(anny_rest64.canonical_verts(shape)[0], tall.template.verts, atol=1e-6, rtol=0)
    torch.testing.assert_close(anny_rest64.joints(anny_rest64.identity_pose(), shape)[0], tall.rest_joints)

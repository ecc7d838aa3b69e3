"""Ops called from several threads at once (the viewer's workers beside a fit): every op's Warp work
holds one process-wide lock (``kernels.bridge.WARP_LOCK``), so concurrent callers are serialised and
each gets the result it would get alone."""

from __future__ import annotations

import threading

import torch

from monocloth_warp import kernels as K
from monocloth_warp.kernels.bridge import WARP_LOCK, warp_scope
from monocloth_warp.kernels.reference.splat import random_scene


def test_concurrent_renders_and_backwards_match_a_single_thread():
    scene = random_scene(60, 1, 24, 20, 3, seed=3, dtype=torch.float32)

    def once() -> tuple[torch.Tensor, torch.Tensor]:
        means = scene["means"].clone().requires_grad_()
        kw = {k: v for k, v in scene.items() if k != "means"}
        rgb = K.rasterize_gaussians(means=means, **kw)[0]
        rgb.square().sum().backward()
        return rgb.detach(), means.grad

    expected = once()
    results, errors = [], []

    def work() -> None:
        try:
            for _ in range(25):
                results.append(once())
        except Exception as err:  # reported below
            errors.append(err)

    threads = [threading.Thread(target=work) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors, errors
    assert len(results) == 100
    for rgb, grad in results:
        assert torch.equal(rgb, expected[0]) and torch.equal(grad, expected[1])


def test_the_lock_is_reentrant_and_held_inside_a_scope():
    with warp_scope(torch.device("cpu")):
        assert WARP_LOCK._is_owned()
        with warp_scope(torch.device("cpu")):
            pass
    assert not WARP_LOCK._is_owned()

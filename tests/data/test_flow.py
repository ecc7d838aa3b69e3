"""Optical flow of the video: DIS flow between frames, kept where forward and backward agree on the person."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from monocloth_warp.data.flow import video_flow


def textured(size: int = 64, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    noise = rng.random((size // 4, size // 4, 3))
    return (np.kron(noise, np.ones((4, 4, 1))) * 255).astype(np.uint8)


def test_a_shifted_image_gives_its_shift_and_the_borders_that_left_are_dropped():
    base = textured(96)
    shifted = np.roll(base, shift=(2, 3), axis=(0, 1))  # content moves 3 px right, 2 px down
    images = torch.from_numpy(np.stack([base, shifted]))
    masks = torch.ones(2, 96, 96)
    flow, valid = video_flow(images, masks, torch.tensor([[0, 1]]))
    assert flow.shape == (1, 96, 96, 2) and valid.shape == (1, 96, 96)
    inner = valid[0, 16:-16, 16:-16]
    assert float(inner.float().mean()) > 0.9
    median = flow[0, 16:-16, 16:-16][inner].median(dim=0).values
    torch.testing.assert_close(median, torch.tensor([3.0, 2.0]), atol=0.3, rtol=0)


def test_only_the_person_is_kept():
    base = textured(64)
    images = torch.from_numpy(np.stack([base, base]))
    masks = torch.zeros(2, 64, 64)
    masks[:, 10:40, 10:40] = 1
    _, valid = video_flow(images, masks, torch.tensor([[0, 1]]))
    assert not bool(valid[0, 45:, 45:].any()) and float(valid[0, 15:35, 15:35].float().mean()) > 0.9


def test_bad_inputs_name_the_argument():
    images = torch.zeros(2, 8, 8, 3, dtype=torch.uint8)
    with pytest.raises(ValueError, match="images"):
        video_flow(images.float(), torch.ones(2, 8, 8), torch.tensor([[0, 1]]))
    with pytest.raises(ValueError, match="masks"):
        video_flow(images, torch.ones(2, 8, 9), torch.tensor([[0, 1]]))
    with pytest.raises(ValueError, match="pairs"):
        video_flow(images, torch.ones(2, 8, 8), torch.tensor([[0, 2]]))
    with pytest.raises(ValueError, match="preset"):
        video_flow(images, torch.ones(2, 8, 8), torch.tensor([[0, 1]]), preset="slow")

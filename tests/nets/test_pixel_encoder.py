"""The pixel actor-critics' parts: DrQ's random shift and the pixel encoder."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from rlplaybook.nets.augment import random_shift
from rlplaybook.nets.cnn import PixelEncoder


def shifted(image: np.ndarray, dy: int, dx: int) -> np.ndarray:
    """[H, W, C] moved by (dy, dx) with edge pixels repeated: the reference for random_shift."""
    h, w = image.shape[:2]
    rows = np.clip(np.arange(h) + dy, 0, h - 1)
    cols = np.clip(np.arange(w) + dx, 0, w - 1)
    return image[rows][:, cols]


def test_every_image_is_its_own_edge_padded_shift_within_pad_and_the_draws_vary():
    rng = np.random.default_rng(0)
    images = torch.from_numpy(rng.integers(0, 256, size=(64, 12, 10, 3), dtype=np.uint8))
    out = random_shift(images, 2, np.random.default_rng(1))
    assert out.shape == images.shape and out.dtype == torch.uint8
    found = set()
    for image, got in zip(images.numpy(), out.numpy()):
        matches = [(dy, dx) for dy in range(-2, 3) for dx in range(-2, 3)
                   if np.array_equal(shifted(image, dy, dx), got)]
        assert matches, "an output that is no shift of its input within the pad"
        found.add(matches[0])
    assert len(found) >= 15  # of the 25 offsets, independently per image
    # the same generator state gives the same views; pad 0 is the identity
    torch.testing.assert_close(random_shift(images, 2, np.random.default_rng(1)), out)
    assert random_shift(images, 0, np.random.default_rng(1)) is images


def test_channels_first_batches_shift_like_channels_last_ones():
    images = torch.from_numpy(np.random.default_rng(0).integers(0, 256, size=(8, 16, 16, 4), dtype=np.uint8))
    last = random_shift(images, 3, np.random.default_rng(5))
    first = random_shift(images.permute(0, 3, 1, 2).contiguous(), 3, np.random.default_rng(5))
    torch.testing.assert_close(first, last.permute(0, 3, 1, 2))


@pytest.mark.parametrize(("shape", "convs", "side"), [((64, 64, 3), 3, 13), ((32, 32, 9), 2, 13),
                                                      ((3, 84, 84), 3, 18), ((16, 16, 1), 1, 14)])
def test_encoder_strides_down_to_about_13_pixels_and_outputs_bounded_features(shape, convs, side):
    encoder = PixelEncoder(shape, features_dim=20)
    layers = [m for m in encoder.convs if isinstance(m, torch.nn.Conv2d)]
    assert len(layers) == convs and layers[0].in_channels == min(shape[0], shape[-1])
    assert encoder.projection[0].in_features == 32 * side * side
    out = encoder(torch.randint(0, 256, (5, *shape), dtype=torch.uint8))
    assert out.shape == (5, 20) and out.abs().max() <= 1.0

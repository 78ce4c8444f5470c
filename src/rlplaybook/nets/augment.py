"""Image augmentation for off-policy learning from pixels.

Random shift (DrQ: Kostrikov, Yarats and Fergus 2021): each image is padded by `pad` pixels
that repeat its edge and cropped back to its size at a random offset, i.e. moved by up to
`pad` pixels in each direction. The Q-function is then fitted on many views of each stored
frame, which regularises the encoder (the paper's result: pixel SAC with it matches
state-based SAC on several DeepMind Control tasks). Clamped indices give the edge padding
without building the padded batch: one gather per batch.
"""

from __future__ import annotations

import numpy as np
import torch

from rlplaybook.envs.wrappers import channel_axis


def random_shift(images: torch.Tensor, pad: int, rng: np.random.Generator) -> torch.Tensor:
    """[B, H, W, C] or [B, C, H, W] images (any dtype), each shifted by its own offsets in
    [-pad, pad] (drawn from `rng`), edge pixels repeated; pad = 0 returns the batch as is."""
    if pad == 0:
        return images
    channels_last = channel_axis(tuple(images.shape[1:])) == -1
    x = images if channels_last else images.permute(0, 2, 3, 1)  # a view: [B, H, W, C]
    batch, height, width = x.shape[:3]
    offsets = torch.from_numpy(rng.integers(-pad, pad + 1, size=(batch, 2)))
    rows = (torch.arange(height) + offsets[:, :1]).clamp_(0, height - 1)  # [B, H]
    cols = (torch.arange(width) + offsets[:, 1:]).clamp_(0, width - 1)  # [B, W]
    shifted = x[torch.arange(batch)[:, None, None], rows[:, :, None], cols[:, None, :]]
    return shifted if channels_last else shifted.permute(0, 3, 1, 2).contiguous()

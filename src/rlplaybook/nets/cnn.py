"""Nature-DQN convolutional trunk for uint8 image observations.

Mnih et al. 2015: conv 32x8x8/4, 64x4x4/2, 64x3x3/1, then a 512-unit linear layer, ReLU
throughout. Frames smaller than 36 pixels (MiniGrid-style views) cannot survive those
strides, so they get two 3x3 stride-1 convolutions instead.
"""

from __future__ import annotations

import torch
from torch import nn

from rlplaybook.envs.wrappers import channel_axis
from rlplaybook.nets.mlp import HIDDEN_GAIN, orthogonal_init

NATURE_MIN_SIDE = 36  # smallest side the 8/4, 4/2, 3/1 stack maps to at least 1x1


def image_layout(obs_shape: tuple[int, ...]) -> tuple[bool, int, int, int]:
    """(channels_last, channels, height, width) of an image observation shape."""
    if channel_axis(tuple(obs_shape)) == -1:
        height, width, channels = obs_shape
        return True, channels, height, width
    channels, height, width = obs_shape
    return False, channels, height, width


def conv_stack(channels: int, height: int, width: int,
               convs: list[tuple[int, int, int]]) -> tuple[nn.Sequential, int]:
    """(out_channels, kernel, stride) convolutions with ReLU, flattened; and the flat width."""
    layers: list[nn.Module] = []
    in_ch = channels
    for out_ch, kernel, stride in convs:
        layers += [orthogonal_init(nn.Conv2d(in_ch, out_ch, kernel, stride), HIDDEN_GAIN), nn.ReLU()]
        in_ch = out_ch
    stack = nn.Sequential(*layers, nn.Flatten())
    with torch.no_grad():
        return stack, stack(torch.zeros(1, channels, height, width)).shape[1]


def scaled_nchw(obs: torch.Tensor, channels_last: bool) -> torch.Tensor:
    """uint8 pixels -> float in [0, 1], [B, C, H, W]."""
    x = obs.float() * (1.0 / 255.0)
    return x.permute(0, 3, 1, 2) if channels_last else x


class NatureCNN(nn.Module):
    """[B,C,H,W] or [B,H,W,C] uint8 -> [B, features_dim], pixels scaled by 1/255."""

    def __init__(self, obs_shape: tuple[int, ...], features_dim: int = 512):
        super().__init__()
        self.channels_last, channels, height, width = image_layout(obs_shape)
        if min(height, width) >= NATURE_MIN_SIDE:
            convs = [(32, 8, 4), (64, 4, 2), (64, 3, 1)]
        else:
            convs = [(16, 3, 1), (32, 3, 1)] if min(height, width) >= 5 else [(32, 1, 1)]
        self.convs, n_flat = conv_stack(channels, height, width, convs)
        self.linear = nn.Sequential(
            orthogonal_init(nn.Linear(n_flat, features_dim), HIDDEN_GAIN), nn.ReLU()
        )
        self.out_dim = features_dim

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.linear(self.convs(scaled_nchw(obs, self.channels_last)))


class PixelEncoder(nn.Module):
    """uint8 image -> a `features_dim` vector for pixel actor-critics (DrQ: Kostrikov, Yarats
    and Fergus 2021; Yarats et al. 2022): 3x3 convolutions of 32 channels, ReLU, then
    Linear -> LayerNorm -> tanh, so the critic's input is bounded whatever the pixels.

    DrQ's stack on 84x84 frames is one stride-2 layer and three stride-1 layers (35x35 maps
    out); on a CPU that costs ~20M multiply-adds per 64x64 frame, so here every layer is
    stride 2 while the map is wider than 20 pixels, then one stride-1 layer: 64x64 and 32x32
    frames both end at 13x13 maps, about 4M and 2M multiply-adds per frame.
    """

    def __init__(self, obs_shape: tuple[int, ...], features_dim: int = 50, channels: int = 32):
        super().__init__()
        self.channels_last, in_ch, height, width = image_layout(obs_shape)
        convs, side = [], min(height, width)
        while side > 20:
            convs.append((channels, 3, 2))
            side = (side - 3) // 2 + 1
        if side >= 3:
            convs.append((channels, 3, 1))
        self.convs, n_flat = conv_stack(in_ch, height, width, convs)
        self.projection = nn.Sequential(nn.Linear(n_flat, features_dim), nn.LayerNorm(features_dim),
                                        nn.Tanh())
        self.out_dim = features_dim

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.projection(self.convs(scaled_nchw(obs, self.channels_last)))

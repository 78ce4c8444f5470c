"""Small observation wrappers and the image-space test the networks share."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces


def is_image_space(space: gym.Space) -> bool:
    """A uint8 Box with three dimensions ([C,H,W] or [H,W,C]) is treated as an image."""
    return isinstance(space, spaces.Box) and space.dtype == np.uint8 and len(space.shape) == 3


MAX_CHANNELS_LAST = 16  # e.g. 4 stacked RGBA frames; more channels than that are read as [C,H,W]


def channel_axis(shape: tuple[int, ...]) -> int:
    """0 for [C,H,W], -1 for [H,W,C]: a last axis of at most 16 that is shorter than the first
    is read as channels (84x84x3 frames, 7x7x3 MiniGrid views, three stacked RGB frames
    64x64x9), anything else as [C,H,W] (Atari's 4x84x84 stack)."""
    return -1 if shape[-1] <= MAX_CHANNELS_LAST and shape[0] > shape[-1] else 0


class FrameStack(gym.ObservationWrapper):
    """Keep the last `n_frames` observations, concatenated oldest first.

    Vectors [d] become [n*d]; images stack along their channel axis ([n*C,H,W] or
    [H,W,n*C]), which is what a CNN wants, unlike gymnasium's FrameStackObservation that
    adds a new leading axis. The stack is one preallocated array shifted in place; each
    step returns a copy so an observation kept by the caller never changes under it.
    On reset every slot holds the first observation.
    """

    def __init__(self, env: gym.Env, n_frames: int):
        super().__init__(env)
        space = env.observation_space
        if not isinstance(space, spaces.Box) or len(space.shape) not in (1, 3):
            raise ValueError(f"FrameStack needs a 1-D or image Box observation space, got {space}")
        if n_frames < 1:
            raise ValueError(f"n_frames must be >= 1, got {n_frames}")
        self.n_frames = n_frames
        self.axis = 0 if len(space.shape) == 1 else channel_axis(space.shape)
        self.frame_size = space.shape[self.axis]
        low = np.concatenate([space.low] * n_frames, axis=self.axis)
        high = np.concatenate([space.high] * n_frames, axis=self.axis)
        self.observation_space = spaces.Box(low=low, high=high, dtype=space.dtype)
        self.stack = np.zeros(self.observation_space.shape, dtype=space.dtype)
        # moveaxis views put the stacking axis first, so shifting is one slice copy
        self.stack_view = np.moveaxis(self.stack, self.axis, 0)

    def reset(self, **kwargs) -> tuple[np.ndarray, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        frame = np.moveaxis(np.asarray(obs), self.axis, 0)
        for i in range(self.n_frames):
            self.stack_view[i * self.frame_size : (i + 1) * self.frame_size] = frame
        return self.stack.copy(), info

    def observation(self, observation) -> np.ndarray:
        c = self.frame_size
        self.stack_view[:-c] = self.stack_view[c:]  # numpy copes with the overlap
        self.stack_view[-c:] = np.moveaxis(np.asarray(observation), self.axis, 0)
        return self.stack.copy()

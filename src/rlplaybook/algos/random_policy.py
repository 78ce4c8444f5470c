"""The uniform-random policy: the baseline every learning claim must beat."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium import spaces

from rlplaybook.core.agent import AgentBase, Transition


@dataclass
class RandomConfig:
    """No fields: the random policy learns nothing."""


class RandomPolicy(AgentBase):
    name = "random"
    Config = RandomConfig
    trainer_defaults: dict[str, Any] = {"total_steps": 10_000}
    per_episode_logging = False

    def __init__(self, config, obs_space, action_space, n_envs: int, seed: int,
                 total_steps: int = 0) -> None:
        self.config, self.obs_space, self.action_space = config, obs_space, action_space
        self.action_space.seed(seed)

    @classmethod
    def check_spaces(cls, obs_space, action_space) -> None:
        pass  # any space can be sampled

    def act(self, obs, deterministic: bool = False) -> np.ndarray:
        n = len(next(iter(obs.values()))) if isinstance(obs, dict) else len(obs)
        return np.stack([self.action_space.sample() for _ in range(n)])

    def observe(self, transition: Transition) -> None:
        pass

    def update(self) -> None:
        return None

    def state_dict(self) -> dict[str, Any]:
        """The sampling generators (the space's and its subspaces'), so a resume goes on with
        the same actions."""
        return {"rng": [s.np_random.bit_generator.state for s in _spaces_in(self.action_space)]}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        for space, rng in zip(_spaces_in(self.action_space), state.get("rng", ())):
            space.np_random.bit_generator.state = rng


def _spaces_in(space: spaces.Space) -> list[spaces.Space]:
    """`space` and, for Dict and Tuple spaces, every subspace: each samples with its own generator."""
    subspaces = space.spaces.values() if isinstance(space, spaces.Dict) else (
        space.spaces if isinstance(space, spaces.Tuple) else ())
    return [space, *(s for sub in subspaces for s in _spaces_in(sub))]

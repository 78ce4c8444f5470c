"""`RandomizedEnv`: draws the episode's parameters at every reset and applies them.

Dynamics go to the env (`set_params(**values)` for ours, `model.body_mass` /
`geom_friction` scaled from their nominal values for MuJoCo), sensors and delays are
applied here: obs + bias + noise * N(0, 1), and the action executed at step t is the one
chosen at t - delay (the first action fills the first `delay` steps). The ranges in use
(`randomization_bounds`) and the worst member of the adversarial set
(`randomization_worst`) are attributes the main process sets with `envs.set_attr`, so ADR
and worst-case sampling work the same in sync and async vector envs.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence

import gymnasium as gym
import numpy as np

from rlplaybook.randomization.space import MUJOCO_PARAMETERS, WRAPPER_PARAMETERS, ParamRange


class RandomizedEnv(gym.Wrapper):
    def __init__(self, env: gym.Env, ranges: Sequence[ParamRange],
                 adversarial: Sequence[dict[str, float]] = (), adversarial_fraction: float = 0.0) -> None:
        super().__init__(env)
        self.ranges = list(ranges)
        self.randomization_bounds = {r.name: (r.low, r.high) for r in self.ranges}
        self.adversarial, self.adversarial_fraction = list(adversarial), adversarial_fraction
        self.randomization_worst = 0
        self.rng = np.random.default_rng()
        inner = env.unwrapped
        self._mujoco = None
        if hasattr(inner, "model") and any(r.name in MUJOCO_PARAMETERS for r in self.ranges):
            self._mujoco = (inner.model, inner.model.body_mass.copy(), inner.model.geom_friction.copy())
        self.current: dict[str, float] = {}
        self.index = -1
        self._noise = self._bias = 0.0
        self._delay = 0
        self._queue: deque = deque()

    def draw(self) -> tuple[dict[str, float], int]:
        if self.adversarial and self.rng.random() < self.adversarial_fraction:
            worst = int(self.randomization_worst)
            return dict(self.adversarial[worst]), worst
        return {r.name: r.sample(self.rng, *self.randomization_bounds[r.name]) for r in self.ranges}, -1

    def apply(self, values: dict[str, float]) -> None:
        inner = self.env.unwrapped
        extra = WRAPPER_PARAMETERS.keys() | MUJOCO_PARAMETERS.keys()
        dynamics = {k: v for k, v in values.items() if k not in extra}
        if dynamics:
            inner.set_params(**dynamics)
        if self._mujoco is not None:
            model, mass, friction = self._mujoco
            model.body_mass[:] = mass * values.get("mass_scale", 1.0)
            model.geom_friction[:] = friction * values.get("friction_scale", 1.0)
        self._noise = values.get("obs_noise", 0.0)
        self._bias = values.get("obs_bias", 0.0)  # one offset on every sensor for the episode
        self._delay = int(round(values.get("action_delay", 0.0)))

    def sense(self, obs: np.ndarray) -> np.ndarray:
        if self._noise == 0.0 and self._bias == 0.0:
            return obs
        noisy = obs + self._bias + self._noise * self.rng.standard_normal(obs.shape)
        return noisy.astype(obs.dtype)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:  # the env's seed also fixes the parameter draws
            self.rng = np.random.default_rng([seed, 0x5EED])
        self.current, self.index = self.draw()
        self.apply(self.current)
        self._queue.clear()
        obs, info = self.env.reset(seed=seed, options=options)
        return self.sense(obs), {**info, "randomization_index": self.index}

    def step(self, action):
        if self._delay > 0:
            self._queue.append(action)
            action = self._queue.popleft() if len(self._queue) > self._delay else self._queue[0]
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self.sense(obs), reward, terminated, truncated, {**info, "randomization_index": self.index}

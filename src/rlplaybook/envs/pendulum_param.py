"""Pendulum swing-up with its physical constants as parameters, for domain randomization.

    theta'' = 3 g / (2 l) sin(theta) + 3 / (m l^2) (u - b theta'),   u in [-max_torque, max_torque]

Euler steps of dt = 0.05 s, speed clipped to +-8 (with b = 0 and the nominal constants this
is gymnasium's Pendulum-v1). theta = 0 is upright. Reward -(theta^2 + 0.1 theta'^2 +
0.001 u^2). `set_params(**values)` changes constants for the next episode;
`set_difficulty(d)` starts within d * pi of upright (d = 1: anywhere, the real task). Infos
carry `is_success`: the pole is within 0.5 rad of upright.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from rlplaybook.envs.cartpole_param import check_params

PARAMETERS = {
    "gravity": 10.0,
    "mass": 1.0,
    "length": 1.0,
    "max_torque": 2.0,
    "damping": 0.0,  # viscous friction b at the joint
    "init_angle": 1.0,  # initial |theta| <= init_angle * pi
}


class PendulumParamEnv(gym.Env):
    metadata: dict[str, Any] = {"render_modes": []}
    PARAMETERS = PARAMETERS

    def __init__(self, **params: float) -> None:
        self.params = {**PARAMETERS, **check_params(params, PARAMETERS, "PendulumParam")}
        high = np.array([1.0, 1.0, 8.0], dtype=np.float32)
        self.observation_space = spaces.Box(-high, high, dtype=np.float32)
        self.action_space = spaces.Box(-2.0, 2.0, shape=(1,), dtype=np.float32)
        self.theta, self.theta_dot = 0.0, 0.0

    def set_params(self, **values: float) -> None:
        self.params.update(check_params(values, PARAMETERS, "PendulumParam"))

    def set_difficulty(self, d: float) -> None:
        self.params["init_angle"] = float(d)

    def _obs(self) -> np.ndarray:
        return np.array([np.cos(self.theta), np.sin(self.theta), self.theta_dot], dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        a = self.params["init_angle"] * np.pi
        self.theta = float(self.np_random.uniform(-a, a))
        self.theta_dot = float(self.np_random.uniform(-1.0, 1.0))
        return self._obs(), {"is_success": bool(np.cos(self.theta) > np.cos(0.5))}

    def step(self, action):
        p = self.params
        u = float(np.asarray(action, dtype=np.float64).reshape(-1)[0])
        u = float(np.clip(u, -p["max_torque"], p["max_torque"]))
        th = ((self.theta + np.pi) % (2 * np.pi)) - np.pi
        cost = th**2 + 0.1 * self.theta_dot**2 + 0.001 * u**2
        g, m, l, dt = p["gravity"], p["mass"], p["length"], 0.05
        acc = 3 * g / (2 * l) * np.sin(self.theta) + 3.0 / (m * l**2) * (u - p["damping"] * self.theta_dot)
        self.theta_dot = float(np.clip(self.theta_dot + acc * dt, -8.0, 8.0))
        self.theta = self.theta + self.theta_dot * dt
        return self._obs(), -float(cost), False, False, {"is_success": bool(np.cos(self.theta) > np.cos(0.5))}

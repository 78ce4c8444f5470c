"""CartPole with every physical constant a parameter, for domain randomization.

Dynamics of Barto, Sutton & Anderson (1983) with cart and pole friction, Euler steps of
tau = 0.02 s (with zero friction and the nominal constants this is gymnasium's CartPole-v1):

    theta'' = [g sin(th) + cos(th) (-F - m_p l th'^2 sin(th) + mu_c sgn(x')) / M - mu_p th' / (m_p l)]
              / [l (4/3 - m_p cos(th)^2 / M)],                 M = m_c + m_p, l = half pole length
    x''     = [F + m_p l (th'^2 sin(th) - th'' cos(th)) - mu_c sgn(x')] / M

Reward 1 per step; terminated when |x| > 2.4 or |theta| > 12 degrees; infos carry
`is_success` once the pole has stayed up for 475 steps (CartPole's "solved" return). `set_params(**values)`
changes constants for the next episode (`PARAMETERS` lists them with nominal values);
`set_difficulty(d)` widens the initial-state spread from +-0.05 (d = 0) to +-0.2 (d = 1).
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from rlplaybook.core.errors import ConfigError, unknown

SUCCESS_STEPS = 475
PARAMETERS = {
    "gravity": 9.8,
    "masscart": 1.0,
    "masspole": 0.1,
    "length": 0.5,  # half the pole's length, as in gymnasium
    "force_mag": 10.0,
    "cart_friction": 0.0,
    "pole_friction": 0.0,
    "init_range": 0.05,  # initial state ~ U[-init_range, init_range]^4
}


def check_params(values: dict[str, Any], allowed: dict[str, float], env: str) -> dict[str, float]:
    bad = [k for k in values if k not in allowed]
    if bad:
        raise ConfigError(unknown(f"parameter of {env}", bad[0], allowed))
    return {k: float(v) for k, v in values.items()}


class CartPoleParamEnv(gym.Env):
    metadata: dict[str, Any] = {"render_modes": []}
    PARAMETERS = PARAMETERS

    def __init__(self, **params: float) -> None:
        self.params = {**PARAMETERS, **check_params(params, PARAMETERS, "CartPoleParam")}
        self.x_threshold, self.theta_threshold = 2.4, 12 * 2 * math.pi / 360
        high = np.array([self.x_threshold * 2, np.inf, self.theta_threshold * 2, np.inf], dtype=np.float32)
        self.observation_space = spaces.Box(-high, high, dtype=np.float32)
        self.action_space = spaces.Discrete(2)
        self.state = np.zeros(4)
        self.t = 0

    def set_params(self, **values: float) -> None:
        self.params.update(check_params(values, PARAMETERS, "CartPoleParam"))

    def set_difficulty(self, d: float) -> None:
        self.params["init_range"] = 0.05 + 0.15 * float(d)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        r = self.params["init_range"]
        self.state = self.np_random.uniform(-r, r, size=4)
        self.t = 0
        return self.state.astype(np.float32), {"is_success": False}

    def step(self, action):
        p = self.params
        x, x_dot, theta, theta_dot = self.state
        force = p["force_mag"] if int(action) == 1 else -p["force_mag"]
        m_p, l, total = p["masspole"], p["length"], p["masscart"] + p["masspole"]
        cos, sin = math.cos(theta), math.sin(theta)
        cart_fr = p["cart_friction"] * np.sign(x_dot)
        temp = (-force - m_p * l * theta_dot**2 * sin + cart_fr) / total
        theta_acc = (p["gravity"] * sin + cos * temp - p["pole_friction"] * theta_dot / (m_p * l)) / (
            l * (4.0 / 3.0 - m_p * cos**2 / total))
        x_acc = (force + m_p * l * (theta_dot**2 * sin - theta_acc * cos) - cart_fr) / total
        tau = 0.02
        x, x_dot = x + tau * x_dot, x_dot + tau * x_acc
        theta, theta_dot = theta + tau * theta_dot, theta_dot + tau * theta_acc
        self.state = np.array([x, x_dot, theta, theta_dot])
        terminated = bool(abs(x) > self.x_threshold or abs(theta) > self.theta_threshold)
        self.t += 1
        success = not terminated and self.t >= SUCCESS_STEPS
        return self.state.astype(np.float32), 1.0, terminated, False, {"is_success": success}

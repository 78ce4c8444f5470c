"""Parameter spaces for domain randomization: named ranges sampled at every reset.

Written in YAML or `--set` as a mapping from parameter name to `[low, high]` (uniform) or
`[low, high, log]` (log-uniform: exp U[log low, log high], for scales such as masses):

    randomize: {length: [0.25, 1.0, log], masspole: [0.05, 0.3], obs_noise: [0, 0.05]}

Names are the env's own physical parameters (`env.unwrapped.PARAMETERS`: our CartPoleParam
and PendulumParam; `mass_scale` and `friction_scale` for MuJoCo models) plus three that
the wrapper applies to any env: `obs_noise` (std of Gaussian sensor noise), `obs_bias`
(a constant sensor offset drawn per episode) and `action_delay` (steps, rounded).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from rlplaybook.core.errors import ConfigError, unknown

WRAPPER_PARAMETERS = {"obs_noise": 0.0, "obs_bias": 0.0, "action_delay": 0.0}
MUJOCO_PARAMETERS = {"mass_scale": 1.0, "friction_scale": 1.0}


@dataclass(frozen=True)
class ParamRange:
    name: str
    low: float
    high: float
    log: bool = False

    def sample(self, rng: np.random.Generator, low: float | None = None, high: float | None = None) -> float:
        lo, hi = (self.low if low is None else low), (self.high if high is None else high)
        if self.log:
            return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))
        return float(rng.uniform(lo, hi))


def env_parameters(env: Any) -> dict[str, float]:
    """Nominal values of every parameter `env` can randomize."""
    inner = env.unwrapped
    if hasattr(inner, "PARAMETERS"):
        own = dict(inner.PARAMETERS)
    elif hasattr(inner, "model") and hasattr(inner.model, "body_mass"):
        own = dict(MUJOCO_PARAMETERS)
    else:
        own = {}
    return {**own, **WRAPPER_PARAMETERS}


def parse_space(spec: Mapping[str, Any], allowed: Mapping[str, float], key: str,
                env_id: str) -> list[ParamRange]:
    """Check a `randomize`-style mapping against the env's parameters; one line per mistake."""
    out = []
    for name, value in spec.items():
        if name not in allowed:
            raise ConfigError(unknown(f"parameter in {key} for env {env_id!r}:", name, allowed))
        items = list(value) if isinstance(value, (list, tuple)) else None
        log = False
        if items is not None and len(items) == 3:
            if str(items[2]).lower() not in ("log", "uniform"):
                raise ConfigError(f"{key}.{name}: third entry {items[2]!r} must be 'log' or 'uniform'")
            log = str(items[2]).lower() == "log"
            items = items[:2]
        if items is None or len(items) != 2:
            raise ConfigError(f"{key}.{name} = {value!r}; expected [low, high] or [low, high, log]")
        try:
            low, high = float(items[0]), float(items[1])
        except (TypeError, ValueError):
            raise ConfigError(f"{key}.{name} = {value!r}; low and high must be numbers") from None
        if not (np.isfinite(low) and np.isfinite(high)):
            raise ConfigError(f"{key}.{name} = {value!r}; low and high must be finite")
        if low > high:
            raise ConfigError(f"{key}.{name}: range [{low:g}, {high:g}] is inverted (low > high)")
        if log and low <= 0:
            raise ConfigError(f"{key}.{name}: log-uniform range [{low:g}, {high:g}] needs low > 0")
        if name in ("obs_noise", "action_delay") and low < 0:
            raise ConfigError(f"{key}.{name}: range [{low:g}, {high:g}] must be >= 0")
        out.append(ParamRange(name, low, high, log))
    return out

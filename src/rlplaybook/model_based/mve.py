"""Model value expansion (Feinberg et al. 2018): the critic's bootstrap value at a real s' is
expanded H steps through a learned dynamics ensemble before the critic's own value takes over,
the seed's

    V_MVE(s') = E[ sum_{k=0}^{H-1} gamma^k r_hat_k + gamma^H V(s_hat_H) ],   s_hat_0 = s',
                a_k ~ the target policy at s_hat_k, (s_hat_{k+1}, r_hat_k) from the model

so the target of a replayed (s, a, r, s') becomes y = r + gamma (1 - terminated) V_MVE(s').
`sac-mve` and `td3-mve` are SAC and TD3 with this bootstrap; everything else is theirs.

    every `model_refresh_every` env steps: refit the ensemble to the replay (replay_dynamics.py)
    each gradient step: the algorithm's own update, with V(s') replaced by V_MVE(s')

Details that keep the target honest:
- The expansion runs under no_grad: model states are constants for the critic (stop-gradient).
- SAC's soft value carries its entropy term along the imagined path:
  r_hat_k - alpha log pi(a_k | s_hat_k); TD3's target-policy smoothing is applied at every step.
- One random ensemble member per row and step, its mean (no sampled noise: H steps of noise
  would only add variance to a target).
- Imagined steps never terminate (no termination model), as in MBPO: right for Pendulum-like
  tasks, wrong for tasks whose episodes end on failure.
- Until the first model fit, and with mve_horizon=0, the target is the algorithm's own.

Logged: mve/horizon, and mve/target_gap = gamma mean |V_MVE(s') - V(s')|, how far the
expansion moves the target from the one-step one (V(s') is computed on the side with the torch
RNG restored, so logging never changes what is learned).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from gymnasium import spaces

from rlplaybook.algos.sac import SAC, SACConfig
from rlplaybook.algos.td3 import TD3, TD3Config
from rlplaybook.core.config import param
from rlplaybook.core.errors import ConfigError, EnvError
from rlplaybook.model_based.replay_dynamics import ReplayDynamics, ReplayDynamicsConfig


@dataclass
class MVEFields(ReplayDynamicsConfig):
    mve_horizon: int = param(3, "model steps H of the expanded critic target (0: the algorithm's own "
                             "target; suggested: 1-5)", min=0, max=100)

    def check_mve(self) -> None:
        self.check_model()
        if self.n_step != 1 or self.prioritized or self.her:
            raise ConfigError(f"model value expansion expands one-step uniform replay targets (allowed: "
                              f"n_step=1, prioritized=false, her=false), got n_step={self.n_step}, "
                              f"prioritized={self.prioritized}, her={self.her}")


class ValueExpansion(ReplayDynamics):
    """Mixin: replaces the algorithm's `bootstrap(next_obs, *args)` with the H-step expansion.
    The algorithm supplies `policy_step(obs, *args) -> (action, entropy term)` and `bootstrap`."""

    reward_streams = frozenset({"reward"})  # the expansion has no cost model

    @classmethod
    def check_spaces(cls, obs_space, action_space) -> None:
        super().check_spaces(obs_space, action_space)
        if not isinstance(obs_space, spaces.Box) or len(obs_space.shape) != 1:
            raise EnvError(f"{cls.name} models flat vector states: needs a 1-D Box observation space, "
                           f"got {obs_space}")

    def init_expansion(self, obs_space, action_space, seed: int) -> None:
        self.init_dynamics(obs_space, action_space, seed)
        self._target_gaps: list[torch.Tensor] = []

    def bootstrap(self, next_obs: torch.Tensor, *args) -> tuple[torch.Tensor, torch.Tensor]:
        horizon, gamma = self.config.mve_horizon, self.config.gamma
        if horizon == 0 or self.fits == 0:
            return super().bootstrap(next_obs, *args)
        s, value, discount, first_action = next_obs, torch.zeros(len(next_obs)), 1.0, None
        for _ in range(horizon):
            action, entropy_term = self.policy_step(s, *args)
            first_action = action if first_action is None else first_action
            s_next, r = self.model_step(s, action, sample=False)
            value = value + discount * (r - entropy_term)
            discount *= gamma
            s = s_next
        tail, _ = super().bootstrap(s, *args)
        value = value + discount * tail
        if self.steps >= self.next_log:  # this round is logged: measure the gap to V(s')
            with torch.random.fork_rng(devices=[]):
                real, _ = super().bootstrap(next_obs, *args)
            self._target_gaps.append((value - real).abs().mean())
        return value, first_action

    def flush_metrics(self) -> dict[str, float]:
        metrics = super().flush_metrics()
        metrics["mve/horizon"] = float(self.config.mve_horizon)
        if self._target_gaps:
            metrics["mve/target_gap"] = float(self.config.gamma * torch.stack(self._target_gaps).mean())
            self._target_gaps = []
        return metrics


@dataclass
class SACMVEConfig(SACConfig, MVEFields):
    def __post_init__(self) -> None:
        super().__post_init__()
        if self.cost_critic:
            raise ConfigError("sac-mve has no cost model to expand a cost critic with: cost_critic=true "
                              "is not supported (use sac)")
        self.check_mve()


class SACMVE(ValueExpansion, SAC):
    name = "sac-mve"
    Config = SACMVEConfig
    checkpointed = SAC.checkpointed + ReplayDynamics.dynamics_checkpointed
    probe_settings: dict[str, Any] = {**SAC.probe_settings, "model_hidden_sizes": (32, 32),
                                      "model_refresh_every": 250}

    def __init__(self, config: SACMVEConfig, obs_space, action_space, n_envs: int, seed: int,
                 total_steps: int = 0) -> None:
        super().__init__(config, obs_space, action_space, n_envs, seed, total_steps)
        self.init_expansion(obs_space, action_space, seed)


@dataclass
class TD3MVEConfig(TD3Config, MVEFields):
    def __post_init__(self) -> None:
        super().__post_init__()
        self.check_mve()


class TD3MVE(ValueExpansion, TD3):
    name = "td3-mve"
    Config = TD3MVEConfig
    checkpointed = TD3.checkpointed + ReplayDynamics.dynamics_checkpointed
    probe_settings: dict[str, Any] = {**TD3.probe_settings, "model_hidden_sizes": (32, 32),
                                      "model_refresh_every": 250}

    def __init__(self, config: TD3MVEConfig, obs_space, action_space, n_envs: int, seed: int,
                 total_steps: int = 0) -> None:
        super().__init__(config, obs_space, action_space, n_envs, seed, total_steps)
        self.init_expansion(obs_space, action_space, seed)

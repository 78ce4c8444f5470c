"""MBPO / Dyna: SAC trained on real transitions mixed with short model rollouts (Janner
et al. 2019; Dyna: Sutton 1991; docs/model_based.md).

    collect `learning_starts` env steps with uniform random actions
    every `model_refresh_every` env steps:
        fit the ensemble to the real replay (early stopping on held-out transitions)
        from `rollout_starts` real states, roll the current policy K steps in the model
        (a random member per rollout and step, sampled from its Gaussian), storing each
        imagined (s, a, r_hat, s') in the imagined buffer       [under no_grad: stop-gradient,
                                                                  model states are constants]
    every env step: `gradient_steps` SAC updates (algos/sac.py, unchanged) on batches of
        batch_size transitions, imagined:real = `imagined_ratio` : 1

Imagined transitions never terminate (no termination model: right for Pendulum-like tasks,
wrong for tasks whose episodes end on failure). The reward is the ensemble's learned one, or
the env's known one (reward=env, model_based.mpc.KNOWN_REWARDS).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from gymnasium import spaces

from rlplaybook.algos.sac import SAC, SACConfig
from rlplaybook.buffers.replay import ReplayBatch
from rlplaybook.core.config import param
from rlplaybook.core.errors import ConfigError, EnvError
from rlplaybook.model_based.replay_dynamics import ReplayDynamics, ReplayDynamicsConfig


@dataclass
class MBPOConfig(SACConfig, ReplayDynamicsConfig):
    rollout_length: int = param(1, "model rollout length K (suggested: 1-5)", min=1)
    imagined_ratio: float = param(5.0, "imagined transitions per real one in each SAC batch", min=0.0)
    rollout_starts: int = param(2_000, "real start states of the model rollouts per refresh", min=1)
    imagined_retain: int = param(4, "refreshes of imagined data kept", min=1)

    def __post_init__(self) -> None:
        super().__post_init__()
        self.check_model()
        if self.n_step != 1:
            raise ConfigError(f"mbpo needs n_step=1 (imagined transitions are one step), got {self.n_step}")
        if self.prioritized or self.her:
            raise ConfigError("mbpo mixes uniform real and imagined batches: prioritized=true and her=true "
                              "are not supported")


class MBPO(ReplayDynamics, SAC):
    name = "mbpo"
    Config = MBPOConfig
    trainer_defaults: dict[str, Any] = {"n_envs": 1, "total_steps": 20_000}
    reward_streams = frozenset({"reward"})  # its update has no cost critic (SAC's cost_critic refused)
    checkpointed = SAC.checkpointed + ReplayDynamics.dynamics_checkpointed + (
        "imagined_obs", "imagined_actions", "imagined_rewards", "imagined_next_obs")
    probe_settings: dict[str, Any] = {**SAC.probe_settings, "model_hidden_sizes": (32, 32),
                                      "model_refresh_every": 250}

    @classmethod
    def check_spaces(cls, obs_space, action_space) -> None:
        super().check_spaces(obs_space, action_space)
        if not isinstance(obs_space, spaces.Box) or len(obs_space.shape) != 1:
            raise EnvError(f"{cls.name} models flat vector states: needs a 1-D Box observation space, "
                           f"got {obs_space}")

    def __init__(self, config: MBPOConfig, obs_space, action_space, n_envs: int, seed: int,
                 total_steps: int = 0) -> None:
        super().__init__(config, obs_space, action_space, n_envs, seed, total_steps)
        self.init_dynamics(obs_space, action_space, seed)
        c = config
        capacity = c.rollout_starts * c.rollout_length * c.imagined_retain
        self.imagined_obs = torch.zeros(capacity, self.obs_dim)
        self.imagined_actions = torch.zeros(capacity, self.action_dim)
        self.imagined_rewards = torch.zeros(capacity)
        self.imagined_next_obs = torch.zeros(capacity, self.obs_dim)
        self.imagined_pos, self.imagined_size = 0, 0
        self.n_real = max(1, round(c.batch_size / (1.0 + c.imagined_ratio)))

    # ---- experience: after each refit of the model, refresh the imagined data ------------
    def after_fit(self) -> None:
        self.imagine()

    @torch.no_grad()
    def imagine(self) -> None:
        """K-step rollouts of the current policy in the model, all starts at once (no_grad: the
        critic and actor later treat these states as constants, seed's stop-gradient)."""
        s = self.buffer.sample(self.config.rollout_starts).obs
        for _ in range(self.config.rollout_length):
            a = self.actor(s).sample()
            s_next, r = self.model_step(s, a, sample=True)
            self.store_imagined(s, a, r, s_next)
            s = s_next

    def store_imagined(self, s, a, r, s_next) -> None:
        n, cap = len(s), len(self.imagined_rewards)
        idx = (self.imagined_pos + torch.arange(n)) % cap
        self.imagined_obs[idx], self.imagined_actions[idx] = s, a
        self.imagined_rewards[idx], self.imagined_next_obs[idx] = r, s_next
        self.imagined_pos = int((self.imagined_pos + n) % cap)
        self.imagined_size = min(cap, self.imagined_size + n)

    # ---- learning: SAC's gradient step on a real + imagined batch -----------------------
    def learn(self, batch: ReplayBatch, record: bool) -> dict[str, torch.Tensor]:
        if self.imagined_size == 0 or self.n_real >= self.config.batch_size:
            return super().learn(batch, record)
        n_real, n_img = self.n_real, self.config.batch_size - self.n_real
        idx = torch.from_numpy(self.rng.integers(0, self.imagined_size, n_img))
        mixed = ReplayBatch(
            obs=torch.cat([batch.obs[:n_real], self.imagined_obs[idx]]),
            actions=torch.cat([batch.actions[:n_real], self.imagined_actions[idx]]),
            rewards=torch.cat([batch.rewards[:n_real], self.imagined_rewards[idx]]),
            next_obs=torch.cat([batch.next_obs[:n_real], self.imagined_next_obs[idx]]),
            discounts=torch.cat([batch.discounts[:n_real], self.imagined_discounts(idx)]),
            weights=torch.ones(n_real + n_img),
            slots=batch.slots[:n_real],
            extras={},
        )
        return super().learn(mixed, record)

    def imagined_discounts(self, idx: torch.Tensor) -> torch.Tensor:
        """gamma for every imagined row (they never terminate); MOReL's HALT rows end theirs
        (offline/morel.py)."""
        return torch.full((len(idx),), self.config.gamma)

    def flush_metrics(self) -> dict[str, float]:
        metrics = super().flush_metrics()
        c = self.config
        used = self.imagined_size > 0
        metrics.update({
            "mbpo/rollout_K": float(c.rollout_length),
            "mbpo/imagined_real_ratio": (c.batch_size - self.n_real) / self.n_real if used else 0.0,
            "mbpo/imagined_size": float(self.imagined_size),
        })
        return metrics

    # ---- persistence ------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        state = super().state_dict()
        state["mbpo"] = {"imagined_pos": self.imagined_pos, "imagined_size": self.imagined_size}
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        m = state["mbpo"]
        self.imagined_pos, self.imagined_size = int(m["imagined_pos"]), int(m["imagined_size"])


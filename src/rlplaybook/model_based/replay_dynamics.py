"""A dynamics ensemble refitted to an off-policy agent's own replay on a schedule: the part
MBPO (imagined transitions) and model value expansion (expanded critic targets) share.

    from `learning_starts` on, every `model_refresh_every` env steps, before the next update:
        fit the ensemble to the whole replay (model_based/ensemble.py, held-out early stopping)
        then `after_fit()` (MBPO refreshes its imagined data; MVE needs nothing)

`model_step` is one step of the model from a batch of states: a random member per row (the
ensemble's epistemic spread, as MBPO samples it), its mean or a draw from its Gaussian, and
the learned reward or the env's known one (reward=env).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import torch

from rlplaybook.core.config import param
from rlplaybook.model_based.ensemble import EnsembleConfig, ProbabilisticEnsemble, fit_ensemble, replay_arrays
from rlplaybook.model_based.mpc import known_reward_for, unit_to_env


@dataclass
class ReplayDynamicsConfig(EnsembleConfig):
    model_refresh_every: int = param(250, "env steps between model refits and imagined-data refreshes "
                                     "(suggested: 250-1000)", min=1)
    reward: Literal["learned", "env"] = param("learned", "learned reward head, or the env's own "
                                              "(Pendulum-v1)")


class ReplayDynamics:
    """Mixin for an OffPolicyAgent subclass (list it first: `class MBPO(ReplayDynamics, SAC)`)."""

    dynamics_checkpointed = ("model", "model_optimizer")

    def init_dynamics(self, obs_space, action_space, seed: int) -> None:
        c = self.config
        self.obs_dim, self.action_dim = obs_space.shape[0], action_space.shape[0]
        self.model = ProbabilisticEnsemble(self.obs_dim, self.action_dim, c.ensemble_size,
                                           c.model_hidden_sizes, c.model_activation)
        self.model_optimizer = torch.optim.Adam(self.model.parameters(), lr=c.model_lr,
                                                weight_decay=c.model_weight_decay)
        self.model_generator = torch.Generator().manual_seed(seed + 2)
        self.fits, self.steps_at_fit, self.refresh_due = 0, 0, False
        self.known_reward = None
        self.model_metrics: dict[str, float] = {}

    def bind_env(self, env) -> None:
        super().bind_env(env)
        if self.config.reward == "env":
            self.known_reward = known_reward_for(env)

    def observe(self, tr) -> None:
        super().observe(tr)
        c = self.config
        if self.steps >= c.learning_starts and (
                self.fits == 0 or self.steps - self.steps_at_fit >= c.model_refresh_every):
            self.refresh_due = True

    def update(self) -> dict[str, float] | None:
        if self.refresh_due and self.ready():
            self.refresh_due = False
            self.model_metrics = fit_ensemble(self.model, self.model_optimizer, replay_arrays(self.buffer),
                                              self.config, self.rng)
            self.fits += 1
            self.steps_at_fit = self.steps
            self.after_fit()
        return super().update()

    def after_fit(self) -> None:
        """Called after every refit, before the update that follows it."""

    @torch.no_grad()
    def model_step(self, s: torch.Tensor, a: torch.Tensor, sample: bool) -> tuple[torch.Tensor, torch.Tensor]:
        """(s', r) for states s [B, d] and unit-box actions a [B, |A|], one random member per row."""
        mean, std = self.model.predict(s, a)  # [E, B, d + 1]
        rows = torch.arange(len(s))
        member = torch.randint(self.model.members, (len(s),), generator=self.model_generator)
        y = mean[member, rows]
        if sample:
            y = y + std[member, rows] * torch.randn(y.shape, generator=self.model_generator)
        r = self.known_reward(s, unit_to_env(self.box, a)) if self.known_reward is not None \
            else y[:, self.obs_dim]
        return s + y[:, : self.obs_dim], r

    def flush_metrics(self) -> dict[str, float]:
        metrics = super().flush_metrics()
        metrics.update(self.model_metrics)
        metrics["model/refresh_interval"] = float(self.config.model_refresh_every)
        return metrics

    def state_dict(self) -> dict[str, Any]:
        state = super().state_dict()
        state["dynamics"] = {"fits": self.fits, "steps_at_fit": self.steps_at_fit,
                             "refresh_due": self.refresh_due,
                             "model_generator": self.model_generator.get_state()}
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        d = state["dynamics"]
        self.fits, self.steps_at_fit = int(d["fits"]), int(d["steps_at_fit"])
        self.refresh_due = bool(d["refresh_due"])
        self.model_generator.set_state(d["model_generator"])

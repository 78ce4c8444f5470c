"""Implicit Q-Learning (Kostrikov, Nair & Levine 2021, "Offline Reinforcement Learning with
Implicit Q-Learning"): never queries Q on an action outside the dataset.

Per gradient step, on a dataset batch (actions in the unit box):
1. Value, expectile regression on the target critics (eq. 5):
       minimise E[|tau - 1(u < 0)| u^2],  u = min_j Q_target_j(s, a) - V(s)
2. Critics (eq. 6): minimise (Q_i(s, a) - (r + gamma (1 - terminated) V(s')))^2
3. Actor, advantage-weighted regression (eq. 7):
       maximise E[min(exp(beta (Q_target(s, a) - V(s))), 100) log pi(a|s)]
   pi(a|s) = N(tanh(MLP(s)), diag sigma^2) with a state-independent sigma; greedy = the mean.
4. Polyak-average the target critics with rate tau.
With behaviour_kl > 0, step 3 adds lambda (KL(pi || pi_beta) - epsilon) (offline/behaviour.py).
Defaults: the paper's locomotion settings (tau 0.7, beta 3.0, Adam 3e-4, 2x256, batch 256).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from rlplaybook.algos.off_policy import FlatParameters, make_adam, polyak_update
from rlplaybook.core.config import param
from rlplaybook.nets.mlp import MLP
from rlplaybook.nets.q_networks import LOG_STD_MAX, LOG_STD_MIN, ObsFlattener, twin_q_with_target
from rlplaybook.offline.base import OfflineAgent, OfflineConfig, offline_stats
from rlplaybook.offline.behaviour import BehaviourKL, BehaviourKLConfig, behaviour_penalty, behaviour_step


@dataclass
class IQLConfig(BehaviourKLConfig, OfflineConfig):
    expectile: float = param(
        0.7, "expectile tau of the value regression (0.5: the mean)", min=0.5, max=1.0, min_exclusive=False
    )
    beta: float = param(3.0, "inverse temperature of the advantage weights", min=0.0)
    max_weight: float = param(100.0, "clip of the advantage weights exp(beta A)", min=0.0, min_exclusive=True)
    tau: float = param(0.005, "Polyak rate of the target critics", min=0.0, max=1.0, min_exclusive=True)


class GaussianActor(nn.Module):
    """N(tanh(MLP(s)), diag exp(log_std)^2), log_std one learned vector (IQL's policy)."""

    def __init__(self, obs_space, action_dim: int, hidden_sizes, activation: str) -> None:
        super().__init__()
        self.flatten = ObsFlattener(obs_space)
        self.net = MLP(self.flatten.out_dim, hidden_sizes, action_dim, activation)
        self.log_std = nn.Parameter(torch.zeros(action_dim))

    def forward(self, obs) -> tuple[torch.Tensor, torch.Tensor]:
        return torch.tanh(self.net(self.flatten(obs))), self.log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)

    @staticmethod
    def log_prob(mean: torch.Tensor, log_std: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        z = (action - mean) / log_std.exp()
        return (-0.5 * z.pow(2) - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)


class ValueNet(nn.Module):
    def __init__(self, obs_space, hidden_sizes, activation: str) -> None:
        super().__init__()
        self.flatten = ObsFlattener(obs_space)
        self.net = MLP(self.flatten.out_dim, hidden_sizes, 1, activation)

    def forward(self, obs) -> torch.Tensor:
        return self.net(self.flatten(obs)).squeeze(-1)


def expectile_loss(u: torch.Tensor, tau: float) -> torch.Tensor:
    """E[|tau - 1(u < 0)| u^2]: tau > 0.5 weighs positive errors more, so V tends to an upper
    expectile of Q over the dataset's actions (eq. 5)."""
    return (torch.where(u < 0, 1.0 - tau, tau) * u.pow(2)).mean()


class IQL(OfflineAgent):
    name = "iql"
    Config = IQLConfig
    checkpointed = (
        "actor",
        "critic",
        "critic_target",
        "value",
        "actor_optimizer",
        "critic_optimizer",
        "value_optimizer",
    )

    def __init__(
        self, config: IQLConfig, obs_space, action_space, n_envs: int, seed: int, total_steps: int = 0
    ) -> None:
        super().__init__(config, obs_space, action_space, n_envs, seed, total_steps)
        dim, hidden, act = self.action_dim, config.hidden_sizes, config.activation
        self.actor = GaussianActor(obs_space, dim, hidden, act)
        self.critic, self.critic_target = twin_q_with_target(obs_space, dim, hidden, act)
        self.value = ValueNet(obs_space, hidden, act)
        self.actor_optimizer = make_adam(self.actor, lr=config.lr)
        self.critic_optimizer = make_adam(self.critic, lr=config.lr)
        self.value_optimizer = make_adam(self.value, lr=config.lr)
        self.critic_target_params = FlatParameters(self.critic_target)
        if config.behaviour_kl > 0:  # built last: the learner's own initialisation is unchanged
            self.behaviour = BehaviourKL(
                config,
                GaussianActor(obs_space, dim, hidden, act),
                lambda actor, obs: actor(obs),
                lambda actor, obs, actions: GaussianActor.log_prob(*actor(obs), actions),
            )
            self.checkpointed = (*self.checkpointed, "behaviour")

    def unit_action(self, obs: torch.Tensor, deterministic: bool) -> torch.Tensor:
        mean, log_std = self.actor(obs)
        if deterministic:
            return mean
        return (mean + log_std.exp() * torch.randn_like(mean)).clamp(-1.0, 1.0)

    def q_value(self, obs, action):
        return self.critic(obs, action).min(0).values

    def gradient_step(self, batch, record: bool) -> dict[str, Any]:
        c = self.config
        with torch.no_grad():
            q_target = self.critic_target(batch.obs, batch.actions).min(0).values
        v = self.value(batch.obs)
        advantage = q_target - v
        value_loss = expectile_loss(advantage, c.expectile)
        self.step_optimizer(self.value_optimizer, value_loss)

        with torch.no_grad():  # the value target never takes a max over actions
            target = batch.rewards + batch.discounts * self.value(batch.next_obs)
        q = self.critic(batch.obs, batch.actions)
        critic_losses = (q - target).pow(2).mean(1)
        self.step_optimizer(self.critic_optimizer, critic_losses.sum())

        raw_weights = torch.exp(c.beta * advantage.detach())
        weights = raw_weights.clamp(max=c.max_weight)
        behaviour_stats = behaviour_step(self, batch.obs, batch.actions)
        mean, log_std = self.actor(batch.obs)
        kl_term, kl_stats = behaviour_penalty(self, mean, log_std.expand_as(mean), batch.obs)
        actor_loss = -(weights * GaussianActor.log_prob(mean, log_std, batch.actions)).mean() + kl_term
        self.step_optimizer(self.actor_optimizer, actor_loss)
        polyak_update(self.critic_optimizer.flat, self.critic_target_params, c.tau)
        if not record:
            return {}
        with torch.no_grad():
            q_pi = self.critic(batch.obs, mean.detach()).min(0).values
            return {
                **offline_stats(q.min(0).values, q_pi, mean, batch.actions),
                **behaviour_stats,
                **kl_stats,
                "iql/value_loss": value_loss.detach(),
                "iql/critic_loss": critic_losses.sum().detach(),
                "iql/actor_loss": actor_loss.detach(),
                "iql/advantage_mean": advantage.detach().mean(),
                "iql/adv_weight_mean": weights.mean(),
                "iql/adv_weight_max": weights.max(),
                "iql/weight_clipped_fraction": (raw_weights > c.max_weight).float().mean(),
                "iql/v_mean": v.detach().mean(),
                "iql/policy_std_mean": log_std.exp().mean(),
            }

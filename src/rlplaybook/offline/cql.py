"""Conservative Q-Learning on SAC (Kumar et al. 2020, "Conservative Q-Learning for Offline
Reinforcement Learning"), CQL(H) for continuous actions.

Per gradient step, on a dataset batch (actions in the unit box):
1. Critics: SAC's TD loss (target r + gamma (1 - terminated) min_j Q_target_j(s', a'),
   a' ~ pi(.|s'), no entropy term in the backup) plus the conservative penalty (eq. 4)
       cql_alpha * E_s[ log sum_a exp Q_i(s, a) - E_{a~data} Q_i(s, a) ],
   the log-sum-exp estimated by importance sampling (appendix F) over n_actions uniform
   actions (density 0.5^d), n_actions from pi(.|s) and n_actions from pi(.|s'):
       log( 1/3N sum [exp(Q(s, a_unif) - log 0.5^d), exp(Q(s, a_pi) - log pi(a_pi|s)), ...] )
   (the constant log 3N is dropped: it has no gradient).
2. Actor and temperature: SAC's (minimise E[alpha log pi(a|s) - min_j Q_j(s, a)]; alpha to
   the target entropy -|A|), actor Adam rate 1e-4 (the paper's).
3. Polyak-average the target critics with rate tau.
With behaviour_kl > 0, step 2's actor loss adds lambda (KL(pi || pi_beta) - epsilon)
(offline/behaviour.py).
`cql/conservative_gap` is the penalty before its weight: how far Q on other actions sits
above Q on the data's (positive: not yet conservative; it falls as the critic learns).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch

from rlplaybook.algos.off_policy import FlatParameters, make_adam, polyak_update
from rlplaybook.algos.sac import Temperature
from rlplaybook.core.config import param
from rlplaybook.nets.q_networks import SquashedGaussianActor, twin_q_with_target
from rlplaybook.offline.base import OfflineAgent, OfflineConfig, offline_stats
from rlplaybook.offline.behaviour import BehaviourKL, BehaviourKLConfig, behaviour_penalty, behaviour_step


@dataclass
class CQLConfig(BehaviourKLConfig, OfflineConfig):
    cql_alpha: float = param(5.0, "weight of the conservative penalty (paper, Gym tasks: 5)", min=0.0)
    n_actions: int = param(10, "actions sampled per state and source for the log-sum-exp", min=1)
    actor_lr: float = param(
        1e-4, "Adam rate of the actor and temperature (paper: 1e-4)", min=0.0, min_exclusive=True
    )
    tau: float = param(0.005, "Polyak rate of the target critics", min=0.0, max=1.0, min_exclusive=True)
    alpha_init: float = param(1.0, "initial SAC temperature alpha", min=0.0, min_exclusive=True)
    learn_alpha: bool = param(True, "learn alpha towards the target entropy -|A|")


def pre_squash(actor, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    normal = actor(obs).normal
    return normal.mean, normal.log_std


def repeat(obs: torch.Tensor, n: int) -> torch.Tensor:
    """n copies of the batch stacked: [n * B, ...], copy k of row b at k * B + b."""
    return obs.repeat(n, *([1] * (obs.dim() - 1)))


class CQL(OfflineAgent):
    name = "cql"
    Config = CQLConfig
    checkpointed = (
        "actor",
        "critic",
        "critic_target",
        "temperature",
        "actor_optimizer",
        "critic_optimizer",
        "alpha_optimizer",
    )

    def __init__(
        self, config: CQLConfig, obs_space, action_space, n_envs: int, seed: int, total_steps: int = 0
    ) -> None:
        super().__init__(config, obs_space, action_space, n_envs, seed, total_steps)
        dim, hidden, act = self.action_dim, config.hidden_sizes, config.activation
        self.actor = SquashedGaussianActor(obs_space, dim, hidden, act)
        self.critic, self.critic_target = twin_q_with_target(obs_space, dim, hidden, act)
        self.temperature = Temperature(config.alpha_init)
        self.target_entropy = -float(dim)
        self.actor_optimizer = make_adam(self.actor, lr=config.actor_lr)
        self.critic_optimizer = make_adam(self.critic, lr=config.lr)
        self.alpha_optimizer = make_adam(self.temperature, lr=config.actor_lr)
        self.critic_target_params = FlatParameters(self.critic_target)
        if config.behaviour_kl > 0:  # built last: the learner's own initialisation is unchanged
            self.behaviour = BehaviourKL(
                config,
                SquashedGaussianActor(obs_space, dim, hidden, act),
                pre_squash,
                lambda actor, obs, actions: actor(obs).log_prob(actions),
            )
            self.checkpointed = (*self.checkpointed, "behaviour")

    def unit_action(self, obs: torch.Tensor, deterministic: bool) -> torch.Tensor:
        dist = self.actor(obs)
        return dist.mode() if deterministic else dist.sample()

    def q_value(self, obs, action):
        return self.critic(obs, action).min(0).values

    def sampled_q(self, obs: torch.Tensor, source_obs: torch.Tensor) -> torch.Tensor:
        """Q_i(s, a) - log pi(a|s_source) for n_actions a ~ pi(.|s_source) per state: [2, N, B]."""
        n, batch = self.config.n_actions, len(obs)
        with torch.no_grad():
            action, log_prob = self.actor(repeat(source_obs, n)).rsample_with_log_prob()
        q = self.critic(repeat(obs, n), action)
        return (q - log_prob).view(2, n, batch)

    def gradient_step(self, batch, record: bool) -> dict[str, Any]:
        c = self.config
        alpha = self.temperature.log_alpha.detach().exp()
        n, size = c.n_actions, len(batch.rewards)
        with torch.no_grad():
            next_action, _ = self.actor(batch.next_obs).rsample_with_log_prob()
            target = (
                batch.rewards
                + batch.discounts * self.critic_target(batch.next_obs, next_action).min(0).values
            )
        q = self.critic(batch.obs, batch.actions)  # [2, B]
        td_losses = (q - target).pow(2).mean(1)
        # the conservative penalty: log-sum-exp over other actions minus Q on the data's
        uniform = torch.rand(n * size, self.action_dim) * 2.0 - 1.0
        q_uniform = self.critic(repeat(batch.obs, n), uniform).view(2, n, size) - self.action_dim * math.log(
            0.5
        )
        q_all = torch.cat(
            [q_uniform, self.sampled_q(batch.obs, batch.obs), self.sampled_q(batch.obs, batch.next_obs)],
            dim=1,
        )
        gap = torch.logsumexp(q_all, dim=1) - q  # [2, B]
        critic_loss = td_losses.sum() + c.cql_alpha * gap.mean(1).sum()
        self.step_optimizer(self.critic_optimizer, critic_loss)

        behaviour_stats = behaviour_step(self, batch.obs, batch.actions)
        dist = self.actor(batch.obs)
        action, log_prob = dist.rsample_with_log_prob()
        self.critic.requires_grad_(False)
        q_pi = self.critic(batch.obs, action).min(0).values
        self.critic.requires_grad_(True)
        kl_term, kl_stats = behaviour_penalty(self, dist.normal.mean, dist.normal.log_std, batch.obs)
        actor_loss = (alpha * log_prob - q_pi).mean() + kl_term
        self.step_optimizer(self.actor_optimizer, actor_loss)
        if c.learn_alpha:
            alpha_loss = -(
                self.temperature.log_alpha.exp() * (log_prob.detach() + self.target_entropy)
            ).mean()
            self.step_optimizer(self.alpha_optimizer, alpha_loss)
        polyak_update(self.critic_optimizer.flat, self.critic_target_params, c.tau)
        if not record:
            return {}
        return {
            **offline_stats(q.min(0).values, q_pi, dist.mode(), batch.actions),
            **behaviour_stats,
            **kl_stats,
            "cql/conservative_gap": gap.detach().mean(),
            "cql/td_loss": td_losses.sum().detach(),
            "cql/critic_loss": critic_loss.detach(),
            "cql/actor_loss": actor_loss.detach(),
            "cql/alpha": alpha,
            "cql/policy_entropy": -log_prob.detach().mean(),
        }

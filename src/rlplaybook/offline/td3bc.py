"""TD3+BC (Fujimoto & Gu 2021, "A Minimalist Approach to Offline Reinforcement Learning"):
TD3 with a behaviour-cloning term in the actor loss and normalised states.

Per gradient step, on a dataset batch (states normalised by the dataset's mean and std,
actions in the unit box):
1. Critics, as TD3: a' = clip(mu_target(s') + clip(N(0, sigma~), -c, c), -1, 1),
   y = r + gamma (1 - terminated) min_j Q_target_j(s', a'); minimise (Q_i(s, a) - y)^2
2. Every policy_delay steps, the actor (eq. 3):
       maximise E[lambda Q_1(s, mu(s)) - (mu(s) - a)^2],  lambda = alpha / mean|Q_1(s, mu(s))|
   (lambda detached), then Polyak-average actor and critic targets.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch

from rlplaybook.algos.off_policy import polyak_update
from rlplaybook.algos.td3 import build_td3_networks
from rlplaybook.core.config import param
from rlplaybook.offline.base import OfflineAgent, OfflineConfig, offline_stats


@dataclass
class TD3BCConfig(OfflineConfig):
    alpha: float = param(2.5, "weight of the Q term, lambda = alpha / mean|Q| (paper: 2.5)", min=0.0)
    normalize_obs: bool = param(True, "normalise states by the dataset's mean and std (paper: on)")
    tau: float = param(0.005, "Polyak rate of the target networks", min=0.0, max=1.0, min_exclusive=True)
    policy_delay: int = param(2, "critic steps per actor (and target) update", min=1)
    target_policy_noise: float = param(0.2, "target smoothing noise std sigma~", min=0.0)
    target_noise_clip: float = param(0.5, "clip of the target smoothing noise c", min=0.0)
    action_noise: float = param(0.1, "exploration noise std when fine-tuned online", min=0.0)


class TD3BC(OfflineAgent):
    name = "td3bc"
    Config = TD3BCConfig
    checkpointed = ("actor", "actor_target", "critic", "critic_target", "actor_optimizer", "critic_optimizer")

    def __init__(
        self, config: TD3BCConfig, obs_space, action_space, n_envs: int, seed: int, total_steps: int = 0
    ) -> None:
        super().__init__(config, obs_space, action_space, n_envs, seed, total_steps)
        build_td3_networks(self, obs_space, self.action_dim, config)
        self._actor_stats: dict[str, torch.Tensor] = {}

    def unit_action(self, obs: torch.Tensor, deterministic: bool) -> torch.Tensor:
        action = self.actor(obs)
        if deterministic:
            return action
        return (action + self.config.action_noise * torch.randn_like(action)).clamp(-1.0, 1.0)

    def q_value(self, obs, action):
        return self.critic(obs, action).min(0).values

    def gradient_step(self, batch, record: bool) -> dict[str, Any]:
        c = self.config
        with torch.no_grad():  # TD3's target: smoothed target action, clipped double Q
            noise = (torch.randn_like(batch.actions) * c.target_policy_noise).clamp(
                -c.target_noise_clip, c.target_noise_clip
            )
            next_action = (self.actor_target(batch.next_obs) + noise).clamp(-1.0, 1.0)
            target = (
                batch.rewards
                + batch.discounts * self.critic_target(batch.next_obs, next_action).min(0).values
            )
        q = self.critic(batch.obs, batch.actions)
        critic_losses = (q - target).pow(2).mean(1)
        self.step_optimizer(self.critic_optimizer, critic_losses.sum())

        if self.gradient_steps % c.policy_delay == 0:
            action = self.actor(batch.obs)
            self.critic.requires_grad_(False)
            q_pi = self.critic(batch.obs, action)[0]
            self.critic.requires_grad_(True)
            lam = c.alpha / q_pi.abs().mean().detach()  # scale-free Q term (eq. 3)
            bc_loss = (action - batch.actions).pow(2).mean()
            actor_loss = -lam * q_pi.mean() + bc_loss
            self.step_optimizer(self.actor_optimizer, actor_loss)
            polyak_update(self.actor_optimizer.flat, self.actor_target_params, c.tau)
            polyak_update(self.critic_optimizer.flat, self.critic_target_params, c.tau)
            self._actor_stats = {
                "td3bc/actor_loss": actor_loss.detach(),
                "td3bc/bc_loss": bc_loss.detach(),
                "td3bc/lambda": lam,
                **offline_stats(q[0], q_pi, action, batch.actions),
            }
        if not record:
            return {}
        return {
            **self._actor_stats,
            "td3bc/critic1_loss": critic_losses[0].detach(),
            "td3bc/critic2_loss": critic_losses[1].detach(),
            "td3bc/target_mean": target.mean(),
        }

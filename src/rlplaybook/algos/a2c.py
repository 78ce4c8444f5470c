"""Advantage actor-critic, synchronous (A2C: the synchronous form of Mnih et al. 2016, A3C;
docs/policy_gradients.md).

Every n_steps (5 by default) in each env: one gradient step on
    -log pi(a|s) A_hat + c_v (V(s) - V_hat)^2 - c_e H(pi)
with A_hat the n-step (GAE lambda = 1) advantage over the short rollout.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch

from rlplaybook.algos.on_policy import OnPolicyAgent, OnPolicyConfig
from rlplaybook.core.config import param
from rlplaybook.core.returns import normalize_advantages


@dataclass
class A2CConfig(OnPolicyConfig):
    n_steps: int = param(5, "env steps per env between updates", min=1)
    gae_lambda: float = param(1.0, "GAE lambda (1: plain n-step returns)", min=0.0, max=1.0)
    lr: float = param(7e-4, "learning rate (initial, if scheduled)", min=0.0, min_exclusive=True)
    optimizer: Literal["rmsprop", "adam"] = param("rmsprop", "optimizer (RMSprop as in A3C/A2C)")
    normalize_advantages: bool = param(False, "normalise advantages over the rollout")


class A2C(OnPolicyAgent):
    name = "a2c"
    Config = A2CConfig
    probe_settings = {**OnPolicyAgent.probe_settings, "n_steps": 5, "total_steps": 12_000}

    def make_optimizer(self) -> torch.optim.Optimizer:
        if self.config.optimizer == "rmsprop":
            return torch.optim.RMSprop(self.net.parameters(), lr=self.config.lr, alpha=0.99, eps=1e-5)
        return torch.optim.Adam(self.net.parameters(), lr=self.config.lr, eps=1e-5)

    def learn(self) -> dict[str, float]:
        c = self.config
        lr = self.scheduled_lr()
        ent_coef = self.scheduled_ent_coef()
        batch, dist, value = next(self.minibatch_views(c.n_steps * self.n_envs))
        adv = normalize_advantages(batch.advantages) if c.normalize_advantages else batch.advantages
        # the policy gradient with the advantage as its weight (Mnih et al. 2016, A3C)
        policy_loss = -(dist.log_prob(batch.actions) * adv).mean()
        value_loss = (value - batch.returns).pow(2).mean()
        entropy = dist.entropy().mean()
        loss = policy_loss + c.vf_coef * value_loss - ent_coef * entropy
        grad_norm = self.gradient_step(loss)
        return {
            "a2c/policy_loss": policy_loss.item(),
            "a2c/value_loss": value_loss.item(),
            "a2c/entropy": entropy.item(),
            "optim/grad_norm": grad_norm,
            "optim/lr_policy": lr,
            **self.rollout_stats(),
        }

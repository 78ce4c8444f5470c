"""Proximal Policy Optimisation with GAE (seed §"PPO: stable actor-critic updates").

1. Run the policy for n_steps in each of n_envs envs (the Trainer's loop; `OnPolicyAgent`
   stores obs, actions, rewards, V(s) and log pi_old(a|s)).
2. GAE(gamma, lambda) advantages, normalised per minibatch.
3. n_epochs passes of shuffled minibatches minimising
       -L_clip + c_v (V - V_hat)^2 - c_e H(pi)
4. theta_old <- theta, repeat.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch

from rlplaybook.algos.on_policy import OnPolicyAgent, OnPolicyConfig
from rlplaybook.core.config import param
from rlplaybook.core.errors import ConfigError
from rlplaybook.core.schedules import anneal


@dataclass
class PPOConfig(OnPolicyConfig):
    n_epochs: int = param(10, "passes over each rollout (seed: 3-10)", min=1)
    batch_size: int = param(256, "minibatch size (seed: 64-256)", min=1)
    clip_eps: float = param(0.2, "clip range epsilon of the probability ratio", min=0.0, min_exclusive=True)
    clip_schedule: Literal["constant", "linear"] = param("constant", "clip range decay to 0")
    clip_value: float | None = param(None, "clip V around its old value by this (None: off)", min=0.0)
    normalize_advantages: bool = param(True, "normalise advantages per minibatch")
    target_kl: float | None = param(None, "stop the epochs early once approx KL exceeds this", min=0.0)

    def __post_init__(self) -> None:
        if self.batch_size < 2 and self.normalize_advantages:
            raise ConfigError(f"batch_size {self.batch_size} is too small to normalise advantages (>= 2)")


class PPO(OnPolicyAgent):
    name = "ppo"
    Config = PPOConfig
    probe_settings = {**OnPolicyAgent.probe_settings, "batch_size": 64, "n_epochs": 4}

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        from rlplaybook.algos.ppo_fast import FastPPOUpdate, supports_fast_update  # imports this module

        # the same update with hand-derived gradients for plain MLP policies (None: autograd)
        self.fast_update = FastPPOUpdate(self) if supports_fast_update(self) else None

    def learn(self) -> dict[str, float]:
        if self.fast_update is not None and self.fast_update.applies():
            return self.fast_update.learn()
        c = self.config
        lr = self.scheduled_lr()
        ent_coef = self.scheduled_ent_coef()
        clip = anneal(c.clip_schedule, c.clip_eps, 0.0, self.progress) or 1e-8
        losses, log_ratios, grad_norms = [], [], []
        epochs_run = 0
        for _ in range(c.n_epochs):
            epoch_start = len(log_ratios)
            for mb, dist, value in self.minibatch_views(c.batch_size):
                log_ratio = dist.log_prob(mb.actions) - mb.old_log_probs
                ratio = log_ratio.exp()
                adv = mb.advantages
                if c.normalize_advantages:
                    adv = (adv - adv.mean()) / (adv.std() + 1e-8)
                # clipped surrogate objective, seed §PPO
                policy_loss = -torch.min(ratio * adv, ratio.clamp(1.0 - clip, 1.0 + clip) * adv).mean()
                if c.clip_value is None:
                    value_loss = (value - mb.returns).pow(2).mean()
                else:  # pessimistic max of clipped and unclipped errors
                    clipped = mb.old_values + (value - mb.old_values).clamp(-c.clip_value, c.clip_value)
                    value_loss = torch.max((value - mb.returns).pow(2), (clipped - mb.returns).pow(2)).mean()
                entropy = dist.entropy().mean()
                loss = policy_loss + c.vf_coef * value_loss - ent_coef * entropy
                grad_norms.append(self.gradient_step(loss))
                # diagnostics are reduced once after the epochs, not per minibatch
                losses.append(torch.stack([policy_loss, value_loss, entropy]).detach())
                log_ratios.append(log_ratio.detach())
            epochs_run += 1
            if c.target_kl is not None and approx_kl(torch.cat(log_ratios[epoch_start:])) > c.target_kl:
                break
        policy_loss, value_loss, entropy = torch.stack(losses).mean(0).tolist()
        log_ratio = torch.cat(log_ratios)
        metrics = {
            "ppo/policy_loss": policy_loss,
            "ppo/value_loss": value_loss,
            "ppo/entropy": entropy,
            "ppo/approx_kl": approx_kl(log_ratio),
            "ppo/kl_mean": float(-log_ratio.mean()),  # k1 estimator of KL(old || new)
            "ppo/clip_fraction": float(((log_ratio.exp() - 1.0).abs() > clip).float().mean()),
            "optim/grad_norm": sum(grad_norms) / len(grad_norms),
        }
        metrics.update(self.update_context(lr, clip, ent_coef, epochs_run))
        return metrics

    def update_context(self, lr: float, clip: float, ent_coef: float, epochs_run: int) -> dict[str, float]:
        """Rollout statistics and the schedules' current values, logged with every update."""
        return {**self.rollout_stats(), "optim/lr_policy": lr, "ppo/clip_range": clip,
                "ppo/ent_coef": ent_coef, "ppo/epochs": epochs_run}


def approx_kl(log_ratio: torch.Tensor) -> float:
    """KL(old || new) by the k3 estimator (ratio - 1) - log ratio: unbiased and >= 0."""
    return float(((log_ratio.exp() - 1.0) - log_ratio).mean())

"""Proximal Policy Optimisation with GAE (seed §"PPO: stable actor-critic updates").

1. Run the policy for n_steps in each of n_envs envs (the Trainer's loop; `OnPolicyAgent`
   stores obs, actions, rewards, V(s) and log pi_old(a|s)).
2. GAE(gamma, lambda) advantages, normalised per minibatch.
3. n_epochs passes of shuffled minibatches minimising
       -L_clip + c_v (V - V_hat)^2 - c_e H(pi)
4. theta_old <- theta, repeat.

Extra value heads (default off), each a linear head on the critic trunk with its own GAE:
- int_value_head (RND for PPO, Burda et al. 2018): V_int learns the intrinsic reward with
  gamma_int and never stops at episode ends (novelty is not episodic);
      A = c_ext A_ext + c_int A_int               (paper: c_ext 2, c_int 1, gamma 0.999 / 0.99)
- cost_critic (PPO-Lagrangian): V_C learns the episodic cost c_t from info["cost"];
      A = (A_r - lambda A_C) / (1 + lambda)       (lambda: the constraint's multiplier)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import torch
from torch import nn

from rlplaybook.algos.on_policy import OnPolicyAgent, OnPolicyConfig
from rlplaybook.buffers.rollout import _flat
from rlplaybook.core.config import param
from rlplaybook.core.errors import ConfigError
from rlplaybook.core.schedules import anneal
from rlplaybook.nets.mlp import VALUE_GAIN, orthogonal_init


@dataclass
class PPOConfig(OnPolicyConfig):
    n_epochs: int = param(10, "passes over each rollout (seed: 3-10)", min=1)
    batch_size: int = param(256, "minibatch size (seed: 64-256)", min=1)
    clip_eps: float = param(0.2, "clip range epsilon of the probability ratio", min=0.0, min_exclusive=True)
    clip_schedule: Literal["constant", "linear"] = param("constant", "clip range decay to 0")
    clip_value: float | None = param(None, "clip V around its old value by this (None: off)", min=0.0)
    normalize_advantages: bool = param(True, "normalise advantages per minibatch")
    target_kl: float | None = param(None, "stop the epochs early once approx KL exceeds this", min=0.0)
    int_value_head: bool = param(False, "own value head and discount for the intrinsic bonus (needs a bonus)")
    gamma_int: float = param(0.99, "discount of the non-episodic intrinsic return (Burda et al.: 0.99)",
                             min=0.0, max=1.0)
    ext_adv_coef: float = param(2.0, "c_ext in A = c_ext A_ext + c_int A_int (Burda et al.: 2)", min=0.0)
    int_adv_coef: float = param(1.0, "c_int in A = c_ext A_ext + c_int A_int (Burda et al.: 1)", min=0.0)
    cost_critic: bool = param(False, "cost value head, A = (A_r - lambda A_c) / (1 + lambda) (cost_limit)")

    def __post_init__(self) -> None:
        if self.batch_size < 2 and self.normalize_advantages:
            raise ConfigError(f"batch_size {self.batch_size} is too small to normalise advantages (>= 2)")
        if self.recurrent and (self.int_value_head or self.cost_critic):
            raise ConfigError("int_value_head / cost_critic need a feed-forward policy; got recurrent=true "
                              "(allowed: recurrent=false)")


class PPO(OnPolicyAgent):
    name = "ppo"
    Config = PPOConfig
    probe_settings = {**OnPolicyAgent.probe_settings, "batch_size": 64, "n_epochs": 4}

    @classmethod
    def check_run(cls, spec: Any) -> None:
        """Extra streams need the extension that feeds them (checked before anything is written)."""
        bonus, constraint = spec.sections.get("bonus"), spec.sections.get("constraint")
        if spec.agent.int_value_head and getattr(bonus, "bonus", "none") == "none":
            raise ConfigError("int_value_head=true needs an intrinsic bonus (allowed: bonus=rnd, icm, "
                              "count, simhash, pseudocount)")
        if spec.agent.cost_critic and getattr(constraint, "cost_limit", None) is None:
            raise ConfigError("cost_critic=true needs a cost limit (set cost_limit=D on an env "
                              "reporting info['cost'])")

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        from rlplaybook.algos.ppo_fast import FastPPOUpdate, supports_fast_update  # imports this module

        c = self.config
        # extra reward streams, each with a value head on the critic trunk (module docstring)
        self.streams = (("int",) if c.int_value_head else ()) + (("cost",) if c.cost_critic else ())
        self.supports_intrinsic, self.supports_cost = c.int_value_head, c.cost_critic
        self.multiplier: Any = None  # the constraint's LagrangeMultiplier (bind_cost_multiplier)
        self.stream_heads = None
        if self.streams:
            self.stream_trunk = self.net.actor_encoder if self.net.shared else self.net.critic_encoder
            width = self.net.value_head.in_features
            self.stream_heads = orthogonal_init(nn.Linear(width, len(self.streams)), VALUE_GAIN)
            self.optimizer.add_param_group({"params": list(self.stream_heads.parameters())})
            self.buffer.add_streams(self.streams)
        # the same update with hand-derived gradients for plain MLP policies (None: autograd);
        # it knows one value head only
        self.fast_update = FastPPOUpdate(self) if supports_fast_update(self) and not self.streams else None

    # ---- extra value heads (int_value_head, cost_critic) -----------------------------
    def bind_cost_multiplier(self, multiplier: Any) -> None:
        """The constraint's multiplier (None: lambda = 0), read when advantages are combined."""
        self.multiplier = multiplier

    def stream_values(self, obs_in) -> np.ndarray:
        """[B, K] V_k(s) of the extra streams for (normalised) observations."""
        with torch.no_grad():
            return self.stream_heads(self.stream_trunk(self.net.as_tensors(obs_in))).numpy()

    def observe(self, tr) -> None:
        super().observe(tr)
        if not self.streams:
            return
        rewards = np.stack([self.stream_reward(name, tr) for name in self.streams], axis=1)
        bootstrap = None
        if tr.truncated.any():  # V_k(final obs), as for the main head
            bootstrap = self.stream_values(self.normalize(tr.next_obs, update=False))
        self.buffer.add_stream_rewards(rewards, bootstrap)

    @staticmethod
    def stream_reward(name: str, tr) -> np.ndarray:
        value = tr.reward_int if name == "int" else tr.cost
        if value is None:
            need = ("int_value_head=true needs an intrinsic bonus (allowed: bonus=rnd, icm, count, simhash, "
                    "pseudocount)" if name == "int" else
                    "cost_critic=true needs a cost limit (set cost_limit=D on an env reporting info['cost'])")
            raise ConfigError(need)
        return np.asarray(value, dtype=np.float32)

    def combine_advantages(self) -> None:
        """Each stream's GAE, then the policy's advantage from them (module docstring)."""
        b, c = self.buffer, self.config
        values = self.stream_values(_flat(b.obs, b.n_steps * b.n_envs)).reshape(b.n_steps, b.n_envs, -1)
        last = self.stream_values(self.normalize(self._last_next_obs, update=False))
        gammas = [c.gamma_int if name == "int" else c.gamma for name in self.streams]
        b.compute_stream_returns(values, last, gammas, c.gae_lambda, [name != "int" for name in self.streams])
        k = {name: i for i, name in enumerate(self.streams)}
        adv = b.advantages
        if "int" in k:
            adv = c.ext_adv_coef * adv + c.int_adv_coef * b.stream_advantages[..., k["int"]]
        if "cost" in k:
            lam = 0.0 if self.multiplier is None else float(self.multiplier.value)
            adv = (adv - lam * b.stream_advantages[..., k["cost"]]) / (1.0 + lam)
        b.advantages[:] = adv

    def clip_gradients(self) -> float:
        if self.stream_heads is None:
            return super().clip_gradients()
        params = [*self.net.parameters(), *self.stream_heads.parameters()]
        return float(torch.nn.utils.clip_grad_norm_(params, self.config.max_grad_norm or float("inf")))

    def state_dict(self) -> dict[str, Any]:
        state = super().state_dict()
        if self.stream_heads is not None:
            state["stream_heads"] = self.stream_heads.state_dict()
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        if self.stream_heads is not None:
            self.stream_heads.load_state_dict(state["stream_heads"])

    # ---- the update ------------------------------------------------------------------
    def learn(self) -> dict[str, float]:
        if self.fast_update is not None and self.fast_update.applies():
            return self.fast_update.learn()
        if self.streams:
            self.combine_advantages()
        c = self.config
        lr = self.scheduled_lr()
        ent_coef = self.scheduled_ent_coef()
        clip = anneal(c.clip_schedule, c.clip_eps, 0.0, self.progress) or 1e-8
        losses, log_ratios, grad_norms, stream_losses = [], [], [], []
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
                if self.stream_heads is not None:  # each extra head regresses its own returns
                    stream_v = self.stream_heads(self.stream_trunk(mb.obs))
                    per_stream = (stream_v - mb.stream_returns).pow(2).mean(0)
                    loss = loss + c.vf_coef * per_stream.sum()
                    stream_losses.append(per_stream.detach())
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
        if stream_losses:
            for name, loss in zip(self.streams, torch.stack(stream_losses).mean(0).tolist()):
                metrics[f"ppo/{name}_value_loss"] = loss
        return metrics

    def update_context(self, lr: float, clip: float, ent_coef: float, epochs_run: int) -> dict[str, float]:
        """Rollout statistics and the schedules' current values, logged with every update."""
        return {**self.rollout_stats(), "optim/lr_policy": lr, "ppo/clip_range": clip,
                "ppo/ent_coef": ent_coef, "ppo/epochs": epochs_run}


def approx_kl(log_ratio: torch.Tensor) -> float:
    """KL(old || new) by the k3 estimator (ratio - 1) - log ratio: unbiased and >= 0."""
    return float(((log_ratio.exp() - 1.0) - log_ratio).mean())

"""Proximal Policy Optimisation with GAE (Schulman et al. 2017, 2016; docs/policy_gradients.md).

1. Run the policy for n_steps in each of n_envs envs (the Trainer's loop; `OnPolicyAgent`
   stores obs, actions, rewards, V(s) and log pi_old(a|s)).
2. GAE(gamma, lambda) advantages, normalised per minibatch.
3. n_epochs passes of shuffled minibatches minimising (`ppo_loss`, the one definition)
       -L_clip + c_v (V - V_hat)^2 - c_e H(pi)
4. theta_old <- theta, repeat.

Step 3's gradient has two backends, chosen once per agent (`ppo_backend`): autograd, and for
plain MLP policies a hand-derived backward pass (algos/ppo_fast.py) of the same `ppo_loss`.

Extra value heads (default off), each a linear head on the critic trunk with its own GAE:
- int_value_head (RND for PPO, Burda et al. 2018): V_int learns the intrinsic reward with
  gamma_int and never stops at episode ends (novelty is not episodic);
      A = c_ext A_ext + c_int A_int               (paper: c_ext 2, c_int 1, gamma 0.999 / 0.99)
- cost_critic (PPO-Lagrangian): V_C learns the episodic cost c_t from info["cost"];
      A = (A_r - lambda A_C) / (1 + lambda)       (lambda: the constraint's multiplier)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal, NamedTuple

import numpy as np
import torch
from torch import Tensor, nn

from rlplaybook.algos.on_policy import OnPolicyAgent, OnPolicyConfig
from rlplaybook.buffers.rollout import _flat
from rlplaybook.core.config import param
from rlplaybook.core.errors import ConfigError
from rlplaybook.core.returns import normalize_advantages
from rlplaybook.core.schedules import anneal
from rlplaybook.core.streams import missing_stream
from rlplaybook.nets.mlp import VALUE_GAIN, orthogonal_init


@dataclass
class PPOConfig(OnPolicyConfig):
    n_epochs: int = param(10, "passes over each rollout (suggested: 3-10)", min=1)
    batch_size: int = param(256, "minibatch size (suggested: 64-256)", min=1)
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
    ppo_backend: Literal["auto", "autograd", "fast"] = param(
        "auto", "gradient of the loss: autograd, or fast (hand-derived, plain MLP policies; "
        "docs/policy_gradients.md); auto: fast where it supports the config")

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
    corrects_behaviour_policy = True  # the ratio compares with the log-probs of whoever acted

    # reward streams it can learn (core/streams.py): int_value_head and cost_critic switch the
    # extra ones on; resolve checks an extension produces them (experiment/transitions.py)
    reward_streams = frozenset({"reward", "reward_int", "cost"})

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        from rlplaybook.algos.ppo_fast import FastPPOUpdate, use_fast_backend  # imports this module

        c = self.config
        # extra reward streams, each with a value head on the critic trunk (module docstring)
        self.streams = (("int",) if c.int_value_head else ()) + (("cost",) if c.cost_critic else ())
        self.multiplier: Any = None  # the constraint's LagrangeMultiplier (bind_cost_multiplier)
        self.stream_heads = None
        if self.streams:
            self.stream_trunk = self.net.actor_encoder if self.net.shared else self.net.critic_encoder
            width = self.net.value_head.in_features
            self.stream_heads = orthogonal_init(nn.Linear(width, len(self.streams)), VALUE_GAIN)
            self.optimizer.add_param_group({"params": list(self.stream_heads.parameters())})
            self.buffer.add_streams(self.streams)
        # the backend, chosen here once (ppo_backend; ppo_fast.use_fast_backend says when the
        # hand-derived backward applies): FastPPOUpdate, or None for autograd in learn()
        self.fast_update = FastPPOUpdate(self) if use_fast_backend(self) else None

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
        if value is None:  # built without resolve's check_streams (a Python caller)
            raise ConfigError(missing_stream("reward_int" if name == "int" else "cost"))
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
        clip = self.scheduled_clip()
        records, grad_norms, stream_losses = [], [], []
        epochs_run = 0
        for _ in range(c.n_epochs):
            epoch_start = len(records)
            for mb, dist, value in self.minibatch_views(c.batch_size):
                adv = normalize_advantages(mb.advantages) if c.normalize_advantages else mb.advantages
                terms = ppo_loss(dist.log_prob(mb.actions) - mb.old_log_probs, adv, value, mb.old_values,
                                 mb.returns, dist.entropy(), clip, c.clip_value, c.vf_coef, ent_coef)
                loss = terms.loss
                if self.stream_heads is not None:  # each extra head regresses its own returns
                    stream_v = self.stream_heads(self.stream_trunk(mb.obs))
                    per_stream = (stream_v - mb.stream_returns).pow(2).mean(0)
                    loss = loss + c.vf_coef * per_stream.sum()
                    stream_losses.append(per_stream.detach())
                grad_norms.append(self.gradient_step(loss))
                records.append(terms.record())  # diagnostics are reduced once, after the epochs
            epochs_run += 1
            if c.target_kl is not None and epoch_kl(records[epoch_start:]) > c.target_kl:
                break
        metrics = {**loss_metrics(records, clip), "optim/grad_norm": sum(grad_norms) / len(grad_norms)}
        metrics.update(self.update_context(lr, clip, ent_coef, epochs_run, fast=False))
        if stream_losses:
            for name, loss in zip(self.streams, torch.stack(stream_losses).mean(0).tolist()):
                metrics[f"ppo/{name}_value_loss"] = loss
        return metrics

    def scheduled_clip(self) -> float:
        # a floor above 0 at the end of a linear schedule: the clip range never closes fully
        return anneal(self.config.clip_schedule, self.config.clip_eps, 0.0, self.progress) or 1e-8

    def update_context(self, lr: float, clip: float, ent_coef: float, epochs_run: int,
                       fast: bool) -> dict[str, float]:
        """Rollout statistics, the schedules' current values and which backend took the update
        (ppo/backend_fast: 1 hand-derived, 0 autograd), logged with every update."""
        return {**self.rollout_stats(), "optim/lr_policy": lr, "ppo/clip_range": clip,
                "ppo/ent_coef": ent_coef, "ppo/epochs": epochs_run, "ppo/backend_fast": float(fast)}


# ---- the loss, defined once for both backends ---------------------------------------
class PPOLoss(NamedTuple):
    """PPO's loss on one minibatch (Schulman et al. 2017, eq. 9), from per-sample terms:

        loss = -mean(surrogate) + vf_coef mean(value_loss) - ent_coef mean(entropy)

    The autograd backend differentiates `loss`; the fast one (ppo_fast.py) reads the fields
    and the coefficients in its hand-derived backward pass, so neither restates the loss.
    The fields are what decides each term; the terms are properties, evaluated per step only
    where a backend needs them (the diagnostics evaluate them once, on `PPOLoss.cat`)."""

    log_ratio: Tensor  # log pi(a|s) - log pi_old(a|s)
    unclipped: Tensor  # r A
    clipped: Tensor  # clip(r, 1 - eps, 1 + eps) A
    value_error: Tensor  # V - R
    clipped_value_error: Tensor | None  # V_clip - R, V_clip = V_old + clip(V - V_old, -eps_v, eps_v)
    entropy: Tensor | None  # H(pi(.|s)); None (ent_coef 0 only): the caller computes it later
    vf_coef: float
    ent_coef: float

    @property
    def surrogate(self) -> Tensor:
        """min(r A, clip(r) A): no gain from moving r out of [1 - eps, 1 + eps]."""
        return torch.min(self.unclipped, self.clipped)

    @property
    def value_loss(self) -> Tensor:
        """(V - R)^2, or with value clipping the larger of it and (V_clip - R)^2 (pessimistic,
        as OpenAI baselines' ppo2)."""
        if self.clipped_value_error is None:
            return self.value_error.pow(2)
        return torch.max(self.value_error.pow(2), self.clipped_value_error.pow(2))

    @property
    def loss(self) -> Tensor:
        loss = -self.surrogate.mean() + self.vf_coef * self.value_loss.mean()
        return loss if self.entropy is None else loss - self.ent_coef * self.entropy.mean()

    def record(self) -> PPOLoss:
        """The terms without the graph, kept for the diagnostics."""
        if not self.log_ratio.requires_grad:
            return self
        return PPOLoss(*(t.detach() if isinstance(t, Tensor) else t for t in self))

    @staticmethod
    def cat(losses: list[PPOLoss]) -> PPOLoss:
        """Several steps' terms side by side."""
        return PPOLoss(*(torch.cat([loss[i] for loss in losses]) if isinstance(field, Tensor) else field
                         for i, field in enumerate(losses[0])))


def ppo_loss(log_ratio: Tensor, advantages: Tensor, value: Tensor, old_value: Tensor, returns: Tensor,
             entropy: Tensor | None, clip: float, clip_value: float | None, vf_coef: float,
             ent_coef: float) -> PPOLoss:
    """The clipped surrogate, the value loss (clipped around V_old when `clip_value` is set)
    and the entropy bonus; `advantages` come normalised where configured."""
    if entropy is None and ent_coef:
        raise ValueError("the entropy bonus (ent_coef > 0) needs the entropy")
    ratio = log_ratio.exp()
    clipped_value_error = None
    if clip_value is not None:
        clipped_value_error = old_value + (value - old_value).clamp(-clip_value, clip_value) - returns
    return PPOLoss(log_ratio, ratio * advantages, ratio.clamp(1.0 - clip, 1.0 + clip) * advantages,
                   value - returns, clipped_value_error, entropy, vf_coef, ent_coef)


def loss_metrics(records: list[PPOLoss], clip: float, entropy: Tensor | None = None) -> dict[str, float]:
    """Each loss term as the mean over steps of the step's mean (uneven last minibatches
    included), and the KL and clipping diagnostics over every sample of every step.
    `entropy`: all the steps' H side by side, where the steps left it out."""
    sizes = [len(r.log_ratio) for r in records]
    terms = PPOLoss.cat(records)
    if entropy is not None:
        terms = terms._replace(entropy=entropy)
    return {
        "ppo/policy_loss": -mean_of_means(terms.surrogate, sizes),
        "ppo/value_loss": mean_of_means(terms.value_loss, sizes),
        "ppo/entropy": mean_of_means(terms.entropy, sizes),
        "ppo/approx_kl": approx_kl(terms.log_ratio),
        "ppo/kl_mean": float(-terms.log_ratio.mean()),  # k1 estimator of KL(old || new)
        "ppo/clip_fraction": float(((terms.log_ratio.exp() - 1.0).abs() > clip).float().mean()),
    }


def mean_of_means(values: Tensor, sizes: list[int]) -> float:
    if len(set(sizes)) == 1:  # equal sizes: the mean of means is the mean
        return float(values.mean())
    return float(torch.stack([chunk.mean() for chunk in values.split(sizes)]).mean())


def epoch_kl(records: list[PPOLoss]) -> float:
    """approx KL over one epoch's steps (target_kl's early stop)."""
    return approx_kl(torch.cat([r.log_ratio for r in records]))


def approx_kl(log_ratio: torch.Tensor) -> float:
    """KL(old || new) by the k3 estimator (ratio - 1) - log ratio: unbiased and >= 0."""
    return float(((log_ratio.exp() - 1.0) - log_ratio).mean())

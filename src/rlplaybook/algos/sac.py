"""Soft Actor-Critic with learned temperature (Haarnoja et al. 2018, "Soft Actor-Critic
Algorithms and Applications"; docs/off_policy.md).

Per gradient step, on a replay batch:
1. Critics: minimise (Q_i(s, a) - y)^2, i = 1, 2, with the soft Bellman target
       y = r + gamma (1 - terminated) [min_j Q_target_j(s', a') - alpha log pi(a'|s')],  a' ~ pi(.|s')
2. Actor: minimise E[alpha log pi(a|s) - min_j Q_j(s, a)], a = tanh-Gaussian rsample (the KL
   to the Boltzmann policy ∝ exp(Q / alpha))
3. Temperature: minimise L(alpha) = E[-alpha (log pi(a|s) + H_target)], H_target = -|A|,
   alpha clamped to [alpha_min, alpha_max] (so it can neither vanish nor explode)
4. Polyak-average the target critics with rate tau.

Steps 1-3 have two backends, chosen once per agent (`sac_backend`): autograd, and for MLP
actors and critics the same step in numpy with hand-derived backward passes (algos/sac_fast.py).

SAC-Lagrangian (cost_critic=true, with the constraint's cost_limit): one more critic, a single
Q_C(s, a) of the discounted cost c_t from info["cost"], trained on
       y_C = c + gamma (1 - terminated) Q_C_target(s', a')
(no entropy term: the cost is what the policy pays, not what it explores), and the actor loss
becomes E[alpha log pi(a|s) - min_j Q_j(s, a) + lambda Q_C(s, a)], lambda from the constraint's
multiplier (safe.lagrange). One critic, not twin: Q_C enters the loss with a plus sign, where
the min of twins would be optimistic about the cost.

Image observations (DrQ-style pixel SAC; Kostrikov, Yarats and Fergus 2021, Yarats et al. 2022):
one pixel encoder f (nets/cnn.PixelEncoder) turns frames into feature vectors that actor and
critics read. Only the critic loss trains f; the actor sees f(s) without its gradient, and the
target f(s') is the online encoder's, without gradient. With `augment_shift` each replayed
frame is randomly shifted first (nets/augment.py), obs and next_obs independently.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import torch
from gymnasium import spaces
from torch import nn

from rlplaybook.algos.off_policy import (
    FlatParameters,
    OffPolicyAgent,
    OffPolicyConfig,
    check_continuous,
    make_adam,
    polyak_update,
)
from rlplaybook.algos.sac_fast import NumpySACStep, use_fast_backend
from rlplaybook.core.config import param
from rlplaybook.core.errors import ConfigError
from rlplaybook.core.spaces import UnitBox
from rlplaybook.core.streams import check_learnable, missing_stream
from rlplaybook.envs.wrappers import is_image_space
from rlplaybook.nets.cnn import PixelEncoder
from rlplaybook.nets.q_networks import SquashedGaussianActor, twin_q_with_target


@dataclass
class SACConfig(OffPolicyConfig):
    tau: float = param(0.005, "Polyak rate of the target critics", min=0.0, max=1.0, min_exclusive=True)
    target_update_interval: int = param(1, "gradient steps between target updates", min=1)
    alpha_init: float = param(1.0, "initial temperature alpha", min=0.0, min_exclusive=True)
    learn_alpha: bool = param(True, "learn alpha towards the target entropy (else keep alpha_init)")
    target_entropy: float | None = param(None, "entropy target H_target (None: -|A|, seed)")
    alpha_min: float = param(1e-4, "lower clamp of alpha (against a frozen policy)", min=0.0)
    alpha_max: float = param(10.0, "upper clamp of alpha (against exploding noise)", min=0.0,
                             min_exclusive=True)
    cost_critic: bool = param(False, "SAC-Lagrangian: a cost Q critic, actor loss + lambda Q_C (cost_limit)")
    image_features: int = param(50, "image observations: width of the pixel encoder's output, "
                                "which actor and critics read (DrQ: 50)", min=1, max=4096)
    sac_backend: Literal["auto", "autograd", "fast"] = param(
        "auto", "gradient step: autograd, or fast (numpy with hand-derived backward passes, MLP "
        "actor and critics; docs/off_policy.md); auto: fast where it supports the config")

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.cost_critic and (self.n_step != 1 or self.her):
            raise ConfigError(f"cost_critic=true needs one-step replay without HER (allowed: n_step=1, "
                              f"her=false), got n_step={self.n_step}, her={self.her}")
        if not self.alpha_min <= self.alpha_init <= self.alpha_max:
            raise ConfigError(f"alpha_init {self.alpha_init} is outside [alpha_min {self.alpha_min}, "
                              f"alpha_max {self.alpha_max}]")


class Temperature(nn.Module):
    """alpha = exp(log_alpha): learning the log keeps alpha positive."""

    def __init__(self, alpha_init: float) -> None:
        super().__init__()
        self.log_alpha = nn.Parameter(torch.tensor(math.log(alpha_init)))


class SAC(OffPolicyAgent):
    name = "sac"
    Config = SACConfig
    trainer_defaults: dict[str, Any] = {"n_envs": 1, "total_steps": 100_000}
    checkpointed = ("actor", "critic", "critic_target", "temperature",
                    "actor_optimizer", "critic_optimizer", "alpha_optimizer")
    # reward streams it can learn (core/streams.py): cost_critic switches the cost one on
    reward_streams = frozenset({"reward", "cost"})
    # alpha starts small so the entropy bonus in the soft values (gamma alpha H at TwoStep's
    # first state) stays inside the value probes' tolerance
    probe_settings: dict[str, Any] = {
        "total_steps": 1_500, "learning_starts": 200, "batch_size": 64, "lr": 1e-3,
        "hidden_sizes": (64, 64), "log_every": 500, "alpha_init": 0.05,
    }

    @classmethod
    def check_spaces(cls, obs_space, action_space) -> None:
        check_continuous("sac", obs_space, action_space, images=True)

    def __init__(self, config: SACConfig, obs_space, action_space, n_envs: int, seed: int,
                 total_steps: int = 0) -> None:
        check_learnable(type(self), config)  # a subclass without the cost critic (resolve checks it too)
        extras = {"cost": ((), np.float32)} if config.cost_critic else None  # c_t per transition
        super().__init__(config, obs_space, action_space, n_envs, seed, total_steps, extras=extras)
        self.box = UnitBox(action_space)
        dim = action_space.shape[0]
        hidden, act = config.hidden_sizes, config.activation
        # image observations: actor and critics read the pixel encoder's features (see the top)
        pixels = is_image_space(obs_space)
        self.encoder = PixelEncoder(obs_space.shape, config.image_features) if pixels else None
        net_space = obs_space if self.encoder is None else spaces.Box(-1.0, 1.0, (self.encoder.out_dim,))
        self.actor = SquashedGaussianActor(net_space, dim, hidden, act)
        self.critic, self.critic_target = twin_q_with_target(net_space, dim, hidden, act)
        self.temperature = Temperature(config.alpha_init)
        self.log_alpha = self.temperature.log_alpha
        self.log_alpha_range = (math.log(max(config.alpha_min, 1e-12)), math.log(config.alpha_max))
        self.target_entropy = -float(dim) if config.target_entropy is None else config.target_entropy
        self.actor_optimizer = make_adam(self.actor, lr=config.lr)
        self.critic_optimizer = make_adam(self.critic, lr=config.lr)
        self.alpha_optimizer = make_adam(self.temperature, lr=config.lr)
        self.critic_target_params = FlatParameters(self.critic_target)
        self.encoder_optimizers: tuple = ()  # stepped by the critic loss with the critic's
        if self.encoder is not None:
            self.encoder_optimizer = make_adam(self.encoder, lr=config.lr)
            self.encoder_optimizers = (self.encoder_optimizer,)
            self.checkpointed = (*self.checkpointed, "encoder", "encoder_optimizer")
        self.multiplier: Any = None  # the constraint's LagrangeMultiplier (bind_cost_multiplier)
        self.cost_q = None
        if config.cost_critic:
            self.cost_q, self.cost_q_target = twin_q_with_target(net_space, dim, hidden, act, members=1)
            self.cost_q_optimizer = make_adam(self.cost_q, lr=config.lr)
            self.cost_q_target_params = FlatParameters(self.cost_q_target)
            self.checkpointed = (*self.checkpointed, "cost_q", "cost_q_target", "cost_q_optimizer")
        # the gradient step's backend, chosen here once (sac_backend; sac_fast.use_fast_backend
        # says when the numpy step applies): NumpySACStep, or None for autograd in learn()
        self.fast_update = NumpySACStep(self) if use_fast_backend(self) else None

    def bind_cost_multiplier(self, multiplier: Any) -> None:
        """The constraint's multiplier (None: lambda = 0), read by every actor step."""
        self.multiplier = multiplier

    def transition_extras(self, tr) -> dict[str, np.ndarray] | None:
        if self.cost_q is None:
            return super().transition_extras(tr)
        if tr.cost is None:  # built without resolve's check_streams (a Python caller)
            raise ConfigError(missing_stream("cost"))
        return {"cost": tr.cost}

    # ---- acting ---------------------------------------------------------------------
    def features(self, obs):
        """What actor and critics read: the observation batch, or its pixel encoding."""
        return obs if self.encoder is None else self.encoder(obs)

    @torch.no_grad()
    def policy(self, obs, deterministic: bool) -> np.ndarray:
        if self.fast_update is not None and self.fast_update.applies():  # numpy: a few us, not ~0.2 ms
            return self.box.to_env(self.fast_update.act(obs, deterministic))
        dist = self.actor(self.features(self.to_tensor(obs)))
        unit = dist.mode() if deterministic else dist.sample()
        return self.box.to_env(unit.numpy())

    @torch.no_grad()
    def predict_values(self, obs) -> np.ndarray:
        """Q(s, pi(s)) with pi's mean action, the smaller of the twin critics."""
        obs_t = self.features(self.to_tensor(obs))
        return self.critic(obs_t, self.actor(obs_t).mode()).min(0).values.numpy()

    def stored_action(self, action: np.ndarray) -> np.ndarray:
        return self.box.to_unit(action)

    # ---- learning -------------------------------------------------------------------
    def policy_step(self, obs: torch.Tensor, alpha: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """a ~ pi(.|s) and the entropy term alpha log pi(a|s) that a soft value subtracts."""
        action, log_prob = self.actor(obs).rsample_with_log_prob()
        return action, alpha * log_prob

    def bootstrap(self, next_obs: torch.Tensor, alpha: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The soft value V(s') = E[min_j Q_target_j(s', a') - alpha log pi(a'|s')] (Haarnoja et
        al. 2018) and the a' it drew; model value expansion overrides it (model_based/mve.py)."""
        next_action, penalty = self.policy_step(next_obs, alpha)
        return self.critic_target(next_obs, next_action).min(0).values - penalty, next_action

    def learn(self, batch, record: bool) -> dict[str, torch.Tensor]:
        c = self.config
        fast = self.fast_update is not None and self.fast_update.applies()
        if fast:
            terms = self.fast_update.step(batch, record)  # the same step in numpy (sac_fast.py)
        else:
            terms = self.autograd_step(batch)
        if self.gradient_steps % c.target_update_interval == 0:
            polyak_update(self.critic_optimizer.flat, self.critic_target_params, c.tau)
            if self.cost_q is not None:
                polyak_update(self.cost_q_optimizer.flat, self.cost_q_target_params, c.tau)
        if not record:
            return {}
        return {**self.step_metrics(**terms), "sac/backend_fast": torch.tensor(float(fast))}

    def autograd_step(self, batch) -> dict[str, Any]:
        """Steps 1-3 by autograd; returns what the metrics are computed from."""
        c = self.config
        alpha = self.log_alpha.detach().exp()
        obs = self.features(batch.obs)  # the encoder's gradient comes from the critic loss only
        with torch.no_grad():
            next_obs = self.features(batch.next_obs)
            next_value, next_action = self.bootstrap(next_obs, alpha)
            target = batch.rewards + batch.discounts * next_value
        q = self.critic(obs, batch.actions)  # [2, B], both critics in one pass
        td_error = q - target
        critic_losses = (batch.weights * td_error.pow(2)).mean(1)
        self.step_optimizer(self.critic_optimizer, critic_losses.sum(), *self.encoder_optimizers)
        self.set_priorities(batch, td_error.detach().mean(0))
        if self.encoder is not None:
            obs = obs.detach()
        extra = {}
        if self.cost_q is not None:  # y_C = c + gamma (1 - terminated) Q_C_target(s', a')
            with torch.no_grad():
                cost_target = batch.extras["cost"] + batch.discounts * self.cost_q_target(
                    next_obs, next_action)[0]
            q_c = self.cost_q(obs, batch.actions)[0]
            cost_loss = (batch.weights * (q_c - cost_target).pow(2)).mean()
            self.step_optimizer(self.cost_q_optimizer, cost_loss)
            extra = {"sac/cost_critic_loss": cost_loss.detach(), "sac/cost_q_mean": q_c.detach().mean()}

        dist = self.actor(obs)
        action, log_prob = dist.rsample_with_log_prob()
        self.critic.requires_grad_(False)  # the actor loss only moves the actor
        q_pi = self.critic(obs, action).min(0).values
        self.critic.requires_grad_(True)
        actor_loss = (alpha * log_prob - q_pi).mean()  # KL to exp(Q / alpha) (Haarnoja et al. 2018)
        if self.cost_q is not None:  # SAC-Lagrangian: + lambda Q_C(s, a)
            lam = 0.0 if self.multiplier is None else float(self.multiplier.value)
            self.cost_q.requires_grad_(False)
            qc_pi = self.cost_q(obs, action)[0]
            self.cost_q.requires_grad_(True)
            actor_loss = actor_loss + lam * qc_pi.mean()
        self.step_optimizer(self.actor_optimizer, actor_loss)

        if c.learn_alpha:  # L(alpha) = E[-alpha (log pi + H_target)] (Haarnoja et al. 2018)
            alpha_loss = -(self.log_alpha.exp() * (log_prob.detach() + self.target_entropy)).mean()
            self.step_optimizer(self.alpha_optimizer, alpha_loss)
            with torch.no_grad():
                self.log_alpha.clamp_(*self.log_alpha_range)
        return {"actor_loss": actor_loss.detach(), "critic_losses": critic_losses.detach(), "alpha": alpha,
                "log_prob": log_prob.detach(), "std": dist.normal.std.detach(), "q": q.detach(),
                "extra": extra}

    def step_metrics(self, actor_loss: torch.Tensor, critic_losses: torch.Tensor, alpha: torch.Tensor,
                     log_prob: torch.Tensor, std: torch.Tensor, q: torch.Tensor,
                     extra: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """The logged metrics of one step (log_prob and std of the actor's draw on s)."""
        return {
            **extra,
            "sac/actor_loss": actor_loss,
            "sac/critic1_loss": critic_losses[0],
            "sac/critic2_loss": critic_losses[1],
            "sac/alpha": alpha,
            "sac/policy_entropy": -log_prob.mean(),
            "sac/policy_std_mean": std.mean(),
            "sac/q_mean": q.mean(),
            "sac/target_entropy": torch.tensor(self.target_entropy),
        }

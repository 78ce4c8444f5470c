"""Twin Delayed DDPG (Fujimoto et al. 2018): a deterministic actor with three fixes for
DDPG's over-estimation.

Per gradient step, on a replay batch:
1. Target policy smoothing: a' = clip(mu_target(s') + clip(N(0, sigma~), -c, c), -1, 1)
2. Clipped double Q: y = r + gamma (1 - terminated) min_j Q_target_j(s', a');
   minimise (Q_i(s, a) - y)^2 for both critics
3. Delayed policy updates: every policy_delay steps, maximise Q_1(s, mu(s)) and
   Polyak-average actor and critic targets.
Exploration adds N(0, action_noise) to mu(s) while training.

Steps 1-3 have two backends, chosen once per agent (`td3_backend`): autograd, and for MLP
actors and critics the same step in numpy with hand-derived backward passes (algos/td3_fast.py).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import torch

from rlplaybook.algos.off_policy import (
    FlatParameters,
    OffPolicyAgent,
    OffPolicyConfig,
    check_continuous,
    make_adam,
    polyak_update,
)
from rlplaybook.algos.td3_fast import NumpyTD3Step, use_fast_backend
from rlplaybook.core.config import param
from rlplaybook.core.spaces import UnitBox
from rlplaybook.nets.q_networks import DeterministicActor, twin_q_with_target


@dataclass
class TD3Config(OffPolicyConfig):
    lr: float = param(1e-3, "Adam learning rate", min=0.0, min_exclusive=True)
    tau: float = param(0.005, "Polyak rate of the target networks", min=0.0, max=1.0, min_exclusive=True)
    policy_delay: int = param(2, "critic steps per actor (and target) update", min=1)
    action_noise: float = param(0.1, "exploration noise std (fraction of the action half-range)", min=0.0)
    target_policy_noise: float = param(0.2, "target smoothing noise std sigma~", min=0.0)
    target_noise_clip: float = param(0.5, "clip of the target smoothing noise c", min=0.0)
    td3_backend: Literal["auto", "autograd", "fast"] = param(
        "auto", "gradient step: autograd, or fast (numpy with hand-derived backward passes, MLP "
        "actor and critics; docs/off_policy.md); auto: fast where it supports the config")


def build_td3_networks(agent: Any, obs_space, action_dim: int, config) -> None:
    """TD3's networks on `agent` (TD3 and TD3+BC share them): a deterministic actor and twin
    critics, their frozen target copies, and one flat Adam each for actor and critic."""
    hidden, act = config.hidden_sizes, config.activation
    agent.actor = DeterministicActor(obs_space, action_dim, hidden, act)
    agent.actor_target = DeterministicActor(obs_space, action_dim, hidden, act)
    agent.actor_target.load_state_dict(agent.actor.state_dict())
    agent.actor_target.requires_grad_(False)
    agent.critic, agent.critic_target = twin_q_with_target(obs_space, action_dim, hidden, act)
    agent.actor_optimizer = make_adam(agent.actor, lr=config.lr)
    agent.critic_optimizer = make_adam(agent.critic, lr=config.lr)
    agent.actor_target_params = FlatParameters(agent.actor_target)
    agent.critic_target_params = FlatParameters(agent.critic_target)


class TD3(OffPolicyAgent):
    name = "td3"
    Config = TD3Config
    trainer_defaults: dict[str, Any] = {"n_envs": 1, "total_steps": 100_000}
    checkpointed = ("actor", "actor_target", "critic", "critic_target",
                    "actor_optimizer", "critic_optimizer")
    probe_settings: dict[str, Any] = {
        "total_steps": 1_500, "learning_starts": 200, "batch_size": 64,
        "hidden_sizes": (64, 64), "log_every": 500,
    }

    @classmethod
    def check_spaces(cls, obs_space, action_space) -> None:
        check_continuous("td3", obs_space, action_space)

    def __init__(self, config: TD3Config, obs_space, action_space, n_envs: int, seed: int,
                 total_steps: int = 0) -> None:
        super().__init__(config, obs_space, action_space, n_envs, seed, total_steps)
        self.box = UnitBox(action_space)
        build_td3_networks(self, obs_space, action_space.shape[0], config)
        self._actor_loss: torch.Tensor | None = None  # from the latest delayed actor update
        # the gradient step's backend, chosen here once (td3_backend; td3_fast.use_fast_backend
        # says when the numpy step applies): NumpyTD3Step, or None for autograd in learn()
        self.fast_update = NumpyTD3Step(self) if use_fast_backend(self) else None

    # ---- acting ---------------------------------------------------------------------
    @torch.no_grad()
    def policy(self, obs, deterministic: bool) -> np.ndarray:
        if self.fast_update is not None and self.fast_update.applies():  # numpy: a few us, not ~0.1 ms
            unit = self.fast_update.act(obs)
        else:
            unit = self.actor(self.to_tensor(obs)).numpy()
        if not deterministic:  # Gaussian exploration noise
            unit = np.clip(unit + self.config.action_noise * self.rng.standard_normal(unit.shape), -1, 1)
        return self.box.to_env(unit)

    @torch.no_grad()
    def predict_values(self, obs) -> np.ndarray:
        """Q(s, mu(s)), the smaller of the twin critics."""
        obs_t = self.to_tensor(obs)
        return self.critic(obs_t, self.actor(obs_t)).min(0).values.numpy()

    def stored_action(self, action: np.ndarray) -> np.ndarray:
        return self.box.to_unit(action)

    # ---- learning -------------------------------------------------------------------
    def policy_step(self, obs: torch.Tensor) -> tuple[torch.Tensor, float]:
        """Target policy smoothing: a' = clip(mu_target(s') + clip(noise, -c, c), -1, 1); a
        deterministic policy pays no entropy term (0)."""
        c = self.config
        target_action = self.actor_target(obs)  # obs may be a Dict of tensors: take B from the action
        noise = (torch.randn(target_action.shape) * c.target_policy_noise).clamp(
            -c.target_noise_clip, c.target_noise_clip)
        return (target_action + noise).clamp(-1.0, 1.0), 0.0

    def bootstrap(self, next_obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """min_j Q_target_j(s', a') at the smoothed target action, and that a'; model value
        expansion overrides it (model_based/mve.py)."""
        next_action, _ = self.policy_step(next_obs)
        return self.critic_target(next_obs, next_action).min(0).values, next_action

    def learn(self, batch, record: bool) -> dict[str, torch.Tensor]:
        c = self.config
        update_actor = self.gradient_steps % c.policy_delay == 0  # delayed policy and target updates
        fast = self.fast_update is not None and self.fast_update.applies()
        if fast:
            terms = self.fast_update.step(batch, update_actor)  # the same step in numpy (td3_fast.py)
        else:
            terms = self.autograd_step(batch, update_actor)
        if update_actor:
            polyak_update(self.actor_optimizer.flat, self.actor_target_params, c.tau)
            polyak_update(self.critic_optimizer.flat, self.critic_target_params, c.tau)
            self._actor_loss = terms["actor_loss"]
        if not record:
            return {}
        actor_stats = {} if self._actor_loss is None else {"td3/actor_loss": self._actor_loss}
        q, target = terms["q"], terms["target"]
        return {
            **actor_stats,
            "td3/critic1_loss": (batch.weights * (q[0] - target).pow(2)).mean(),
            "td3/critic2_loss": (batch.weights * (q[1] - target).pow(2)).mean(),
            "td3/q_mean": q.mean(),
            "td3/target_mean": target.mean(),
            "td3/backend_fast": torch.tensor(float(fast)),
        }

    def autograd_step(self, batch, update_actor: bool) -> dict[str, torch.Tensor | None]:
        """Steps 1-3 by autograd (the actor where `update_actor`); returns what the metrics are
        computed from."""
        with torch.no_grad():
            # clipped double-Q target y = r + gamma (1 - terminated) min_j Q_target_j(s', a')
            target = batch.rewards + batch.discounts * self.bootstrap(batch.next_obs)[0]
        q = self.critic(batch.obs, batch.actions)  # [2, B]
        td_error = q - target
        critic_losses = (batch.weights * td_error.pow(2)).mean(1)
        self.step_optimizer(self.critic_optimizer, critic_losses.sum())
        self.set_priorities(batch, td_error.detach().mean(0))
        actor_loss = None
        if update_actor:
            self.critic.requires_grad_(False)
            actor_loss = -self.critic(batch.obs, self.actor(batch.obs))[0].mean()  # max Q_1(s, mu(s))
            self.critic.requires_grad_(True)
            self.step_optimizer(self.actor_optimizer, actor_loss)
            actor_loss = actor_loss.detach()
        return {"q": q.detach(), "target": target, "actor_loss": actor_loss}

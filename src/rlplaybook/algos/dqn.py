"""Deep Q-networks and their family (Mnih et al. 2015 and the variants below; docs/off_policy.md).

1. Act epsilon-greedily (or Boltzmann, or by NoisyNet weights, or by the episode's
   bootstrap head) on Q(s, .); store (s, a, r, s', terminated) in replay.
2. Every train_freq steps, gradient_steps times: sample a batch and minimise the Huber loss
   between Q(s, a) and the (n-step) TD target
       y = G + gamma^n (1 - terminated) max_a' Q_target(s', a')
   Double DQN: a' = argmax Q_online(s', .), evaluated by Q_target (van Hasselt et al. 2016).
3. Every target_update_interval gradient steps: theta_target <- theta (tau = 1) or Polyak.

Variants, all config fields: dueling heads, prioritized replay (TD-error priorities, IS
weights), NoisyNets (sigma0 = 0.4), Bootstrapped DQN (K heads on one body, Bernoulli(p)
masks per transition, one head drives each episode), n-step returns, HER.

Step 2's gradient step has two backends, chosen once per agent (`dqn_backend`): autograd, and
for plain MLP Q-networks the same step in numpy with a hand-derived backward (algos/dqn_fast.py).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import torch
import torch.nn.functional as F
from gymnasium import spaces

from rlplaybook.algos.dqn_fast import NumpyTDStep, use_fast_backend
from rlplaybook.algos.off_policy import (
    FlatParameters,
    OffPolicyAgent,
    OffPolicyConfig,
    make_adam,
    polyak_update,
    refuse_multibinary,
)
from rlplaybook.core.agent import Transition
from rlplaybook.core.config import param
from rlplaybook.core.errors import EnvError
from rlplaybook.core.schedules import anneal
from rlplaybook.nets.encoders import make_encoder
from rlplaybook.nets.q_networks import NumpyQ, QNetwork


@dataclass
class DQNConfig(OffPolicyConfig):
    lr: float = param(1e-4, "Adam learning rate", min=0.0, min_exclusive=True)
    lr_schedule: Literal["constant", "linear", "cosine"] = param(
        "constant", "learning-rate decay from lr to 0 over the run")
    buffer_size: int = param(100_000, "replay capacity in transitions", min=1)
    learning_starts: int = param(1_000, "env steps of uniformly random actions before learning", min=0)
    batch_size: int = param(32, "transitions per gradient step", min=1)
    train_freq: int = param(4, "vector-env steps between training rounds", min=1)
    hidden_sizes: tuple[int, ...] = param((64, 64), "hidden layer widths of the Q-network body",
                                          min=1, max=16384)
    max_grad_norm: float = param(10.0, "clip gradients to this global norm (0: off)", min=0.0)
    tau: float = param(1.0, "target update rate (1: hard copy; <1: Polyak)", min=0.0, max=1.0,
                       min_exclusive=True)
    target_update_interval: int = param(1_000, "gradient steps between target updates", min=1)
    double_q: bool = param(True, "Double DQN: online net picks a', target net evaluates it")
    dueling: bool = param(False, "dueling heads Q = V + A - mean(A)")
    noisy: bool = param(False, "NoisyNet heads (factorised Gaussian weight noise)")
    noisy_sigma0: float = param(0.4, "NoisyNet initial sigma0 (suggested: 0.4, Fortunato et al. 2018)",
                                min=0.0)
    bootstrap_heads: int = param(1, "Bootstrapped DQN heads K (1: off; suggested: 5-10)", min=1)
    bootstrap_mask_p: float = param(0.8, "probability a transition trains each head (suggested: 0.8)",
                                    min=0.0, max=1.0, min_exclusive=True)
    exploration: Literal["epsilon_greedy", "boltzmann", "greedy"] = param(
        "epsilon_greedy", "action selection while training (greedy: NoisyNets / bootstrap heads alone)")
    exploration_fraction: float = param(0.5, "share of the run over which epsilon / tau anneal",
                                        min=0.0, max=1.0)
    epsilon_start: float = param(0.3, "initial epsilon (suggested: 0.3)", min=0.0, max=1.0)
    epsilon_end: float = param(0.05, "final epsilon (suggested: 0.05)", min=0.0, max=1.0)
    temperature_start: float = param(1.0, "initial Boltzmann temperature (suggested: 1.0)", min=0.0,
                                     min_exclusive=True)
    temperature_end: float = param(0.1, "final Boltzmann temperature (suggested: 0.1)", min=0.0,
                                   min_exclusive=True)
    dqn_backend: Literal["auto", "autograd", "fast"] = param(
        "auto", "TD step: autograd, or fast (numpy with a hand-derived backward, plain MLP "
        "Q-networks; docs/off_policy.md); auto: fast where it supports the config")


class DQN(OffPolicyAgent):
    name = "dqn"
    Config = DQNConfig
    trainer_defaults: dict[str, Any] = {"n_envs": 1, "total_steps": 100_000}
    checkpointed = ("q_net", "target_net", "optimizer", "noise_generator", "target_noise_generator")
    probe_settings: dict[str, Any] = {
        "total_steps": 2_000, "learning_starts": 200, "batch_size": 64, "train_freq": 1,
        "lr": 1e-3, "target_update_interval": 100, "exploration_fraction": 0.5,
        "epsilon_start": 1.0, "log_every": 1_000,
    }

    @classmethod
    def check_spaces(cls, obs_space, action_space) -> None:
        refuse_multibinary(cls.name, action_space)
        if not isinstance(action_space, spaces.Discrete):
            raise EnvError(f"dqn needs a Discrete action space, got {action_space}")
        make_encoder(obs_space, (8,))  # raises EnvError naming an unsupported obs space

    def __init__(self, config: DQNConfig, obs_space, action_space, n_envs: int, seed: int,
                 total_steps: int = 0) -> None:
        self.n_heads = config.bootstrap_heads
        extras = {"head_mask": ((self.n_heads,), np.bool_)} if self.n_heads > 1 else None
        super().__init__(config, obs_space, action_space, n_envs, seed, total_steps, extras)
        self.n_actions, self.action_start = int(action_space.n), int(action_space.start)
        net_kwargs = dict(hidden_sizes=config.hidden_sizes, activation=config.activation,
                          dueling=config.dueling, noisy=config.noisy,
                          noisy_sigma0=config.noisy_sigma0, n_heads=self.n_heads)
        self.q_net = QNetwork(obs_space, self.n_actions, **net_kwargs, seed=seed)
        self.target_net = QNetwork(obs_space, self.n_actions, **net_kwargs, seed=seed + 1)
        self.target_net.load_state_dict(self.q_net.state_dict())
        self.target_net.requires_grad_(False)
        # NoisyNet generators, checkpointed with the nets
        self.noise_generator = self.q_net.noise_generator
        self.target_noise_generator = self.target_net.noise_generator
        self.optimizer = make_adam(self.q_net, lr=config.lr)
        self.target_params = FlatParameters(self.target_net)
        # Bootstrapped DQN: the head that acts in each env's current episode
        self.active_head = self.rng.integers(0, self.n_heads, size=n_envs)
        # numpy mirror for acting (views of the parameters, built after FlatParameters moved them)
        self.numpy_q = NumpyQ(self.q_net) if NumpyQ.supports(self.q_net, obs_space) else None
        # the TD step's backend, chosen here once (dqn_backend; dqn_fast.use_fast_backend says
        # when the numpy step applies): NumpyTDStep, or None for autograd in learn()
        self.fast_update = NumpyTDStep(self) if use_fast_backend(self) else None

    # ---- acting ---------------------------------------------------------------------
    def exploration_value(self) -> float:
        """epsilon (or Boltzmann tau) annealed linearly over exploration_fraction of the run."""
        c = self.config
        progress = self.progress / c.exploration_fraction if c.exploration_fraction > 0 else 1.0
        if c.exploration == "boltzmann":
            return anneal("linear", c.temperature_start, c.temperature_end, progress)
        return anneal("linear", c.epsilon_start, c.epsilon_end, progress)

    def q_values(self, obs, noise: bool) -> np.ndarray:
        """Q [B, K, A] as numpy; noise=False evaluates the NoisyNet's mean weights."""
        if self.numpy_q is not None:  # the acting fast path (no NoisyNet)
            return self.numpy_q(obs)
        self.q_net.set_noise(noise)
        try:
            with torch.no_grad():
                return self.q_net(self.to_tensor(obs)).numpy()
        finally:
            self.q_net.set_noise(True)

    def policy(self, obs, deterministic: bool) -> np.ndarray:
        c = self.config
        if deterministic:  # greedy on the heads' mean Q (the ensemble's vote), mean weights
            return self.q_values(obs, noise=False).mean(1).argmax(1) + self.action_start
        if c.noisy:
            self.q_net.reset_noise()  # fresh weight noise for every acting step
        q_all = self.q_values(obs, noise=True)
        q = q_all[:, 0] if self.n_heads == 1 else q_all[np.arange(len(q_all)), self.active_head]
        if c.exploration == "boltzmann":  # pi(a|s) ∝ exp(Q(s,a) / tau), Boltzmann exploration
            gumbel = -np.log(-np.log(self.rng.random(q.shape)))
            actions = (q / self.exploration_value() + gumbel).argmax(1)
        else:
            actions = q.argmax(1)
            if c.exploration == "epsilon_greedy":  # random action with probability epsilon
                explore = self.rng.random(len(actions)) < self.exploration_value()
                if explore.any():
                    actions[explore] = self.rng.integers(0, self.n_actions, int(explore.sum()))
        return actions + self.action_start

    def predict_values(self, obs) -> np.ndarray:
        """V(s) = max_a Q(s, a) (mean over heads, mean weights)."""
        return self.q_values(obs, noise=False).mean(1).max(1)

    # ---- experience -----------------------------------------------------------------
    def stored_action(self, action: np.ndarray) -> np.ndarray:
        return np.asarray(action) - self.action_start

    def transition_extras(self, tr: Transition) -> dict[str, np.ndarray] | None:
        if self.n_heads == 1:
            return None
        done = tr.done
        if done.any():  # one head per episode, drawn at its start
            self.active_head[done] = self.rng.integers(0, self.n_heads, size=int(done.sum()))
        # each head trains on its own bootstrap of the data: mask_k ~ Bernoulli(p)
        return {"head_mask": self.rng.random((self.n_envs, self.n_heads)) < self.config.bootstrap_mask_p}

    # ---- learning -------------------------------------------------------------------
    def learn(self, batch, record: bool) -> dict[str, torch.Tensor]:
        c = self.config
        self.optimizer.lr = anneal(c.lr_schedule, c.lr, 0.0, self.progress)
        fast = self.fast_update is not None and self.fast_update.applies()
        if fast:
            terms = self.fast_update.step(batch, record)  # the same step in numpy (dqn_fast.py)
        else:
            terms = self.autograd_step(batch)
        if self.gradient_steps % c.target_update_interval == 0:
            polyak_update(self.optimizer.flat, self.target_params, c.tau)
        if not record:
            return {}
        return {**self.td_metrics(**terms), "dqn/backend_fast": torch.tensor(float(fast))}

    def autograd_step(self, batch) -> dict[str, Any]:
        """Step 2's gradient step by autograd; returns what the metrics are computed from."""
        c = self.config
        if c.noisy:
            self.q_net.reset_noise()
            self.target_net.reset_noise()
        q_all = self.q_net(batch.obs)  # [B, K, A]
        index = batch.actions.long().view(-1, 1, 1).expand(-1, self.n_heads, 1)
        q = q_all.gather(2, index).squeeze(2)  # Q(s, a) per head, [B, K]
        with torch.no_grad():
            next_target = self.target_net(batch.next_obs)
            if c.double_q:  # Double DQN: online argmax, target evaluation
                best = self.q_net(batch.next_obs).argmax(2, keepdim=True)
                next_q = next_target.gather(2, best).squeeze(2)
            else:
                next_q = next_target.max(2).values
            # n-step TD target y = G + gamma^n (1 - terminated) Q_target(s', a') (Mnih et al. 2015)
            target = batch.rewards.unsqueeze(1) + batch.discounts.unsqueeze(1) * next_q
        td_error = q - target
        per_sample = F.smooth_l1_loss(q, target, reduction="none")  # Huber
        weights = batch.weights.unsqueeze(1)  # prioritized replay's importance weights
        if self.n_heads > 1:
            mask = batch.extras["head_mask"].float()
            loss = (weights * mask * per_sample).sum() / mask.sum().clamp(min=1.0)
        else:
            loss = (weights * per_sample).mean()
        penalty, penalty_stats = self.q_penalty(batch, q_all, q)
        self.step_optimizer(self.optimizer, loss + penalty)
        self.set_priorities(batch, td_error.detach().mean(1))
        return {"loss": loss.detach(), "q_all": q_all.detach(), "q": q.detach(), "target": target,
                "extra": penalty_stats}

    def td_metrics(self, loss: torch.Tensor, q_all: torch.Tensor, q: torch.Tensor, target: torch.Tensor,
                   extra: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """The logged metrics of one step: Q(s, .) [B, K, A], Q(s, a) and y [B, K]."""
        stats = {
            "dqn/loss": loss,
            "dqn/q_mean": q.mean(),
            "dqn/q_max": q_all.max(2).values.mean(),
            "dqn/target_mean": target.mean(),
            "dqn/td_error_abs": (q - target).abs().mean(),
            f"dqn/{self.exploration_key}": torch.tensor(self.exploration_value()),
        }
        if self.n_heads > 1:  # spread of the heads' Q(s, a): the ensemble's uncertainty
            stats["dqn/head_q_std"] = q.std(1).mean()
        return {**stats, **extra}

    def q_penalty(self, batch, q_all: torch.Tensor, q: torch.Tensor) -> tuple[Any, dict[str, torch.Tensor]]:
        """A term added to the TD loss on Q(s, .) [B, K, A] and Q(s, a) [B, K], with its
        metrics: none for DQN; discrete CQL's conservative penalty (offline/cql_discrete.py)."""
        return 0.0, {}

    @property
    def exploration_key(self) -> str:
        return "temperature" if self.config.exploration == "boltzmann" else "epsilon"

    def state_dict(self) -> dict[str, Any]:
        return {**super().state_dict(), "active_head": self.active_head.copy()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        self.active_head = np.asarray(state["active_head"], dtype=np.int64).copy()

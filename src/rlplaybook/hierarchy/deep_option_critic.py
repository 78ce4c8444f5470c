"""Deep option-critic on the shared nets (Bacon, Harb & Precup 2017), trained A2OC-style with
n-step returns over synchronous envs (Harb et al. 2018); docs/hierarchical.md.

One encoder (nets.encoders.make_encoder, any observation space it supports) feeds three
heads: Q_Omega(s, .) over options, per-option softmax intra-option policies pi_w(a|s) and
sigmoid terminations beta_w(s). The policy over options is epsilon-greedy in Q_Omega. Each
env holds its current option until beta fires (or its episode ends). Every n_steps per env,
with G_t the n-step return of the rollout bootstrapped by

    U(s', w) = (1 - beta_w(s')) Q_Omega(s', w) + beta_w(s') V_Omega(s'),  V_Omega = max_w Q_Omega

(zero where s' is terminal), one gradient step on

    c_v (G_t - Q_Omega(s_t, w_t))^2                                          (critic)
    - log pi_w(a_t|s_t) [G_t - Q_Omega(s_t, w_t)] - c_e H(pi_w(.|s_t))         (thm 1, baseline)
    + beta_w(s_t) [Q_Omega(s_t, w) - V_Omega(s_t) + xi]  for w the option that ran into s_t  (thm 2)

with the bracketed weights held constant. The termination term is taken at s_t for the
option of step t - 1 (the same pairs (s', w) as the paper's, shifted by one step so the
rollout holds every state it needs); it is skipped at an episode's first state. xi, the
deliberation cost, keeps an option going unless another is better by more than xi.

The tabular learner (option_critic.py) stays numpy-only; this module is where torch comes in.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from rlplaybook.core.agent import AgentBase, Transition
from rlplaybook.core.config import param, validate
from rlplaybook.core.errors import EnvError
from rlplaybook.nets.encoders import featurizer, make_encoder
from rlplaybook.nets.mlp import POLICY_GAIN, VALUE_GAIN, orthogonal_init
from rlplaybook.nets.policy import ObsConverter


@dataclass
class DeepOptionCriticConfig:
    """Defaults as we read the papers' Atari settings: 8 options, epsilon 0.05 over options,
    xi = 0.01 and entropy 0.01 (Bacon et al. 2017); n-step 5 with RMSprop at 7e-4 (A2OC, Harb
    et al. 2018, whose A3C base these are). The network is our MLP default, not their CNN."""

    n_options: int = param(8, "number of options learned", min=1, max=1024)
    gamma: float = param(0.99, "discount factor", min=0.0, max=1.0)
    n_steps: int = param(5, "env steps per env between updates (the n of the n-step return)", min=1)
    lr: float = param(7e-4, "learning rate", min=0.0, min_exclusive=True)
    optimizer: Literal["rmsprop", "adam"] = param("rmsprop", "optimizer (RMSprop as in A2OC)")
    epsilon: float = param(0.05, "policy over options: probability of a uniform random option",
                           min=0.0, max=1.0)
    xi: float = param(0.01, "termination regulariser (deliberation cost) added to the advantage "
                            "in the termination gradient", min=-1.0, max=1.0)
    ent_coef: float = param(0.01, "entropy bonus on the intra-option policies", min=0.0)
    vf_coef: float = param(0.5, "weight of the critic's squared error", min=0.0)
    termination_coef: float = param(1.0, "weight of the termination loss", min=0.0)
    max_grad_norm: float = param(0.5, "gradient clipping by global norm (0: off)", min=0.0)
    hidden_sizes: tuple[int, ...] = param((64, 64), "hidden layer widths of the shared encoder",
                                          min=1, max=16384)
    activation: str = param("tanh", "hidden activation (tanh, relu, elu, gelu, silu)")


class OptionCriticNet(nn.Module):
    """Shared encoder -> Q_Omega [B, O], intra-option logits [B, O, A], termination logits [B, O]."""

    def __init__(self, obs_space: Any, n_actions: int, n_options: int, hidden_sizes, activation: str):
        super().__init__()
        self.n_options, self.n_actions = n_options, n_actions
        self.encoder = make_encoder(obs_space, hidden_sizes, activation)
        width = self.encoder.out_dim
        self.q = orthogonal_init(nn.Linear(width, n_options), VALUE_GAIN)
        # near-uniform first policies, as for our other policy heads
        self.pi = orthogonal_init(nn.Linear(width, n_options * n_actions), POLICY_GAIN)
        # small gain: every beta starts near 1/2, as the tabular learner's zero logits do
        self.beta = orthogonal_init(nn.Linear(width, n_options), POLICY_GAIN)

    def forward(self, obs) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        h = self.encoder(obs)
        return self.q(h), self.pi(h).view(-1, self.n_options, self.n_actions), self.beta(h)


def _cat(batches: list) -> Any:
    if isinstance(batches[0], dict):
        return {k: torch.cat([b[k] for b in batches]) for k in batches[0]}
    return torch.cat(batches)


def _at(x: Any, index: torch.Tensor) -> Any:
    return {k: v[index] for k, v in x.items()} if isinstance(x, dict) else x[index]


class DeepOptionCritic(AgentBase):
    """Option-critic with neural function approximation, for Discrete action spaces."""

    name: ClassVar[str] = "deep-option-critic"
    Config: ClassVar[type] = DeepOptionCriticConfig
    trainer_defaults: ClassVar[dict[str, Any]] = {"n_envs": 8}
    per_episode_logging: ClassVar[bool] = False

    def __init__(self, config: Any, obs_space: Any, action_space: Any, n_envs: int, seed: int,
                 total_steps: int = 0):
        self.check_spaces(obs_space, action_space)
        self.config = validate(config)
        self.obs_space, self.action_space, self.n_envs = obs_space, action_space, n_envs
        self.n_options, self.n_actions = int(config.n_options), int(action_space.n)
        self.rng = np.random.default_rng(seed)
        self.net = OptionCriticNet(obs_space, self.n_actions, self.n_options, config.hidden_sizes,
                                   config.activation)
        self.to_tensor = ObsConverter(obs_space)
        params = self.net.parameters()
        self.optimizer = (torch.optim.RMSprop(params, lr=config.lr, alpha=0.99, eps=1e-5)
                          if config.optimizer == "rmsprop"
                          else torch.optim.Adam(params, lr=config.lr, eps=1e-5))
        self.current = np.full(n_envs, -1, dtype=np.int64)  # -1: choose at the next act
        self.previous = np.full(n_envs, -1, dtype=np.int64)  # the option that ran into obs (-1: none)
        self.duration = np.zeros(n_envs, dtype=np.int64)
        self.steps = self.updates = 0
        self._pending: tuple | None = None
        self._reset_rollout()
        self._reset_stats()

    @classmethod
    def check_spaces(cls, obs_space: Any, action_space: Any) -> None:
        from gymnasium.spaces import Discrete

        if not isinstance(action_space, Discrete) or int(action_space.start) != 0:
            raise EnvError(f"deep-option-critic cannot use action space {action_space}: it needs a "
                           "Discrete(n) action space starting at 0 (intra-option policies are softmaxes)")
        featurizer(obs_space)  # EnvError naming an observation space the encoders cannot take

    # -- acting ----------------------------------------------------------------------------

    def _choose(self, q: np.ndarray) -> np.ndarray:
        ties = np.where(q == q.max(axis=1, keepdims=True), self.rng.random(q.shape), -1.0)
        chosen = np.argmax(ties, axis=1)
        explore = self.rng.random(len(q)) < self.config.epsilon
        if explore.any():
            chosen[explore] = self.rng.integers(0, self.n_options, size=int(explore.sum()))
        return chosen

    @torch.no_grad()
    def act(self, obs: Any, deterministic: bool = False) -> np.ndarray:
        x = self.to_tensor(obs)
        q, logits, _ = self.net(x)
        rows = torch.arange(q.shape[0])
        if deterministic or q.shape[0] != self.n_envs:
            # greedy and memoryless, as the tabular learner: the best option's likeliest action
            return logits[rows, q.argmax(dim=1)].argmax(dim=1).numpy()
        fresh = self.current < 0
        if fresh.any():
            self.current[fresh] = self._choose(q.numpy()[fresh])
            self.duration[fresh] = 0
        options = torch.as_tensor(self.current)
        probs = torch.softmax(logits[rows, options], dim=1).numpy().astype(np.float64)
        u = self.rng.random((len(probs), 1))
        actions = (u > probs.cumsum(axis=1)).sum(axis=1).clip(max=self.n_actions - 1)
        self._pending = (x, self.current.copy(), self.previous.copy(), actions)
        return actions

    # -- experience ------------------------------------------------------------------------

    def _reset_rollout(self) -> None:
        self.roll: dict[str, list] = {k: [] for k in
                                      ("obs", "options", "previous", "actions", "rewards", "terminated",
                                       "cut", "bootstrap")}

    def _reset_stats(self) -> None:
        self.usage = np.zeros(self.n_options, dtype=np.int64)
        self.ended_durations: list[int] = []
        self.terminations = 0
        self.stat_steps = 0

    def observe(self, transition: Transition) -> None:
        if self._pending is None:  # observe without act (a hand-made transition)
            self.act(transition.obs)
        x, options, previous, actions = self._pending
        self._pending = None
        terminated = np.asarray(transition.terminated, dtype=bool).reshape(-1)
        done = terminated | np.asarray(transition.truncated, dtype=bool).reshape(-1)
        with torch.no_grad():
            q2, _, beta_logits = self.net(self.to_tensor(transition.next_obs))
        rows = torch.arange(self.n_envs)
        w = torch.as_tensor(options)
        beta2 = torch.sigmoid(beta_logits[rows, w]).numpy()
        q2w, v2 = q2[rows, w].numpy(), q2.max(dim=1).values.numpy()
        u2 = (1.0 - beta2) * q2w + beta2 * v2
        r = self.roll
        r["obs"].append(x)
        r["options"].append(options)
        r["previous"].append(previous)
        r["actions"].append(np.asarray(actions, dtype=np.int64))
        r["rewards"].append(np.asarray(transition.reward, dtype=np.float32).reshape(-1))
        r["terminated"].append(terminated)
        r["cut"].append(done)  # the return does not run on past an episode's end
        r["bootstrap"].append(np.where(terminated, 0.0, u2).astype(np.float32))

        self.steps += self.n_envs
        self.stat_steps += self.n_envs
        self.duration += 1
        np.add.at(self.usage, options, 1)
        stops = (self.rng.random(self.n_envs) < beta2) & ~done
        ending = stops | done
        if ending.any():
            self.ended_durations.extend(self.duration[ending].tolist())
            self.terminations += int(stops.sum())
            self.current[ending] = -1
        self.previous = np.where(done, -1, options)

    # -- learning --------------------------------------------------------------------------

    def _returns(self) -> np.ndarray:
        r = self.roll
        rewards, cut, boot = (np.stack(r[k]) for k in ("rewards", "cut", "bootstrap"))
        returns = np.zeros_like(rewards)
        following = boot[-1]
        for t in range(len(rewards) - 1, -1, -1):
            # bootstrap at the rollout's end and where an episode ended (0 if terminal)
            following = np.where(cut[t] | (t == len(rewards) - 1), boot[t], following)
            following = rewards[t] + self.config.gamma * following
            returns[t] = following
        return returns

    def update(self) -> dict[str, float] | None:
        if len(self.roll["obs"]) < self.config.n_steps:
            return None
        c = self.config
        returns = torch.as_tensor(self._returns().reshape(-1))
        obs = _cat(self.roll["obs"])
        w = torch.as_tensor(np.concatenate(self.roll["options"]))
        prev = torch.as_tensor(np.concatenate(self.roll["previous"]))
        a = torch.as_tensor(np.concatenate(self.roll["actions"]))
        self._reset_rollout()

        q, logits, beta_logits = self.net(obs)
        rows = torch.arange(len(w))
        q_w = q[rows, w]
        critic_loss = (returns - q_w).pow(2).mean()
        log_pi = F.log_softmax(logits[rows, w], dim=1)
        advantage = (returns - q_w).detach()
        policy_loss = -(log_pi[rows, a] * advantage).mean()
        entropy = -(log_pi.exp() * log_pi).sum(dim=1).mean()
        live = prev >= 0
        if live.any():
            beta = torch.sigmoid(beta_logits[rows[live], prev[live]])
            q_live = q[live].detach()
            term_adv = q_live[torch.arange(int(live.sum())), prev[live]] - q_live.max(dim=1).values + c.xi
            termination_loss = (beta * term_adv).mean()
        else:
            termination_loss = torch.zeros(())
        loss = (policy_loss - c.ent_coef * entropy + c.vf_coef * critic_loss
                + c.termination_coef * termination_loss)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        max_norm = c.max_grad_norm or float("inf")
        grad_norm = float(torch.nn.utils.clip_grad_norm_(self.net.parameters(), max_norm))
        if np.isfinite(grad_norm):
            self.optimizer.step()
            self.nan_streak = 0
        else:  # a non-finite gradient is skipped, never applied
            self.nan_count += 1
            self.nan_streak += 1
        self.updates += 1
        return {
            "oc/policy_loss": policy_loss.item(),
            "oc/critic_loss": critic_loss.item(),
            "oc/termination_loss": termination_loss.item(),
            "oc/entropy": entropy.item(),
            "oc/q_mean": float(q_w.mean().item()),
            "explore/epsilon": float(c.epsilon),
            "optim/grad_norm": grad_norm,
            **self._option_report(),
        }

    def _option_report(self) -> dict[str, float]:
        """The option statistics (same keys as the tabular learner's) since the last report."""
        steps = max(self.stat_steps, 1)
        report = {
            "options/termination_rate": self.terminations / steps,
            **{f"options/usage/{i}": float(n) / steps for i, n in enumerate(self.usage)},
        }
        # an update covers only n_steps per env, so often no option ended in it: the key is
        # then left out rather than logged as a duration of 0
        if self.ended_durations:
            report["options/duration_mean"] = float(np.mean(self.ended_durations))
        self._reset_stats()
        return report

    def optimizers(self) -> dict[str, Any]:
        return {"optimizer": self.optimizer}

    # -- checkpoints -----------------------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        return {
            "net": self.net.state_dict(), "optimizer": self.optimizer.state_dict(),
            "rng": self.rng.bit_generator.state, "steps": self.steps, "updates": self.updates,
            "nan_count": self.nan_count, "current": self.current.copy(), "previous": self.previous.copy(),
            "duration": self.duration.copy(),
            # in flight: a checkpoint between updates resumes mid-rollout
            "rollout": {k: list(v) for k, v in self.roll.items()},
            "stats": {"usage": self.usage.copy(), "ended_durations": list(self.ended_durations),
                      "terminations": self.terminations, "stat_steps": self.stat_steps},
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.net.load_state_dict(state["net"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.rng.bit_generator.state = state["rng"]
        self.steps, self.updates = int(state["steps"]), int(state["updates"])
        self.nan_count = int(state.get("nan_count", 0))
        for key in ("current", "previous", "duration"):
            getattr(self, key)[...] = np.asarray(state[key])
        self.roll = {k: list(v) for k, v in state["rollout"].items()}
        stats = state["stats"]
        self.usage[...] = np.asarray(stats["usage"])
        self.ended_durations = [int(v) for v in stats["ended_durations"]]
        self.terminations, self.stat_steps = int(stats["terminations"]), int(stats["stat_steps"])

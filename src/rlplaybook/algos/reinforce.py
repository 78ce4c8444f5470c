"""REINFORCE: Monte-Carlo policy gradient, optionally with a learned baseline (Williams
1992; Sutton & Barto 2018, section 13.4; docs/policy_gradients.md).

1. Collect complete episodes with the current policy pi_theta.
2. Returns-to-go G_t (plus gamma^(T-t) V(s_T) where a time limit cut the episode and a
   baseline is learned), advantages G_t - b(S_t).
3. theta <- theta + alpha sum_t grad log pi(A_t|S_t) (G_t - b(S_t)); the baseline V_w
   regresses on G_t.

Strictly on-policy: an episode that began before the last update was sampled partly by an
older policy, so it is dropped rather than used with the wrong likelihoods. With
`normalize_reward` the returns are computed from rewards scaled by the std of the
discounted return, as the other on-policy learners do.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import torch
from gymnasium import spaces

from rlplaybook.algos.on_policy import OnPolicyAgent, OnPolicyConfig
from rlplaybook.buffers.rollout import explained_variance
from rlplaybook.core.agent import Transition
from rlplaybook.core.config import param
from rlplaybook.core.errors import ConfigError
from rlplaybook.core.returns import normalize_advantages, reward_to_go


@dataclass
class REINFORCEConfig(OnPolicyConfig):
    lr: float = param(1e-3, "learning rate (initial, if scheduled)", min=0.0, min_exclusive=True)
    lr_schedule: Literal["constant", "linear", "cosine"] = param("constant", "learning-rate decay to 0")
    ent_coef: float = param(0.0, "entropy bonus coefficient c_e", min=0.0)
    baseline: bool = param(True, "learn V(s) and subtract it from G_t")
    episodes_per_update: int = param(8, "complete episodes per gradient step", min=1)
    normalize_advantages: bool = param(True, "normalise G_t - b(S_t) over the batch")


class REINFORCE(OnPolicyAgent):
    name = "reinforce"
    Config = REINFORCEConfig
    uses_rollout_buffer = False
    probe_settings = {"n_envs": 4, "lr": 3e-3, "episodes_per_update": 16, "total_steps": 8_000}

    def __init__(self, config, obs_space, action_space, *args, **kwargs) -> None:
        if config.recurrent:
            raise ConfigError("reinforce does not support recurrent=true (use ppo or a2c)")
        if isinstance(obs_space, spaces.Dict):
            raise ConfigError(f"reinforce supports array observations, not {obs_space}")
        super().__init__(config, obs_space, action_space, *args, **kwargs)
        self._episodes: list[list[tuple[Any, np.ndarray]]] = [[] for _ in range(self.n_envs)]
        self._started_at = np.zeros(self.n_envs, dtype=np.int64)  # update count at episode start
        self._rewards: list[list[float]] = [[] for _ in range(self.n_envs)]
        self._batch: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []

    def observe(self, tr: Transition) -> None:
        obs_in, result, _mask = self._pending
        self.steps += self.n_envs
        reward = tr.reward if self.reward_norm is None else self.reward_norm(tr.reward, tr.done)
        for i in range(self.n_envs):
            self._episodes[i].append((obs_in[i], result.actions[i]))
            self._rewards[i].append(float(reward[i]))
        self._after_step(tr, result)
        for i in np.flatnonzero(tr.done):
            if self._started_at[i] == self.updates:  # collected by the current policy only
                tail = 0.0
                if tr.truncated[i] and self.config.baseline:
                    tail = float(self.predict_values(tr.next_obs[i : i + 1])[0])
                rewards = np.asarray(self._rewards[i] + [tail])
                returns = reward_to_go(rewards, self.config.gamma)[:-1]
                obs = np.stack([o for o, _ in self._episodes[i]])
                actions = np.stack([a for _, a in self._episodes[i]])
                self._batch.append((obs, actions, returns.astype(np.float32)))
            self._episodes[i], self._rewards[i] = [], []
            self._started_at[i] = self.updates

    def update(self) -> dict[str, float] | None:
        if len(self._batch) < self.config.episodes_per_update:
            return None
        metrics = self.learn()
        self._batch = []
        self.updates += 1
        return metrics

    def learn(self) -> dict[str, float]:
        c = self.config
        lr = self.scheduled_lr()
        ent_coef = self.scheduled_ent_coef()
        obs = torch.as_tensor(np.concatenate([b[0] for b in self._batch]))
        actions = torch.as_tensor(np.concatenate([b[1] for b in self._batch]))
        returns = torch.as_tensor(np.concatenate([b[2] for b in self._batch]))
        dist, value = self.net.dist_and_value(obs)
        adv = returns - value.detach() if c.baseline else returns
        if c.normalize_advantages and adv.numel() > 1:
            adv = normalize_advantages(adv)
        policy_loss = -(dist.log_prob(actions) * adv).mean()
        value_loss = (value - returns).pow(2).mean() if c.baseline else torch.zeros(())
        entropy = dist.entropy().mean()
        loss = policy_loss + c.vf_coef * value_loss - ent_coef * entropy
        grad_norm = self.gradient_step(loss)
        return {
            "reinforce/policy_loss": policy_loss.item(),
            "reinforce/value_loss": value_loss.item(),
            "reinforce/entropy": entropy.item(),
            "reinforce/episodes": len(self._batch),
            "adv/mean": float((returns - value.detach()).mean() if c.baseline else returns.mean()),
            "explained_variance": explained_variance(value.detach().numpy(), returns.numpy())
            if c.baseline else 0.0,
            "optim/grad_norm": grad_norm,
            "optim/lr_policy": lr,
        }

    # ---- persistence ----------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """The shared state plus the episode store: each env's running episode (observations
        as the policy saw them, actions, rewards, the update it began under) and the finished
        episodes waiting for the next update, so a checkpoint taken mid-episode resumes exactly."""
        def stacked(rows: list) -> np.ndarray:
            return np.stack(rows) if rows else np.zeros(0)

        return {
            **super().state_dict(),
            "episodes": {
                "obs": [stacked([o for o, _ in ep]) for ep in self._episodes],
                "actions": [stacked([a for _, a in ep]) for ep in self._episodes],
                "rewards": [np.asarray(r, dtype=np.float64) for r in self._rewards],
                "started_at": self._started_at.copy(),
                "batch": [list(episode) for episode in self._batch],
            },
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        store = state.get("episodes")
        if store is None:  # a checkpoint from before the store was saved: start afresh
            return
        self._episodes = [list(zip(np.asarray(obs), np.asarray(actions)))
                          for obs, actions in zip(store["obs"], store["actions"])]
        self._rewards = [np.asarray(r, dtype=np.float64).tolist() for r in store["rewards"]]
        self._started_at = np.asarray(store["started_at"], dtype=np.int64).copy()
        self._batch = [tuple(np.asarray(x) for x in episode) for episode in store["batch"]]

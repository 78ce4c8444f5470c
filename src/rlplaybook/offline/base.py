"""What BC, TD3+BC, IQL and CQL share: learning from batches a dataset collector hands over
(offline/collector.py), the unit-box action mapping, optional state normalisation from the
dataset's statistics, and the offline diagnostics every one of them logs.

Offline, one Trainer step is one gradient step: the collector samples a batch of dataset
transitions, the Trainer passes it to `observe_rollout` and calls `update`, which learns on
it. Online (offline-to-online fine-tuning, the agent contract test) the same agent keeps the
off-policy replay rhythm of algos/off_policy.py: `observe` stores, `update` samples.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from gymnasium import spaces

from rlplaybook.algos.off_policy import OffPolicyAgent, OffPolicyConfig, check_continuous
from rlplaybook.buffers.replay import ReplayBatch
from rlplaybook.core.agent import Transition
from rlplaybook.core.config import param
from rlplaybook.core.errors import ConfigError, EnvError
from rlplaybook.core.spaces import UnitBox

OBS_STD_EPS = 1e-3  # added to the state std (Fujimoto & Gu 2021, section 5)


@dataclass
class OfflineConfig(OffPolicyConfig):
    normalize_obs: bool = param(False, "normalise states by the dataset's mean and std (acting too)")
    log_every: int = param(1_000, "gradient steps between metric lines (offline; env steps online)", min=1)


class OfflineAgent(OffPolicyAgent):
    offline = True  # `train` needs --dataset (experiment/run.py checks it)
    Config: Any = OfflineConfig
    # total_steps counts gradient steps offline; evaluations every 5k of them
    trainer_defaults: dict[str, Any] = {"n_envs": 1, "total_steps": 100_000, "eval_every": 5_000}

    @classmethod
    def check_spaces(cls, obs_space, action_space) -> None:
        cls.check_actions(obs_space, action_space)
        if not isinstance(obs_space, spaces.Box):  # datasets hold no Dict observations (datasets.py)
            raise EnvError(f"{cls.name} learns from datasets of Box observations, got {obs_space}")

    @classmethod
    def check_actions(cls, obs_space, action_space) -> None:
        """The continuous learners' Box actions (discrete-cql overrides it)."""
        if isinstance(action_space, spaces.Discrete):
            raise EnvError(f"{cls.name} needs a 1-D Box action space, got {action_space} "
                           "(for Discrete actions: discrete-cql)")
        check_continuous(cls.name, obs_space, action_space)

    def __init__(self, config, obs_space, action_space, n_envs: int, seed: int, total_steps: int = 0) -> None:
        super().__init__(config, obs_space, action_space, n_envs, seed, total_steps)
        discrete = isinstance(action_space, spaces.Discrete)  # discrete CQL's
        self.box = None if discrete else UnitBox(action_space)
        self.action_dim = int(action_space.n) if discrete else action_space.shape[0]
        size = int(np.prod(obs_space.shape)) if obs_space.shape else 1
        self.obs_mean, self.obs_std = torch.zeros(size), torch.ones(size)
        self._batch: ReplayBatch | None = None
        self.behaviour: Any = None  # offline/behaviour.BehaviourKL (IQL, CQL) when behaviour_kl > 0
        self.checkpointed = (*self.checkpointed, "obs_mean", "obs_std")

    # ---- the dataset ----------------------------------------------------------------
    @property
    def batch_size(self) -> int:
        return self.config.batch_size

    # replay settings with no meaning for the uniformly sampled one-step transitions the dataset
    # collector hands over: refused rather than silently ignored (online fine-tuning keeps them)
    DATASET_REFUSES = {"prioritized": False, "n_step": 1, "her": False, "bootstrap_heads": 1}

    def bind_dataset(self, data: Any) -> None:
        """The run's dataset (offline.datasets.TransitionSet), before training: its state
        statistics when normalize_obs."""
        for name, default in self.DATASET_REFUSES.items():
            value = getattr(self.config, name, default)
            if value != default:
                shown, allowed = (str(v).lower() if isinstance(v, bool) else v for v in (value, default))
                raise ConfigError(f"{self.name} learns from a dataset's one-step transitions, sampled "
                                  f"uniformly: {name}={shown} does not apply (allowed: {name}={allowed})")
        if not self.config.normalize_obs:
            return
        if data.obs.ndim != 2 or not np.issubdtype(data.obs.dtype, np.floating):
            raise ConfigError(
                f"normalize_obs=true needs flat float observations, the dataset has "
                f"{data.obs.dtype} of shape {data.obs.shape[1:]}"
            )
        obs = data.obs.astype(np.float64)
        self.obs_mean.copy_(torch.as_tensor(obs.mean(0)))
        self.obs_std.copy_(torch.as_tensor(obs.std(0) + OBS_STD_EPS))

    def normalize(self, obs: torch.Tensor) -> torch.Tensor:
        if not self.config.normalize_obs:
            return obs
        return (obs - self.obs_mean) / self.obs_std

    def observe_rollout(self, transitions: Transition) -> None:
        """A batch of dataset transitions from the dataset collector, learned on by the next
        `update` (the Trainer calls it right after)."""
        tr = transitions
        self._batch = ReplayBatch(
            obs=self.to_tensor(tr.obs),
            actions=torch.as_tensor(self.stored_action(tr.action)),
            rewards=torch.as_tensor(np.asarray(tr.reward, dtype=np.float32)),
            next_obs=self.to_tensor(tr.next_obs),
            discounts=torch.as_tensor(
                self.config.gamma * (1.0 - np.asarray(tr.terminated, dtype=np.float32))
            ),
            weights=torch.ones(len(tr.reward)),
            slots=np.zeros(0, dtype=np.int64),
            extras={},
        )

    def stored_action(self, action: np.ndarray) -> np.ndarray:
        return self.box.to_unit(action)

    # ---- learning -------------------------------------------------------------------
    def update(self) -> dict[str, float] | None:
        if self._batch is None:  # online: the replay rhythm
            return super().update()
        batch, self._batch = self._batch, None
        self.steps += 1  # a Trainer step: one gradient step
        self.gradient_steps += 1
        log_now = self.steps >= self.next_log
        skipped_before = self.nan_count
        stats = self.learn(batch, record=log_now)
        self.nan_streak = self.nan_streak + 1 if self.nan_count > skipped_before else 0
        if not log_now:
            return None
        self._stats.append(stats)
        self.next_log = (self.steps // self.config.log_every + 1) * self.config.log_every
        return self.flush_metrics()

    def flush_metrics(self) -> dict[str, float]:
        metrics = super().flush_metrics()
        if self._offline_steps():  # the replay is only filled online
            metrics = {k: v for k, v in metrics.items() if not k.startswith("replay/")}
        return metrics

    def _offline_steps(self) -> bool:
        return self.buffer.size == 0

    def learn(self, batch: ReplayBatch, record: bool) -> dict[str, torch.Tensor]:
        batch = batch._replace(obs=self.normalize(batch.obs), next_obs=self.normalize(batch.next_obs))
        return self.gradient_step(batch, record)

    def gradient_step(self, batch: ReplayBatch, record: bool) -> dict[str, torch.Tensor]:
        """One gradient step on a batch whose states are normalised and actions in [-1, 1]."""
        raise NotImplementedError

    # ---- acting ---------------------------------------------------------------------
    def policy(self, obs, deterministic: bool) -> np.ndarray:
        with torch.no_grad():
            return self.box.to_env(
                self.unit_action(self.normalize(self.to_tensor(obs)), deterministic).numpy()
            )

    def unit_action(self, obs: torch.Tensor, deterministic: bool) -> torch.Tensor:
        raise NotImplementedError

    @torch.no_grad()
    def predict_values(self, obs) -> np.ndarray:
        obs_t = self.normalize(self.to_tensor(obs))
        return self.q_value(obs_t, self.unit_action(obs_t, True)).numpy()

    def q_value(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """The critics' pessimistic Q(s, a) (BC, which has none: zeros)."""
        return torch.zeros(len(action))


def offline_stats(
    q_data: torch.Tensor, q_policy: torch.Tensor, policy_action: torch.Tensor, data_action: torch.Tensor
) -> dict[str, torch.Tensor]:
    """What offline users watch: Q on the dataset's actions against Q on the policy's (a policy
    Q far above the data's is extrapolation error), and how far the policy strays from the
    data (the BC loss, mean squared distance in the unit box)."""
    return {
        "offline/q_data_mean": q_data.detach().mean(),
        "offline/q_policy_mean": q_policy.detach().mean(),
        "offline/bc_mse": (policy_action.detach() - data_action).pow(2).sum(-1).mean(),
    }

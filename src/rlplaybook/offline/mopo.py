"""MOPO (Yu et al. 2020, "MOPO: Model-based Offline Policy Optimization"): MBPO on a fixed
dataset with an uncertainty-penalised reward.

    first gradient step: fit the ensemble to the whole dataset (held-out early stopping)
    every `model_refresh_every` gradient steps (and at the first):
        from `rollout_starts` dataset states, roll the current policy h = `rollout_length`
        steps in the model (a random member per row and step, sampled from its Gaussian),
        storing (s, a, r~, s') with   r~ = r_hat - lambda * max_i ||Sigma_i(s, a)||_F
        (Sigma_i the i-th member's predicted std of [s' - s, r]: the paper's u(s, a), eq. 9)
    every gradient step: SAC's update (algos/sac.py) on a batch mixing dataset and imagined
        transitions, imagined:real = `imagined_ratio` : 1 (model_based/mbpo.py)

The model is fitted once: the dataset does not change, so a refit would only redraw its
initialisation. The machinery is MBPO's (model_based/mbpo.py: imagined buffer, batch mixing;
replay_dynamics.py: the ensemble, `model_step`, checkpoints); this module adds where the
rollouts start (the dataset, not a replay) and the penalty. States are not normalised (the
model and the imagined buffer work in the env's units).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from gymnasium import spaces

from rlplaybook.core.config import param
from rlplaybook.core.errors import ConfigError
from rlplaybook.model_based.ensemble import fit_ensemble
from rlplaybook.model_based.mbpo import MBPO, MBPOConfig
from rlplaybook.offline.base import OfflineAgent, OfflineConfig, offline_stats


@dataclass
class ModelOfflineConfig(MBPOConfig, OfflineConfig):
    rollout_length: int = param(5, "model rollout length h (MOPO: 1 or 5)", min=1)
    imagined_ratio: float = param(
        19.0, "imagined transitions per dataset one in each SAC batch (MOPO: 95% imagined)", min=0.0
    )
    rollout_starts: int = param(
        5_000,
        "dataset start states of the model rollouts per refresh (MOPO: 50,000, for 1M-transition datasets)",
        min=1,
    )
    imagined_retain: int = param(5, "refreshes of imagined data kept", min=1)
    model_refresh_every: int = param(
        1_000,
        "gradient steps between imagined-data refreshes (the model is fitted once, to the whole dataset)",
        min=1,
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.normalize_obs:
            raise ConfigError(
                "normalize_obs=true is not supported by the model-based offline learners: "
                "their model and imagined data work in the env's units (allowed: false)"
            )


class ModelOfflineSAC(OfflineAgent, MBPO):
    """MBPO driven by the dataset collector: what MOPO and MOReL share. Subclasses say what an
    imagined step stores (`imagine`)."""

    Config: Any = ModelOfflineConfig
    checkpointed = MBPO.checkpointed
    trainer_defaults: dict[str, Any] = OfflineAgent.trainer_defaults
    probe_settings: dict[str, Any] = MBPO.probe_settings

    @classmethod
    def check_spaces(cls, obs_space, action_space) -> None:
        if not isinstance(obs_space, spaces.Box) or len(obs_space.shape) != 1:
            raise ConfigError(
                f"{cls.name} models flat vector states: needs a 1-D Box observation space "
                f"(allowed: shape (d,)), got {obs_space}"
            )
        super().check_spaces(obs_space, action_space)

    def __init__(self, config, obs_space, action_space, n_envs: int, seed: int, total_steps: int = 0) -> None:
        super().__init__(config, obs_space, action_space, n_envs, seed, total_steps)
        self.data_arrays: dict[str, np.ndarray] | None = None
        self._imagine_stats: dict[str, float] = {}

    def bind_dataset(self, data: Any) -> None:
        super().bind_dataset(data)
        # replay_arrays' layout (time-major [T, 1, ...], episodes in order: the k-step model
        # loss rolls along them); actions in the unit box, as MBPO's replay stores them
        self.data_arrays = {
            "obs": np.asarray(data.obs, dtype=np.float32)[:, None],
            "actions": self.box.to_unit(np.asarray(data.actions)).astype(np.float32)[:, None],
            "rewards": np.asarray(data.rewards, dtype=np.float32)[:, None],
            "next_obs": np.asarray(data.next_obs, dtype=np.float32)[:, None],
            "dones": (np.asarray(data.terminated) | np.asarray(data.truncated)).astype(np.float32)[:, None],
        }

    def rollout_start_states(self, n: int) -> torch.Tensor:
        if self.data_arrays is None:  # online, with no dataset bound: the replay, as MBPO
            return self.buffer.sample(n).obs
        index = self.rng.integers(0, len(self.data_arrays["obs"]), n)
        return torch.as_tensor(self.data_arrays["obs"][index, 0])

    def update(self) -> dict[str, float] | None:
        if self._batch is not None and self.data_arrays is not None:
            if self.fits == 0:
                self.model_metrics = fit_ensemble(
                    self.model, self.model_optimizer, self.data_arrays, self.config, self.rng
                )
                self.fits = 1
            if self.imagined_size == 0 or self.steps - self.steps_at_fit >= self.config.model_refresh_every:
                self.steps_at_fit = self.steps  # offline: the step of the last refresh
                self.imagine()
        return super().update()

    def gradient_step(self, batch, record: bool) -> dict[str, torch.Tensor]:
        stats = MBPO.learn(self, batch, record)
        if record:
            with torch.no_grad():
                q_data = self.critic(batch.obs, batch.actions).min(0).values
                action = self.actor(batch.obs).mode()
                stats.update(offline_stats(q_data, self.q_value(batch.obs, action), action, batch.actions))
        return stats

    def q_value(self, obs, action):
        return self.critic(obs, action).min(0).values

    def unit_action(self, obs: torch.Tensor, deterministic: bool) -> torch.Tensor:
        dist = self.actor(obs)
        return dist.mode() if deterministic else dist.sample()

    def flush_metrics(self) -> dict[str, float]:
        metrics = super().flush_metrics()
        metrics.update(self._imagine_stats)
        return metrics

    def state_dict(self) -> dict[str, Any]:
        state = super().state_dict()
        # the one fit's model/* metrics, logged on every line after it (no refit follows a resume)
        state["model_offline"] = {
            "model_metrics": dict(self.model_metrics),
            "imagine_stats": dict(self._imagine_stats),
        }
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        m = state["model_offline"]
        self.model_metrics = {k: float(v) for k, v in m["model_metrics"].items()}
        self._imagine_stats = {k: float(v) for k, v in m["imagine_stats"].items()}


@dataclass
class MOPOConfig(ModelOfflineConfig):
    penalty_lambda: float = param(
        1.0,
        "lambda of the reward penalty r_hat - lambda u(s, a) (MOPO: 0.5-5; 0: MBPO on the dataset)",
        min=0.0,
    )


class MOPO(ModelOfflineSAC):
    name = "mopo"
    Config = MOPOConfig

    @torch.no_grad()
    def imagine(self) -> None:
        c = self.config
        s = self.rollout_start_states(c.rollout_starts)
        penalties, magnitudes = [], []
        for _ in range(c.rollout_length):
            a = self.actor(s).sample()
            s_next, r_hat = self.model_step(s, a, sample=True)
            r = r_hat - c.penalty_lambda * self.uncertainty(s, a)
            penalties.append((r_hat - r).sum())
            magnitudes.append(r.abs().sum())
            self.store_imagined(s, a, r, s_next)
            s = s_next
        total = float(sum(magnitudes))
        self._imagine_stats = {
            "mopo/penalty_share": float(sum(penalties)) / total if total > 0 else 0.0,
            "mopo/lambda": float(c.penalty_lambda),
            "mopo/h": float(c.rollout_length),
        }

    def uncertainty(self, s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """u(s, a) = max_i ||Sigma_i(s, a)||_F, the Frobenius norm of member i's diagonal std
        (the predicted aleatoric spread, which the paper found to track the model error
        better than the members' disagreement); the reward's own std is left out when the
        reward is the env's known one."""
        _, std = self.model.predict(s, a)  # [E, B, d + 1]
        if self.known_reward is not None:
            std = std[..., : self.obs_dim]
        return std.norm(dim=-1).max(0).values

"""Conservative Q-Learning for Discrete actions (Kumar et al. 2020, section 3.2 and its Atari
experiments: CQL(H) on a DQN): DQN's update, learned from a dataset, with the penalty

    cql_alpha * E_{s~D}[ log sum_a exp Q(s, a) - Q(s, a_data) ]

added to the TD loss. With a finite action set the log-sum-exp is exact (no sampling, unlike
the continuous cql.py). It pushes Q down on the actions the data did not take and up on the
ones it did, so the greedy policy cannot chase a Q the data never checked: the extrapolation
error that sinks plain DQN trained on a narrow dataset (cql_alpha=0 is that control).

Per gradient step, on a dataset batch: the DQN TD loss (Huber, Double-DQN target, hard target
copy every target_update_interval gradient steps; algos/dqn.py) plus the penalty above. The
greedy policy is argmax_a Q(s, a). `cql/conservative_gap` is the penalty before its weight;
`offline/action_match` the share of dataset states where the greedy action is the data's.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from gymnasium import spaces

from rlplaybook.algos.dqn import DQN, DQNConfig
from rlplaybook.core.config import param
from rlplaybook.core.errors import EnvError
from rlplaybook.offline.base import OfflineAgent, OfflineConfig


@dataclass
class DiscreteCQLConfig(OfflineConfig, DQNConfig):
    cql_alpha: float = param(1.0, "weight of the conservative penalty (paper, Atari: 1 or 4)", min=0.0)


class DiscreteCQL(OfflineAgent, DQN):
    name = "discrete-cql"
    Config = DiscreteCQLConfig
    checkpointed = DQN.checkpointed

    @classmethod
    def check_actions(cls, obs_space, action_space) -> None:
        if not isinstance(action_space, spaces.Discrete):
            raise EnvError(f"discrete-cql needs a Discrete action space, got {action_space} "
                           "(for Box actions: cql)")
        DQN.check_spaces(obs_space, action_space)

    # DQN's actions, values and TD update, not the continuous learners' unit box
    stored_action = DQN.stored_action
    policy = DQN.policy
    predict_values = DQN.predict_values

    def gradient_step(self, batch, record: bool) -> dict[str, Any]:
        return DQN.learn(self, batch, record)

    def q_values(self, obs, noise: bool) -> np.ndarray:
        """DQN's, on the states normalised as the learner saw them (normalize_obs)."""
        if self.config.normalize_obs:
            obs = self.normalize(self.to_tensor(obs)).numpy()
        return DQN.q_values(self, obs, noise)

    def q_penalty(self, batch, q_all: torch.Tensor, q: torch.Tensor) -> tuple[Any, dict[str, torch.Tensor]]:
        gap = (torch.logsumexp(q_all, dim=2) - q).mean()  # >= 0; 0 only if one action has all the mass
        with torch.no_grad():
            greedy = q_all.mean(1).argmax(1)
            stats = {
                "cql/conservative_gap": gap.detach(),
                "offline/q_data_mean": q.mean(),
                "offline/q_policy_mean": q_all.mean(1).max(1).values.mean(),
                "offline/action_match": (greedy == batch.actions.long()).float().mean(),
            }
        return self.config.cql_alpha * gap, stats  # cql_alpha=0: naive offline DQN, the gap only watched

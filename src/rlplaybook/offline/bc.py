"""Behaviour cloning: regress a deterministic policy onto the dataset's actions.

Per gradient step, on a dataset batch (actions in the unit box):
    minimise E[(mu(s) - a)^2],  mu(s) = tanh(MLP(s))
Settings: the BC baseline of Fujimoto & Gu 2021 (TD3+BC, appendix: 2x256 ReLU, Adam 3e-4,
batch 256). The floor every offline RL method must beat on the same data (docs/offline.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch

from rlplaybook.algos.off_policy import make_adam
from rlplaybook.nets.q_networks import DeterministicActor
from rlplaybook.offline.base import OfflineAgent, OfflineConfig, offline_stats


@dataclass
class BCConfig(OfflineConfig):
    pass


class BC(OfflineAgent):
    name = "bc"
    Config = BCConfig
    checkpointed = ("actor", "actor_optimizer")

    def __init__(
        self, config: BCConfig, obs_space, action_space, n_envs: int, seed: int, total_steps: int = 0
    ) -> None:
        super().__init__(config, obs_space, action_space, n_envs, seed, total_steps)
        self.actor = DeterministicActor(obs_space, self.action_dim, config.hidden_sizes, config.activation)
        self.actor_optimizer = make_adam(self.actor, lr=config.lr)

    def unit_action(self, obs: torch.Tensor, deterministic: bool) -> torch.Tensor:
        return self.actor(obs)

    def gradient_step(self, batch, record: bool) -> dict[str, Any]:
        action = self.actor(batch.obs)
        loss = (action - batch.actions).pow(2).mean()
        self.step_optimizer(self.actor_optimizer, loss)
        if not record:
            return {}
        zeros = torch.zeros(len(action))
        stats = offline_stats(zeros, zeros, action, batch.actions)
        del stats["offline/q_data_mean"], stats["offline/q_policy_mean"]  # no critic
        return {**stats, "bc/loss": loss.detach()}

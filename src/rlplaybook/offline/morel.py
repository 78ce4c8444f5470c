"""MOReL (Kidambi et al. 2020, "MOReL: Model-Based Offline Reinforcement Learning"): policy
learning in a pessimistic MDP built from the dataset's model.

The pessimistic MDP: from (s, a), if the ensemble's disagreement
    disc(s, a) = max_{i, j} || mu_i(s, a) - mu_j(s, a) ||_2
(mu_i the i-th member's mean prediction of s' - s, env units; the paper's USAD detector)
exceeds `halt_threshold`, the step enters HALT: reward -kappa (`halt_penalty`) and the rollout
ends there (a terminal transition, discount 0: HALT is absorbing). Otherwise the step is the
model's, as MBPO's.

The policy learner is MOPO's (offline/mopo.py, without the reward penalty): SAC on dataset
transitions mixed with h-step rollouts of the current policy in the pessimistic MDP, the
model fitted once to the dataset. The paper plans with NPG instead; SAC on imagined data is
the substitution here.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from rlplaybook.core.config import param
from rlplaybook.offline.mopo import ModelOfflineConfig, ModelOfflineSAC


@dataclass
class MOReLConfig(ModelOfflineConfig):
    halt_threshold: float = param(
        1.0,
        "ensemble disagreement (max pairwise distance of the members' "
        "mean s' - s) above which a step enters HALT",
        min=0.0,
        min_exclusive=True,
    )
    halt_penalty: float = param(100.0, "kappa: the reward of entering HALT is -kappa", min=0.0)


class MOReL(ModelOfflineSAC):
    name = "morel"
    Config = MOReLConfig
    checkpointed = ModelOfflineSAC.checkpointed + ("imagined_discounts_buffer",)

    def __init__(self, config, obs_space, action_space, n_envs: int, seed: int, total_steps: int = 0) -> None:
        super().__init__(config, obs_space, action_space, n_envs, seed, total_steps)
        self.imagined_discounts_buffer = torch.zeros(len(self.imagined_rewards))

    def imagined_discounts(self, idx: torch.Tensor) -> torch.Tensor:
        return self.imagined_discounts_buffer[idx]

    @torch.no_grad()
    def disagreement(self, s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        mean, _ = self.model.predict(s, a)  # [E, B, d + 1]
        delta = mean[..., : self.obs_dim]
        return torch.cdist(delta.transpose(0, 1), delta.transpose(0, 1)).amax(dim=(1, 2))

    @torch.no_grad()
    def imagine(self) -> None:
        c = self.config
        s = self.rollout_start_states(c.rollout_starts)
        starts = len(s)
        for _ in range(c.rollout_length):
            if len(s) == 0:
                break
            a = self.actor(s).sample()
            s_next, r = self.model_step(s, a, sample=True)
            halt = self.disagreement(s, a) > c.halt_threshold
            r = torch.where(halt, torch.tensor(-c.halt_penalty), r)
            pos = self.imagined_pos
            self.store_imagined(s, a, r, s_next)
            idx = (pos + torch.arange(len(s))) % len(self.imagined_rewards)
            self.imagined_discounts_buffer[idx] = torch.where(halt, 0.0, c.gamma)
            s = s_next[~halt]
        self._imagine_stats = {
            "morel/halt_fraction": 1.0 - len(s) / starts,
            "morel/threshold": float(c.halt_threshold),
            "morel/kappa": float(c.halt_penalty),
        }

"""Mixing intrinsic and extrinsic rewards for any agent, with the accounting of
docs/exploration.md: the `bonus` stage of the transition pipeline (experiment/transitions.py).

Per vector step the transform rates the transitions with the bonus module and hands on

    r_t = r_ext_t + beta_t * clip(r_int_t / sigma_int, 0, bonus_clip)

where sigma_int is the running std of the raw bonus (normalised and clipped to a sane range
before mixing, as Burda et al. 2018 normalise RND's) and beta_t follows the configured
schedule (start larger, decay once dense rewards take over). Acting is never transformed,
so evaluation always runs with the intrinsic reward off. Each update's metrics gain
`reward/ext_mean`, `reward/int_mean` (the beta-scaled term actually added),
`reward/total_mean`, `reward/intrinsic_share` and `bonus/beta`, averaged over the steps since
the last update.

For an agent that learns the `reward_int` stream (`separate`; PPO int_value_head=true) it
keeps the two apart instead: `reward` = r_ext and `reward_int` = beta_t * clip(...), for the
agent's own intrinsic value head.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from rlplaybook.core.agent import Transition
from rlplaybook.core.running_stats import RunningMeanStd
from rlplaybook.core.schedules import anneal
from rlplaybook.core.streams import TransitionTransform


class BonusTransform(TransitionTransform):
    key = "bonus"
    changes = frozenset({"reward", "reward_int"})

    def __init__(self, bonus: Any, config: Any, total_steps: int,
                 cells: tuple[Any, tuple[int, int]] | None = None, separate: bool = False) -> None:
        self.bonus, self.bonus_config, self.total_steps = bonus, config, max(1, total_steps)
        normalize = config.bonus_normalize
        if normalize == "auto":
            normalize = "std" if config.bonus in ("icm", "rnd") else "off"
        self.bonus_rms = RunningMeanStd(()) if bonus is not None and normalize == "std" else None
        self.separate = bonus is not None and separate  # the agent learns reward_int apart
        self.env_steps = 0
        self.sums = np.zeros(3)  # sum r_ext, sum beta r_int, samples since the last update
        # state-visit counts of grid-like envs: (obs -> cell index function, grid shape)
        self.cell_of, self.grid_shape = cells if cells is not None else (None, None)
        self.visits = None if cells is None else np.zeros(int(np.prod(self.grid_shape)), dtype=np.int64)

    def beta(self) -> float:
        c = self.bonus_config
        if c.bonus_beta_final is None:
            return c.bonus_beta
        return anneal(c.bonus_schedule, c.bonus_beta, c.bonus_beta_final, self.env_steps / self.total_steps)

    def intrinsic(self, t: Transition) -> np.ndarray:
        """beta_t * clip(r_int / sigma, 0, c) for this vector step."""
        raw = self.bonus.reward(t.obs, t.action, t.next_obs)
        if self.bonus_rms is not None:
            self.bonus_rms.update(raw)
            raw = raw / np.sqrt(self.bonus_rms.var + 1e-8)
        return self.beta() * np.clip(raw, 0.0, self.bonus_config.bonus_clip)

    def __call__(self, t: Transition) -> Transition:
        r_ext = np.asarray(t.reward, dtype=np.float64)
        n = len(r_ext)
        if self.visits is not None:
            np.add.at(self.visits, self.cell_of(t.next_obs), 1)
        if self.bonus is None:
            r_int = np.zeros(n)
        else:
            r_int = self.intrinsic(t)
            if self.separate:  # learned by its own value head, with its own discount
                t = dataclasses.replace(t, reward_int=r_int)
            else:
                t = dataclasses.replace(t, reward=r_ext + r_int)
        self.sums += (r_ext.sum(), r_int.sum(), n)
        self.env_steps += n
        return t

    def metrics(self) -> dict[str, float]:
        ext, int_, n = self.sums / max(self.sums[2], 1.0)
        self.sums[:] = 0.0
        # reward/intrinsic_share = int / (ext + int), on magnitudes: step costs make r_ext negative
        share = abs(int_) / max(1e-8, abs(ext) + abs(int_))
        out = {"reward/ext_mean": float(ext), "reward/int_mean": float(int_),
               "reward/total_mean": float(ext + int_), "reward/intrinsic_share": float(share)}
        if self.bonus is not None:
            out["bonus/beta"] = self.beta()
            out.update(self.bonus.metrics())
        return out

    def state_dict(self) -> dict[str, Any]:
        state: dict[str, Any] = {"env_steps": self.env_steps, "sums": self.sums.copy()}
        if self.bonus is not None:
            state["bonus"] = self.bonus.state_dict()
        if self.bonus_rms is not None:
            state["bonus_rms"] = self.bonus_rms.state_dict()
        if self.visits is not None:
            state["visits"] = self.visits.copy()
        return state

    def load_state_dict(self, state: Any) -> None:
        self.env_steps = int(state["env_steps"])
        if "sums" in state:  # absent from checkpoints written before it was kept
            self.sums[:] = np.asarray(state["sums"], dtype=np.float64)
        if self.bonus is not None:
            self.bonus.load_state_dict(state["bonus"])
        if self.bonus_rms is not None:
            self.bonus_rms.load_state_dict(state["bonus_rms"])
        if self.visits is not None:
            self.visits[:] = np.asarray(state["visits"])

"""Potential-based reward shaping for any algorithm (Ng et al. 1999; docs/shaping_curriculum.md).

The agent learns from

    r_train = r + gamma * alpha_{t+1} Phi(s') - alpha_t Phi(s),   Phi(s') = 0 when s' is terminal,
    alpha_t = anneal(alpha_0 -> alpha_final over shaping_anneal_fraction of the run)

(the seed's r + alpha_t (gamma Phi(s') - Phi(s)), with alpha_t Phi read as one potential
that changes over time, so the shaping still telescopes while alpha moves).

while the Trainer, episode statistics and evaluations keep the true reward r: shaping is
the last stage of the transition pipeline before `observe` (experiment/transitions.py), so
it works for tabular, on- and off-policy learners alike. A truncated episode keeps Phi(s_T)
(the state was not terminal, only the clock ran out), so truncation and termination shape
differently, as they bootstrap differently. gamma must be the learner's own discount for
the optimum to be preserved (see `rlplaybook.shaping.mdp` for the derivation), so it is
taken from the algorithm.

Each update's metrics gain `shaping/alpha`, `shaping/true_reward_mean`,
`shaping/shaped_reward_mean` (the alpha-weighted term, per env step) and
`shaping/shaped_share` = sum |shaping term| / (sum |shaping term| + sum |r|), all over the
last ~1000 env steps (SHARE_WINDOW) (exponentially weighted, so tabular learners that report
every step and deep ones that report every rollout give the same curve): the seed's
"proportion of shaped vs true reward over time".
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from rlplaybook.core.agent import Transition
from rlplaybook.core.config import param
from rlplaybook.core.errors import ConfigError
from rlplaybook.core.schedules import anneal
from rlplaybook.core.streams import TransitionTransform
from rlplaybook.experiment.extensions import Extension
from rlplaybook.experiment.transitions import add_transform
from rlplaybook.shaping.potentials import (
    Potential,
    function_potential,
    goal_distance_potential,
    value_potential,
)

SHARE_WINDOW = 1000  # env steps behind the logged reward shares
SHARE_DECAY = 1.0 - 1.0 / SHARE_WINDOW


@dataclass
class ShapingConfig:
    shaping: Literal["off", "distance", "value", "function"] = param(
        "off", "potential Phi: off, distance (minus distance to goal), value (the agent's V), "
        "function (shaping_function)")
    shaping_alpha: float = param(0.5, "starting weight alpha_0 of the shaping term (suggested: small)",
                                 min=0.0, max=1e6)
    shaping_alpha_final: float = param(0.0, "weight alpha anneals to (suggested: alpha -> 0)",
                                       min=0.0, max=1e6)
    shaping_schedule: Literal["constant", "linear", "exponential", "cosine"] = param(
        "linear", "how alpha moves from shaping_alpha to shaping_alpha_final")
    shaping_anneal_fraction: float = param(
        0.5, "fraction of total_steps over which alpha anneals (then stays final)",
        min=0.0, max=1.0, min_exclusive=True)
    shaping_function: str = param("", "shaping='function': Phi as 'module:function' of an obs batch")


class ShapingTransform(TransitionTransform):
    """Hands on r + alpha_t (gamma Phi(s') - Phi(s)); reports the reward shares."""

    key = "shaping"
    changes = frozenset({"reward"})

    def __init__(self, potential: Potential, gamma: float, config: ShapingConfig, total_steps: int) -> None:
        self.potential, self.gamma, self.cfg = potential, gamma, config
        self.anneal_steps = max(1.0, config.shaping_anneal_fraction * total_steps)
        self.steps = 0
        self._sums = np.zeros(5)  # |true|, |shaped|, true, shaped, steps: decayed sums

    def alpha_at(self, steps: int) -> float:
        c = self.cfg
        return anneal(c.shaping_schedule, c.shaping_alpha, c.shaping_alpha_final, steps / self.anneal_steps)

    @property
    def alpha(self) -> float:
        return self.alpha_at(self.steps)

    def __call__(self, t: Transition) -> Transition:
        reward = np.asarray(t.reward, dtype=np.float64)
        # alpha_t Phi is a time-varying potential: gamma a_{t+1} Phi(s') - a_t Phi(s) still
        # telescopes along an episode (Devlin & Kudenko 2012), so annealing keeps the optimum
        alpha, alpha_next = self.alpha, self.alpha_at(self.steps + len(reward))
        phi_next = np.where(t.terminated, 0.0, self.potential(t.next_obs))  # Phi(terminal) = 0
        shaped = self.gamma * alpha_next * phi_next - alpha * self.potential(t.obs)
        self.steps += len(reward)
        self._sums *= SHARE_DECAY ** len(reward)
        self._sums += (np.abs(reward).sum(), np.abs(shaped).sum(), reward.sum(), shaped.sum(), len(reward))
        return dataclasses.replace(t, reward=reward + shaped)

    def metrics(self) -> dict[str, float]:
        abs_true, abs_shaped, true, shaped, count = self._sums
        if count == 0:
            return {}
        out = {"shaping/alpha": self.alpha,
               "shaping/true_reward_mean": true / count, "shaping/shaped_reward_mean": shaped / count}
        if abs_true + abs_shaped > 0:
            out["shaping/shaped_share"] = abs_shaped / (abs_true + abs_shaped)
        return out

    def state_dict(self) -> dict[str, Any]:
        return {"steps": self.steps, "sums": self._sums.copy()}

    def load_state_dict(self, state: Any) -> None:
        self.steps = int(state["steps"])
        if "sums" in state:  # absent from checkpoints written before it was kept
            self._sums[:] = np.asarray(state["sums"], dtype=np.float64)


class ShapingExtension(Extension):
    key = "shaping"
    Config = ShapingConfig

    @classmethod
    def enabled(cls, config: ShapingConfig) -> bool:
        return config.shaping != "off"

    def __init__(self, config: ShapingConfig, spec: Any) -> None:
        super().__init__(config, spec)
        c = config
        if c.shaping_schedule == "exponential" and min(c.shaping_alpha, c.shaping_alpha_final) <= 0:
            raise ConfigError(
                f"shaping_schedule 'exponential' needs shaping_alpha > 0 and shaping_alpha_final > 0, "
                f"got {c.shaping_alpha} and {c.shaping_alpha_final}; use 'linear' to reach 0")
        if c.shaping == "function" and not c.shaping_function:
            raise ConfigError("shaping='function' needs shaping_function='module:function'")
        if c.shaping != "function" and c.shaping_function:
            raise ConfigError(f"shaping_function is set but shaping={c.shaping!r}; set shaping=function")
        self._potential = function_potential(c.shaping_function) if c.shaping == "function" else None
        if c.shaping == "distance":
            from rlplaybook.envs.make import make_env
            from rlplaybook.envs.sources import env_options

            env = make_env(spec.env, **env_options(spec.trainer))
            try:
                self._potential = goal_distance_potential(env, spec.env)
            finally:
                env.close()

    def wrap_agent(self, agent: Any, obs_space: Any, action_space: Any) -> Any:
        potential = self._potential or value_potential(agent, self.spec.algo)
        gamma = float(getattr(self.spec.agent, "gamma", 0.99))  # the learner's own discount
        stage = ShapingTransform(potential, gamma, self.config, self.spec.trainer.total_steps)
        return add_transform(agent, stage)

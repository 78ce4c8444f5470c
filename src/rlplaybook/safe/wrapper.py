"""The Lagrangian penalty around any agent (seed §4, "in practice"):

    r_safe_t = r_t - lambda c_t,        lambda <- [lambda + eta_lambda (J_C - d)]_+

Per vector step the wrapper reads c_t from info["cost"], hands the inner agent r_safe and
keeps each env's episode cost return; every `lagrange_episodes` finished episodes their mean
cost return J_C takes one multiplier step. Each update's metrics gain `cost/return` (mean
cost return of the episodes finished since the last report), `cost/rate` (cost per env step)
and `lagrange/lambda`. Acting is untouched, so evaluation sees the policy alone.

An agent with `supports_cost` (PPO / SAC cost_critic=true) learns a cost critic instead: it
gets the unpenalised reward, c_t as `Transition.cost`, and the multiplier itself
(`bind_cost_multiplier`), and puts lambda into its own advantage or actor loss.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from rlplaybook.core.agent import AgentWrapper, Transition
from rlplaybook.safe.costs import step_costs
from rlplaybook.safe.lagrange import LagrangeMultiplier


class LagrangianAgent(AgentWrapper):
    def __init__(self, agent: Any, multiplier: LagrangeMultiplier | None, n_envs: int,
                 episodes_per_update: int, env_id: str = "the env") -> None:
        super().__init__(agent)
        self.multiplier, self.episodes_per_update, self.env_id = multiplier, episodes_per_update, env_id
        self.episode_cost = np.zeros(n_envs)
        self.pending: list[float] = []  # cost returns not yet used by a multiplier step
        self.reported: list[float] = []  # cost returns since the last metrics line
        self.cost_sum, self.cost_steps = 0.0, 0
        self.separate = bool(getattr(agent, "supports_cost", False))
        if self.separate:
            agent.bind_cost_multiplier(multiplier)

    @property
    def lam(self) -> float:
        return 0.0 if self.multiplier is None else self.multiplier.value

    def observe(self, t: Transition) -> None:
        cost = step_costs(t.infos, t.done, self.env_id)
        self.episode_cost += cost
        self.cost_sum += float(cost.sum())
        self.cost_steps += len(cost)
        if self.separate:
            self.agent.observe(dataclasses.replace(t, cost=cost))
        else:
            reward = np.asarray(t.reward, dtype=np.float64) - self.lam * cost
            self.agent.observe(dataclasses.replace(t, reward=reward))
        done = t.done
        if done.any():
            finished = self.episode_cost[done].tolist()
            self.episode_cost[done] = 0.0
            self.reported.extend(finished)
            self.pending.extend(finished)
            if self.multiplier is not None and len(self.pending) >= self.episodes_per_update:
                self.multiplier.update(self.pending)
                self.pending = []

    def accounting(self) -> dict[str, float]:
        out = {"cost/rate": self.cost_sum / max(1, self.cost_steps), "lagrange/lambda": self.lam}
        if self.reported:
            out["cost/return"] = float(np.mean(self.reported))
        self.reported, self.cost_sum, self.cost_steps = [], 0.0, 0
        return out

    def state_dict(self) -> dict[str, Any]:
        own: dict[str, Any] = {"pending": list(self.pending)}
        if self.multiplier is not None:
            own["multiplier"] = self.multiplier.state_dict()
        return {**super().state_dict(), "constraint": own}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        own = state["constraint"]
        self.pending = [float(x) for x in own["pending"]]
        if self.multiplier is not None:
            self.multiplier.load_state_dict(own["multiplier"])

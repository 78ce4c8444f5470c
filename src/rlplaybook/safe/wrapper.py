"""The Lagrangian penalty for any agent (docs/safe_rl.md), the first stage of the transition
pipeline (experiment/transitions.py):

    r_safe_t = r_t - lambda c_t,        lambda <- [lambda + eta_lambda (J_C - d)]_+

Per vector step the transform reads c_t from info["cost"], hands on r_safe and keeps each
env's episode cost return; every `lagrange_episodes` finished episodes their mean cost return
J_C takes one multiplier step (after this step's penalty, which used the old lambda). Each
update's metrics gain `cost/return` (mean cost return of the episodes finished since the last
report), `cost/rate` (cost per env step) and `lagrange/lambda`. Acting is never transformed,
so evaluation sees the policy alone.

For an agent that learns the `cost` stream (`separate`; PPO / SAC cost_critic=true) it hands
on the unpenalised reward and c_t as `Transition.cost`; the agent holds the multiplier
itself (`bind_cost_multiplier`, by the constraint extension) and puts lambda into its own
advantage or actor loss.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from rlplaybook.core.agent import Transition
from rlplaybook.core.streams import TransitionTransform
from rlplaybook.safe.costs import step_costs
from rlplaybook.safe.lagrange import LagrangeMultiplier


class LagrangianTransform(TransitionTransform):
    key = "constraint"
    changes = frozenset({"reward", "cost"})

    def __init__(self, multiplier: LagrangeMultiplier | None, n_envs: int, episodes_per_update: int,
                 env_id: str = "the env", separate: bool = False) -> None:
        self.multiplier, self.episodes_per_update, self.env_id = multiplier, episodes_per_update, env_id
        self.episode_cost = np.zeros(n_envs)
        self.pending: list[float] = []  # cost returns not yet used by a multiplier step
        self.reported: list[float] = []  # cost returns since the last metrics line
        self.cost_sum, self.cost_steps = 0.0, 0
        self.separate = separate  # the agent learns the cost stream apart

    @property
    def lam(self) -> float:
        return 0.0 if self.multiplier is None else self.multiplier.value

    def __call__(self, t: Transition) -> Transition:
        cost = step_costs(t.infos, t.done, self.env_id)
        self.episode_cost += cost
        self.cost_sum += float(cost.sum())
        self.cost_steps += len(cost)
        if self.separate:
            out = dataclasses.replace(t, cost=cost)
        else:
            out = dataclasses.replace(t, reward=np.asarray(t.reward, dtype=np.float64) - self.lam * cost)
        done = t.done
        if done.any():
            finished = self.episode_cost[done].tolist()
            self.episode_cost[done] = 0.0
            self.reported.extend(finished)
            self.pending.extend(finished)
            if self.multiplier is not None and len(self.pending) >= self.episodes_per_update:
                self.multiplier.update(self.pending)
                self.pending = []
        return out

    def metrics(self) -> dict[str, float]:
        out = {"cost/rate": self.cost_sum / max(1, self.cost_steps), "lagrange/lambda": self.lam}
        if self.reported:
            out["cost/return"] = float(np.mean(self.reported))
        self.reported, self.cost_sum, self.cost_steps = [], 0.0, 0
        return out

    def state_dict(self) -> dict[str, Any]:
        # the running episodes' cost returns too: a resumed run steps lambda as the first would
        own: dict[str, Any] = {"pending": list(self.pending), "episode_cost": self.episode_cost.copy(),
                               "reported": list(self.reported), "cost_sum": self.cost_sum,
                               "cost_steps": self.cost_steps}
        if self.multiplier is not None:
            own["multiplier"] = self.multiplier.state_dict()
        return own

    def load_state_dict(self, state: Any) -> None:
        self.pending = [float(x) for x in state["pending"]]
        if "episode_cost" in state:  # absent from checkpoints written before they were kept
            self.episode_cost[:] = np.asarray(state["episode_cost"], dtype=np.float64)
            self.reported = [float(x) for x in state["reported"]]
            self.cost_sum, self.cost_steps = float(state["cost_sum"]), int(state["cost_steps"])
        if self.multiplier is not None:
            self.multiplier.load_state_dict(state["multiplier"])

"""Potentials Phi(s) for potential-based shaping, each a batched `obs -> [n]` function.

- `goal_distance_potential(env)`: minus the distance to the goal. Goal envs (Dict obs with
  `achieved_goal` / `desired_goal`) use the Euclidean distance between the two; grid envs
  (our GridWorld: `rows`, `cols`, `goals`) the Manhattan distance to the nearest goal cell,
  held as one table indexed by the state number.
- `value_potential(agent)`: the agent's own value estimate, `predict_values(obs)` for deep
  agents and the V table for tabular ones (the "learned value baseline").
- `function_potential("module:function")`: any user function of a batch of observations.

Potentials only need to be functions of the state: any such Phi leaves the optimal policy
unchanged (see `rlplaybook.shaping.mdp`), a good one only makes it quicker to find.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any

import numpy as np

from rlplaybook.core.errors import ConfigError, EnvError

Potential = Callable[[Any], np.ndarray]


def grid_distance_table(rows: int, cols: int, goals: Any) -> np.ndarray:
    """Phi[s] = -min_g |row(s) - row(g)| + |col(s) - col(g)| over the goal cells, [rows*cols]."""
    r, c = np.divmod(np.arange(rows * cols), cols)
    cells = np.asarray(list(goals), dtype=np.int64).reshape(-1, 2)
    dist = np.abs(r[:, None] - cells[None, :, 0]) + np.abs(c[:, None] - cells[None, :, 1])
    return -dist.min(axis=1).astype(np.float64)


def goal_distance_potential(env: Any, env_id: str = "") -> Potential:
    inner = getattr(env, "unwrapped", env)
    space = env.observation_space
    if hasattr(space, "spaces") and {"achieved_goal", "desired_goal"} <= set(space.spaces):
        def phi(obs: dict) -> np.ndarray:
            diff = np.asarray(obs["achieved_goal"], np.float64) - np.asarray(obs["desired_goal"], np.float64)
            return -np.linalg.norm(diff.reshape(len(diff), -1), axis=1)

        return phi
    if all(hasattr(inner, a) for a in ("rows", "cols", "goals")):
        positive = [cell for cell, reward in dict(inner.goals).items() if reward > 0] or list(inner.goals)
        table = grid_distance_table(inner.rows, inner.cols, positive)
        return lambda obs: table[np.asarray(obs, dtype=np.int64).reshape(-1)]
    raise EnvError(
        f"shaping='distance' needs a goal env (Dict observation with achieved_goal and desired_goal) "
        f"or a grid env with goal cells; env {env_id or type(inner).__name__!r} has observation space "
        f"{space}; use shaping='value' or shaping='function'"
    )


def value_potential(agent: Any, algo: str = "") -> Potential:
    if hasattr(agent, "predict_values"):
        return lambda obs: np.asarray(agent.predict_values(obs), dtype=np.float64).reshape(-1)
    if hasattr(agent, "V"):  # tabular learners: V(s) = max_a Q(s, a) (or the TD(0) table)
        return lambda obs: agent.V[np.asarray(obs, dtype=np.int64).reshape(-1)]
    raise ConfigError(
        f"shaping='value' needs an agent with value estimates (predict_values or a V table); "
        f"algorithm {algo!r} has neither; use shaping='distance' or shaping='function'"
    )


def function_potential(target: str) -> Potential:
    module, sep, attr = target.partition(":")
    if not sep or not module or not attr:
        raise ConfigError(f"shaping_function {target!r} is not 'module:function'")
    try:
        fn = getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError) as exc:
        raise ConfigError(f"shaping_function {target!r} cannot be imported: {exc}") from None
    if not callable(fn):
        raise ConfigError(f"shaping_function {target!r} is not callable")
    return lambda obs: np.asarray(fn(obs), dtype=np.float64).reshape(-1)

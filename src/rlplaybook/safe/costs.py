"""Per-step costs from a vector env's info dict.

Env interface: every `step` puts the step's cost c_t >= 0 in `info["cost"]`. With SAME_STEP
autoreset the info of a step that ended an episode is the reset's, and the step's own info
sits under `info["final_info"]`, so the cost of a finishing step is read from there.
"""

from __future__ import annotations

import numpy as np

from rlplaybook.core.errors import EnvError


def _masked(info: dict, key: str, n: int) -> tuple[np.ndarray, np.ndarray]:
    values = info.get(key)
    if values is None:
        return np.zeros(n), np.zeros(n, dtype=bool)
    present = info.get(f"_{key}", np.ones(n, dtype=bool))
    return np.asarray(values, dtype=np.float64), np.asarray(present, dtype=bool)


def step_costs(info: dict, done: np.ndarray, env_id: str = "the env") -> np.ndarray:
    """c_t per env of one vector step (final_info where the episode ended)."""
    done = np.asarray(done, dtype=bool)
    n = len(done)
    cost, present = _masked(info, "cost", n)
    if done.any():
        final_cost, final_present = _masked(info.get("final_info", {}), "cost", n)
        cost = np.where(done, final_cost, cost)
        present = np.where(done, final_present, present)
    if not present.all():
        raise EnvError(f"the constraint needs a per-step cost in info['cost']; {env_id} did not report one "
                       f"(envs {np.flatnonzero(~present).tolist()})")
    return cost

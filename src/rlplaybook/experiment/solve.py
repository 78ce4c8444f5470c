"""`rlplaybook solve` and `rlplaybook bandit`: the model-known and stateless corners."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from rlplaybook.core.config import apply_overrides, param, validate
from rlplaybook.core.errors import ConfigError, unknown
from rlplaybook.envs.make import make_env

SOLVERS = ("value-iteration", "policy-iteration")


@dataclass
class SolveConfig:
    gamma: float = param(0.99, "discount factor", min=0.0, max=1.0)
    tol: float = param(1e-8, "value-iteration stopping tolerance (max-norm change)",
                       min=0.0, min_exclusive=True)


def solve(method: str, env_id: str, overrides: dict[str, Any]) -> dict[str, Any]:
    from rlplaybook.tabular import MDP, policy_iteration, value_iteration

    if method not in SOLVERS:
        raise ConfigError(unknown("solver", method, SOLVERS))
    cfg = validate(apply_overrides(SolveConfig(), overrides))
    env = make_env(env_id)
    try:
        mdp = MDP.from_gymnasium(env, gamma=cfg.gamma)
        n_states = int(env.observation_space.n)
    finally:
        env.close()
    if method == "value-iteration":
        result = value_iteration(mdp, tol=cfg.tol)
    else:
        result = policy_iteration(mdp)
    # from_gymnasium appends one absorbing sink state for terminations: report the env's own
    return {
        "V": np.asarray(result.V)[:n_states].tolist(),
        "policy": np.asarray(result.policy)[:n_states].tolist(),
        "iterations": int(result.iterations),
    }


def bandit(
    agent: str,
    arms: int,
    runs: int,
    steps: int,
    seed: int,
    nonstationary: bool,
    overrides: dict[str, Any],
    plot_path: str | None,
) -> dict[str, Any]:
    from rlplaybook.tabular.bandits import BANDIT_AGENTS, run_bandit

    if agent not in BANDIT_AGENTS:
        raise ConfigError(unknown("bandit agent", agent, BANDIT_AGENTS))
    for name, value, lo in (("--arms", arms, 2), ("--runs", runs, 1), ("--steps", steps, 1)):
        if value < lo:
            raise ConfigError(f"{name} {value} is out of range (at least {lo})")
    params = validate(apply_overrides(BANDIT_AGENTS[agent](), overrides))
    result = run_bandit(agent, arms=arms, runs=runs, steps=steps, seed=seed,
                        nonstationary=nonstationary, **vars(params))
    out = {
        "average_reward": np.asarray(result["average_reward"]).tolist(),
        "optimal_action": np.asarray(result["optimal_action"]).tolist(),
    }
    if plot_path:
        out["plot"] = _plot_bandit(out, agent, plot_path)
    return out


def _plot_bandit(result: dict[str, Any], agent: str, path: str) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (top, bottom) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    top.plot(result["average_reward"], color="tab:blue")
    top.set_ylabel("average reward")
    bottom.plot(np.asarray(result["optimal_action"]) * 100, color="tab:orange")
    bottom.set_ylabel("% optimal action")
    bottom.set_xlabel("steps")
    top.set_title(f"{agent} on the k-armed testbed")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path

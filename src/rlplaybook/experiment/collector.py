"""Collectors: where the Trainer's experience comes from.

The Trainer (experiment/trainer.py) owns what every run shares: step counting, episode
statistics, observing and updating the agent, logging, NaN guards and rollback, and the
evaluation / checkpoint / early-stop events. A collector owns only the envs: it steps them
with the agent's `act` and hands back what happened. Two exist:

- `VectorEnvCollector`: the in-process vector env, one vector step per `collect` call;
- `distributed.rollouts.RayCollector`: W Ray env-runner actors, one round of all of them
  per call (each runner steps its own `VectorEnvCollector`, so acting, the true final
  observation, the NaN check and the episode accumulators are this file's code).

A collector's `collect(agent)` returns a sequence of `Collected` records, which the Trainer
consumes in order; checkpoints and events happen only between two `collect` calls, where a
collector's state (`state_dict`) is whole. The protocol:

- `n_envs`: envs stepped per record (all runners together);
- `envs`: the vector env when it is in this process (callbacks `set_attr` on it), else None;
- `start(seed, state)`: reset the envs with `seed`, then restore `state` (a `state_dict()`,
  or None); returns why the restore was only approximate, or None;
- `collect(agent)`: step; a sequence of `Collected`;
- `state_dict()`: plain data to resume from exactly (env snapshots, observation,
  episode accumulators, ...);
- `summary()`: extra entries for summary.json;
- `close()`: release the envs.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np
import torch

from rlplaybook.core.agent import Agent, Transition
from rlplaybook.experiment.guards import finite_checker, zero_non_finite

NO_EPISODES = np.zeros(0)


class Collected:
    """What the Trainer consumes from one vector step (or one remote rollout).

    `transition`: to `observe` (None where the step was not finite, or was observed where it
    was collected); `rollout`: a whole rollout collected and observed elsewhere, for the
    agent's `observe_rollout` (Ray on-policy runners); `steps`: env steps it covers, all envs
    together; `returns` / `lengths`: the episodes that ended, in env order; `done` / `info`:
    the step's done mask and info, for `Callback.on_episodes` (None where not known);
    `nonfinite`: vector steps skipped because a reward or observation was NaN/inf;
    `metrics`: a line the Trainer logs as it is (a Ray runner restarted, ...), or None."""

    __slots__ = ("steps", "transition", "rollout", "returns", "lengths", "done", "info", "nonfinite",
                 "metrics")

    def __init__(self, steps: int, transition: Transition | None = None, rollout: Any = None,
                 returns: np.ndarray = NO_EPISODES, lengths: np.ndarray = NO_EPISODES,
                 done: np.ndarray | None = None, info: dict | None = None, nonfinite: int = 0,
                 metrics: dict[str, Any] | None = None) -> None:
        self.steps = steps
        self.transition = transition
        self.rollout = rollout
        self.returns = returns
        self.lengths = lengths
        self.done = done
        self.info = info
        self.nonfinite = nonfinite
        self.metrics = metrics


class Collector(Protocol):
    n_envs: int
    envs: Any

    def start(self, seed: int, state: dict[str, Any] | None) -> str | None: ...

    def collect(self, agent: Agent) -> Sequence[Collected]: ...

    def state_dict(self) -> dict[str, Any]: ...

    def summary(self) -> dict[str, Any]: ...

    def close(self) -> None: ...


class VectorEnvCollector:
    """A vector env stepped in this process: `act`, `envs.step`, the true final observation
    swapped into `next_obs` where an episode ended (SAME_STEP autoreset), one `isfinite` check
    of rewards and float observations, and the episode accumulators."""

    def __init__(self, envs: Any) -> None:
        self.envs = envs
        self.n_envs = envs.num_envs
        self.obs_ok = finite_checker(envs.single_observation_space)
        self.obs: Any = None  # what the agent acts on next
        self.ep_return = np.zeros(self.n_envs, dtype=np.float64)
        self.ep_length = np.zeros(self.n_envs, dtype=np.int64)

    def start(self, seed: int, state: dict[str, Any] | None) -> str | None:
        """Reset the envs; a resumed or rolled-back run then puts back each env's saved state
        and the observation it was about to act on."""
        obs, _ = self.envs.reset(seed=seed)
        if state is not None and state.get("snapshots") is not None:
            self.envs.call("restore_snapshot", state["snapshots"])
            self.obs = _to_numpy(state["obs"])
            self.ep_return[:] = np.asarray(state["ep_return"])
            self.ep_length[:] = np.asarray(state["ep_length"])
            return None
        self.obs = obs
        self.ep_return[:] = 0.0
        self.ep_length[:] = 0
        if state is None:
            return None
        return str(state.get("refused") or "the checkpoint's envs were not in this process (ray_workers)")

    def collect(self, agent: Agent) -> tuple[Collected]:
        return (self.step(agent),)

    def step(self, agent: Agent) -> Collected:
        obs = self.obs
        action = agent.act(obs)
        next_obs, reward, terminated, truncated, info = self.envs.step(action)
        done = terminated | truncated
        any_done = done.any()
        real_next = _with_final_obs(next_obs, info, done) if any_done else next_obs
        if np.isfinite(reward).all() and (self.obs_ok is None or self.obs_ok(real_next)):
            out = Collected(self.n_envs, Transition(obs, action, reward, real_next, terminated,
                                                    truncated, info))
        else:  # not shown to the agent; zeroed so acting can go on
            out = Collected(self.n_envs, nonfinite=1)
            reward = np.nan_to_num(reward, nan=0.0, posinf=0.0, neginf=0.0)
            next_obs = zero_non_finite(next_obs)
        self.ep_return += reward
        self.ep_length += 1
        if any_done:
            out.done, out.info = done, info
            out.returns, out.lengths = self.ep_return[done], self.ep_length[done]
            self.ep_return[done] = 0.0
            self.ep_length[done] = 0
        self.obs = next_obs
        return out

    def state_dict(self) -> dict[str, Any]:
        """Plain-data snapshots of each sub-env, the observation being acted on and the
        episode accumulators (or why they cannot be taken)."""
        if self.obs is None:
            return {"snapshots": None, "refused": "the envs were never started"}
        snaps = list(self.envs.call("snapshot")) if hasattr(self.envs, "call") else []
        refused = [s["refused"] for s in snaps if "refused" in s]
        if refused or len(snaps) != self.n_envs:
            return {"snapshots": None, "refused": "; ".join(refused) or "not an EnvSlot vector env"}
        return {"snapshots": [s["state"] for s in snaps], "obs": self.obs,
                "ep_return": self.ep_return.copy(), "ep_length": self.ep_length.copy()}

    def summary(self) -> dict[str, Any]:
        return {}

    def close(self) -> None:
        self.envs.close()


def _with_final_obs(next_obs: Any, info: dict, done: np.ndarray) -> Any:
    """Put the true final observations (SAME_STEP autoreset) where episodes ended."""
    final = info.get("final_obs")
    if final is None:
        return next_obs
    rows = np.flatnonzero(done)
    if isinstance(next_obs, dict):
        out = {k: v.copy() for k, v in next_obs.items()}
        for k in out:
            out[k][rows] = np.stack([final[i][k] for i in rows])
        return out
    out = next_obs.copy()  # next_obs is what the agent acts on next: left as it is
    out[rows] = np.stack(list(final[rows]))
    return out


def _to_numpy(obs: Any) -> Any:
    if isinstance(obs, dict):
        return {k: _to_numpy(v) for k, v in obs.items()}
    return obs.numpy().copy() if isinstance(obs, torch.Tensor) else np.array(obs)

"""The seam between the Trainer (owns the loop) and an algorithm (owns its learning).

An algorithm is any class with this shape; it never steps environments, logs, evaluates or
writes checkpoints itself. Acting and learning meet only through `act` / `observe` /
`update`, so bonus modules, constraints and remote env-runners can hook in between.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar, Protocol

import numpy as np


@dataclass
class Transition:
    """One vector-env step, every array with a leading `n_envs` axis.

    `next_obs` is the true successor: where an episode ended it is the final observation
    (gymnasium's `info["final_obs"]`), not the reset observation, so bootstrapping on
    truncation uses V(s_T) and termination drops the bootstrap.
    """

    obs: Any
    action: np.ndarray
    reward: np.ndarray
    next_obs: Any
    terminated: np.ndarray
    truncated: np.ndarray
    infos: dict = field(default_factory=dict)
    # Optional streams for agents that learn them apart from `reward` (None: not given).
    # reward_int: the scaled intrinsic bonus, set by explore.wrapper.BonusAgent when the
    # agent has `supports_intrinsic` (PPO int_value_head=true); `reward` is then extrinsic.
    # cost: c_t from info["cost"], set by safe.wrapper.LagrangianAgent when the agent has
    # `supports_cost` (PPO / SAC cost_critic=true); `reward` is then not penalised.
    reward_int: np.ndarray | None = None
    cost: np.ndarray | None = None

    @property
    def done(self) -> np.ndarray:
        return self.terminated | self.truncated


class Agent(Protocol):
    """Required members below. Optional ones the shared parts look for:
    `predict_values(obs)` (V estimates, for the value probes), `probe_settings` (config for
    `rlplaybook probe`), `recurrent` (True: evaluation passes `episode_starts=` to `act` so
    memory resets per episode) and `bind_env(env)` (given the env before training; HER uses
    its `compute_reward`)."""

    name: ClassVar[str]
    Config: ClassVar[type]
    # Fields of the Trainer config this algorithm wants different by default (e.g. n_envs).
    trainer_defaults: ClassVar[dict[str, Any]]
    # Tabular learners log one metrics line per episode; deep ones one line per update.
    per_episode_logging: ClassVar[bool]

    def __init__(
        self, config: Any, obs_space: Any, action_space: Any, n_envs: int, seed: int,
        total_steps: int = 0,
    ) -> None:
        """`total_steps` is the run's budget, for schedules that span the whole run."""

    @classmethod
    def check_spaces(cls, obs_space: Any, action_space: Any) -> None:
        """Raise EnvError naming the space when the algorithm cannot handle it."""

    def act(self, obs: Any, deterministic: bool = False) -> np.ndarray:
        """Batched actions for a batch of observations (greedy when deterministic)."""

    def observe(self, transition: Transition) -> None:
        """Take in one vector step of experience."""

    def update(self) -> dict[str, float] | None:
        """Learn if it is time to; return the update's diagnostics, else None."""

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...


class AgentWrapper:
    """Composition around an agent (bonuses, reward terms, Lagrangian penalties).

    Everything not overridden is forwarded, optional members included (`recurrent`,
    `predict_values`, `bind_env`, ...), so the Trainer, evaluation and checkpoints treat a
    wrapped agent like the agent itself. Subclasses extend `state_dict` with their own state
    under their own key and call `super()` for the inner agent's.
    """

    def __init__(self, agent: Any) -> None:
        self.agent = agent

    def __getattr__(self, name: str) -> Any:
        if name == "agent":  # not set yet (e.g. during unpickling): no recursion
            raise AttributeError(name)
        return getattr(self.agent, name)

    def act(self, obs: Any, deterministic: bool = False, **kwargs: Any) -> np.ndarray:
        return self.agent.act(obs, deterministic, **kwargs)

    def observe(self, transition: Transition) -> None:
        self.agent.observe(transition)

    def update(self) -> dict[str, float] | None:
        """The inner agent's update; when it reports, the wrapper's own `accounting()`
        (metrics since the last report) rides along."""
        metrics = self.agent.update()
        if metrics is None:
            return None
        return {**metrics, **self.accounting()}

    def accounting(self) -> dict[str, float]:
        return {}

    def state_dict(self) -> dict[str, Any]:
        return {"agent": self.agent.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.agent.load_state_dict(state["agent"])

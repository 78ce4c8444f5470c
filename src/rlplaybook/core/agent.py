"""The seam between the Trainer (owns the loop) and an algorithm (owns its learning).

An algorithm is a class with the members of `Agent` (every registered one derives from
`AgentBase` for the defaults); it never steps environments, logs, evaluates or writes
checkpoints itself. Acting and learning meet only through `act` / `observe` / `update`, so
bonus modules, constraints and remote env-runners can hook in between; the guards reach an
algorithm only through `innermost`, `optimizers()`, `learning_rate_fields()` and the NaN
counters, and exploration noise only through `BehaviourPolicyAgent`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields, is_dataclass
from typing import Any, ClassVar, Protocol, runtime_checkable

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
    # reward_int: the scaled intrinsic bonus, set by the bonus transform when the agent
    # learns that stream (PPO int_value_head=true); `reward` is then extrinsic.
    # cost: c_t from info["cost"], set by the constraint transform when the agent learns it
    # (PPO / SAC cost_critic=true); `reward` is then not penalised. The transforms and their
    # order: experiment/transitions.py; which agent learns which stream: core/streams.py.
    reward_int: np.ndarray | None = None
    cost: np.ndarray | None = None

    @property
    def done(self) -> np.ndarray:
        return self.terminated | self.truncated


@runtime_checkable
class Agent(Protocol):
    """The members the Trainer, evaluation, checkpoints, guards and extensions use; nothing
    else of an algorithm is read or written from outside it. `AgentBase` supplies the
    defaults of the guard members, and tests/core/test_agent_contract.py runs every
    registered algorithm through all of them.

    Optional members, looked for by name where they apply: `predict_values(obs)` (V
    estimates, for the value probes), `probe_settings` (config for `rlplaybook probe`),
    `recurrent` (True: evaluation passes `episode_starts=` to `act` so memory resets per
    episode), `act_sampled(obs, rng, episode_starts=)` (evaluation actions sampled from the
    policy with the caller's numpy Generator, moving no training state; needed by
    `eval_deterministic=false`, experiment/evaluation.py), `bind_env(env)` (given the env
    before training; HER uses its `compute_reward`),
    `reward_streams` (the streams of `Transition` it can learn, checked against what the
    extensions produce in one place at `resolve`: experiment/transitions.check_streams) with
    `bind_cost_multiplier(m)` for agents that learn `cost`, and the behaviour-policy hook of
    `BehaviourPolicyAgent`."""

    name: ClassVar[str]
    Config: ClassVar[type]
    # Fields of the Trainer config this algorithm wants different by default (e.g. n_envs).
    trainer_defaults: ClassVar[dict[str, Any]]
    # Tabular learners log one metrics line per episode; deep ones one line per update.
    per_episode_logging: ClassVar[bool]

    # ---- numerical guards (experiment/guards.py, the Trainer's NaN rollback) -------------
    # optimizer steps skipped for a non-finite gradient, all run long (checkpointed)
    nan_count: int
    # updates in a row that skipped one; `nan_patience` of them roll the run back, after
    # which the Trainer sets it to 0
    nan_streak: int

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

    def optimizers(self) -> Mapping[str, Any]:
        """Every optimizer the agent steps, by attribute name (torch optimizers and
        nets.flat.FlatAdam); a NaN rollback lowers their learning rates."""

    def learning_rate_fields(self) -> tuple[str, ...]:
        """The config fields holding learning rates. Schedules re-read them every update, so
        a rollback scales them as well as the optimizers (and a resume scales them again)."""


class AgentBase:
    """Defaults for `Agent`'s guard members: no optimizers, no skipped steps, and the
    learning rates are the config's float fields named `lr` or `*_lr`. An algorithm with
    optimizers overrides `optimizers()`; one that can skip a step counts it in `nan_count`
    and `nan_streak`."""

    nan_count: int = 0
    nan_streak: int = 0

    def optimizers(self) -> dict[str, Any]:
        return {}

    def learning_rate_fields(self) -> tuple[str, ...]:
        config = getattr(self, "config", None)
        if not is_dataclass(config):
            return ()
        return tuple(f.name for f in fields(config)
                     if (f.name == "lr" or f.name.endswith("_lr"))
                     and isinstance(getattr(config, f.name), float))


@runtime_checkable
class BehaviourPolicyAgent(Protocol):
    """An agent whose training acts can come from another policy than the one it learns
    (exploration noise: explore/param_noise.py acts with a perturbed copy of `net`).
    Evaluation acts always use `net`."""

    net: Any  # the policy network (nets.policy.ActorCritic) a behaviour policy is copied from

    def set_behaviour_policy(self, policy: Any) -> None:
        """Training acts use `policy` (None: `net` again). Raises ConfigError where the
        algorithm's loss cannot correct for actions another policy took."""

    def rollout_observations(self) -> Any:
        """The observations (as the policy saw them) of the rollout about to be learned
        from, flattened to one batch axis; None while it is still being collected."""


def innermost(agent: Any) -> Any:
    """The algorithm inside any chain of `AgentWrapper`s (whose counters the guards read and
    write, and whose hooks extensions call)."""
    while isinstance(agent, AgentWrapper):
        agent = agent.agent
    return agent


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

"""Options (Sutton, Precup & Singh 1999): temporally extended actions <I, pi, beta>.

An option can start in its initiation set I, acts with its policy pi, and after each step
stops in the state it reached s' with probability beta(s'). A primitive action a is the
option "available everywhere, take a, stop" (I = all non-terminal states, beta = 1).

Everything is an array over the states of a tabular MDP (numpy only), so option models and
the learners' updates are whole-table operations. Option sets are named (`OPTION_SETS`) so
a config field can pick one; the env supplies the geometry (`hallway_options()` of
envs/fourrooms.py) and this module turns it into `Option`s over the MDP's states, the
"episode over" sink state of `MDP.from_gymnasium` included.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from rlplaybook.core.errors import ConfigError, EnvError, unknown

OPTION_SETS = ("primitives", "hallways", "hallways+primitives")
DIRECTIONS = ("up", "right", "down", "left")


@dataclass(frozen=True)
class Option:
    """One Markov option over S states and A actions.

    initiation: bool [S], the states it may start in (non-empty).
    policy: int [S] (deterministic) or float [S, A] rows of probabilities.
    termination: float [S] in [0, 1], beta(s) = probability of stopping on arriving in s.
    """

    name: str
    initiation: np.ndarray
    policy: np.ndarray
    termination: np.ndarray

    def __post_init__(self) -> None:
        initiation = np.asarray(self.initiation)
        if initiation.ndim != 1 or initiation.dtype != bool:
            raise ConfigError(f"option {self.name!r}: initiation has shape {initiation.shape} and dtype "
                              f"{initiation.dtype}; allowed: a bool mask [S]")
        if not initiation.any():
            raise ConfigError(f"option {self.name!r} has an empty initiation set; allowed: a mask "
                              "[S] with at least one True state where the option may start")
        S = initiation.size
        termination = np.asarray(self.termination, dtype=np.float64)
        if termination.shape != (S,) or not np.all((termination >= 0) & (termination <= 1)):
            raise ConfigError(f"option {self.name!r}: termination must be [S] = ({S},) probabilities in "
                              f"[0, 1], got shape {termination.shape}")
        policy = np.asarray(self.policy)
        if policy.shape == (S,) and np.issubdtype(policy.dtype, np.integer):
            if policy.min() < 0:
                raise ConfigError(f"option {self.name!r}: policy holds a negative action {policy.min()}")
        elif policy.ndim == 2 and policy.shape[0] == S:
            if (policy < 0).any() or np.abs(policy.sum(axis=1) - 1).max() > 1e-6:
                raise ConfigError(f"option {self.name!r}: policy rows must be probabilities summing to 1")
        else:
            raise ConfigError(f"option {self.name!r}: policy has shape {policy.shape}; allowed: [S] = "
                              f"({S},) action ints or [S, A] probabilities")
        for name, value in (("initiation", initiation), ("termination", termination), ("policy", policy)):
            value = value.copy()
            value.flags.writeable = False
            object.__setattr__(self, name, value)

    @property
    def n_states(self) -> int:
        return self.initiation.size

    def policy_matrix(self, n_actions: int) -> np.ndarray:
        """pi(a | s) as [S, A] probabilities."""
        if self.policy.ndim == 2:
            if self.policy.shape[1] != n_actions:
                raise ConfigError(f"option {self.name!r}: policy has {self.policy.shape[1]} actions, "
                                  f"the MDP {n_actions}")
            return self.policy.astype(np.float64)
        if self.policy.max() >= n_actions:
            raise ConfigError(f"option {self.name!r}: policy action {self.policy.max()} is not in "
                              f"0..{n_actions - 1}")
        out = np.zeros((self.n_states, n_actions))
        out[np.arange(self.n_states), self.policy] = 1.0
        return out

    @property
    def deterministic(self) -> bool:
        return self.policy.ndim == 1


def primitive_options(n_states: int, n_actions: int, terminal: Any = None) -> list[Option]:
    """One option per action: available in every non-terminal state, one step long."""
    live = np.ones(n_states, dtype=bool) if terminal is None else ~np.asarray(terminal, dtype=bool)
    return [Option(f"primitive_{DIRECTIONS[a] if n_actions == 4 else a}", live,
                   np.full(n_states, a, dtype=np.int64), np.ones(n_states)) for a in range(n_actions)]


def env_hallway_options(env: Any, n_states: int) -> list[Option]:
    """The env's hallway options (`env.unwrapped.hallway_options()`), padded with "not
    available, stop at once" for any state the MDP adds beyond the env's (the sink)."""
    inner = getattr(env, "unwrapped", env)
    make = getattr(inner, "hallway_options", None)
    if make is None:
        name = getattr(getattr(env, "spec", None), "id", None) or type(inner).__name__
        raise EnvError(f"env {name!r} defines no hallway options; option_set 'hallways' needs an env with "
                       "hallway_options() (rlplaybook/FourRooms-v0); allowed here: 'primitives'")
    options = []
    for spec in make():
        pad = n_states - spec["initiation"].size
        options.append(Option(
            spec["name"],
            np.concatenate([spec["initiation"], np.zeros(pad, dtype=bool)]),
            np.concatenate([spec["policy"], np.zeros(pad, dtype=np.int64)]),
            np.concatenate([spec["termination"], np.ones(pad)]),
        ))
    return options


def option_set(name: str, env: Any, n_states: int, n_actions: int, terminal: Any = None) -> list[Option]:
    """The named set of options for `env`, over `n_states` states (the env's, or the MDP's
    with its sink): 'primitives', 'hallways' or 'hallways+primitives' (hallways first)."""
    if name not in OPTION_SETS:
        raise ConfigError(unknown("option set", name, OPTION_SETS))
    options: list[Option] = []
    if "hallways" in name:
        options += env_hallway_options(env, n_states)
    if "primitives" in name:
        options += primitive_options(n_states, n_actions, terminal)
    return options


def stack(options: list[Option], n_actions: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(available [S, O] bool, policy [O, S, A] probabilities, termination [S, O]) for a list
    of options over the same states; the learners and SMDP planning index these."""
    if not options:
        raise ConfigError("the option list is empty; allowed: at least one Option")
    sizes = {o.n_states for o in options}
    if len(sizes) != 1:
        raise ConfigError(f"options cover different numbers of states {sorted(sizes)}; all need the same S")
    available = np.stack([o.initiation for o in options], axis=1)
    policy = np.stack([o.policy_matrix(n_actions) for o in options])
    termination = np.stack([o.termination for o in options], axis=1)
    return available, policy, termination

"""Tabular TD learners (Sutton & Barto 2018, ch. 6; docs/tabular.md) behind the Agent protocol.

All four share one config and one base class; each algorithm is only its TD target:

    TD(0)            V(S) += alpha [r + gamma V(S') - V(S)]
    Q-learning       Q(S,A) += alpha [r + gamma max_a' Q(S',a') - Q(S,A)]
    SARSA            Q(S,A) += alpha [r + gamma Q(S',A') - Q(S,A)],  A' ~ behaviour(S')
    Expected SARSA   Q(S,A) += alpha [r + gamma sum_a' pi(a'|S') Q(S',a') - Q(S,A)]

`terminated` drops the bootstrap; `truncated` bootstraps from `next_obs`, the true final
observation (see core.agent.Transition).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import numpy as np

from rlplaybook.core.agent import AgentBase, Transition
from rlplaybook.core.config import param, validate
from rlplaybook.core.errors import CheckpointError, ConfigError, EnvError
from rlplaybook.core.returns import td_target
from rlplaybook.core.schedules import anneal
from rlplaybook.tabular import exploration as explore
from rlplaybook.tabular.dp import row_max


def td_update(value, target, alpha: float):
    """The TD step value + alpha (target - value), the form every learner here applies."""
    return value + alpha * (np.asarray(target, dtype=np.float64) - value)


def q_learning_update(q_sa, reward, next_q, alpha: float, gamma: float, terminated=False):
    """One Q-learning update of Q(s, a) given the successor's row Q(s', .) (Watkins 1989;
    Sutton & Barto 2018, eq. 6.8)."""
    next_best = np.max(np.asarray(next_q, dtype=np.float64), axis=-1)
    return td_update(q_sa, td_target(reward, next_best, terminated, gamma), alpha)


@dataclass
class TabularConfig:
    """Fields shared by every tabular learner."""

    alpha: float = param(
        0.1,
        "step size of the TD update: value += alpha * (target - value)",
        min=0.0,
        max=1.0,
        min_exclusive=True,
    )
    gamma: float = param(0.99, "discount factor of the TD target", min=0.0, max=1.0)
    epsilon: float = param(
        0.1, "epsilon-greedy: starting probability of a uniform random action", min=0.0, max=1.0
    )
    epsilon_final: float = param(
        0.01,
        "epsilon-greedy: value epsilon anneals to (ignored by a constant schedule)",
        min=0.0,
        max=1.0,
    )
    epsilon_schedule: Literal["constant", "linear", "exponential"] = param(
        "constant",
        "how epsilon (and the boltzmann temperature) move from start to final value over epsilon_decay_steps",
    )
    epsilon_decay_steps: int = param(
        10_000, "env steps over which epsilon and temperature anneal", min=1, max=10**12
    )
    exploration: Literal["epsilon-greedy", "boltzmann", "ucb"] = param(
        "epsilon-greedy",
        "behaviour policy: epsilon-greedy, boltzmann (softmax of Q / temperature) or ucb "
        "(argmax Q + ucb_c sqrt(ln N(s) / n(s, a)), untried actions first)",
    )
    temperature: float = param(
        1.0,
        "boltzmann: starting temperature tau (lower = greedier)",
        min=0.0,
        max=1e6,
        min_exclusive=True,
    )
    temperature_final: float = param(
        0.1,
        "boltzmann: temperature tau anneals to (ignored by a constant schedule)",
        min=0.0,
        max=1e6,
        min_exclusive=True,
    )
    ucb_c: float = param(1.0, "ucb: exploration coefficient c of the confidence bonus", min=0.0, max=1e6)
    q_init: float = param(
        0.0,
        "initial value of every table entry; near the best achievable return makes "
        "the learner explore optimistically",
        min=-1e9,
        max=1e9,
    )
    count_bonus: float = param(
        0.0,
        "beta of the intrinsic reward beta / sqrt(N(s')) added to the reward used in "
        "the update (N counts visits of the next state); 0 = off",
        min=0.0,
        max=1e6,
    )


@dataclass
class TD0Config(TabularConfig):
    """TD(0) evaluates a fixed policy; the exploration fields above are unused by it."""

    policy: Literal["random"] = param("random", "policy to evaluate: 'random' = uniform over actions")


def int_batch(x: Any) -> np.ndarray:
    return np.asarray(x).astype(np.int64, copy=False).reshape(-1)


def flat_step(transition: Transition) -> tuple[np.ndarray, ...]:
    """A vector step as flat arrays for table lookups: (states, actions, next_states, reward,
    terminated, done), states and actions as ints, done = terminated | truncated."""
    terminated = np.asarray(transition.terminated, dtype=bool).reshape(-1)
    return (int_batch(transition.obs), int_batch(transition.action), int_batch(transition.next_obs),
            np.asarray(transition.reward, dtype=np.float64).reshape(-1), terminated,
            terminated | np.asarray(transition.truncated, dtype=bool).reshape(-1))


class TabularLearner(AgentBase):
    """Shared plumbing: spaces, counts, exploration, the TD step and checkpoints."""

    name: ClassVar[str] = "tabular"
    Config: ClassVar[type] = TabularConfig
    trainer_defaults: ClassVar[dict[str, Any]] = {"n_envs": 1, "total_steps": 50_000}
    per_episode_logging: ClassVar[bool] = True
    table_name: ClassVar[str] = "Q"  # which table the TD step writes and checkpoints hold

    def __init__(
        self, config: Any, obs_space: Any, action_space: Any, n_envs: int, seed: int, total_steps: int = 0
    ):
        self.check_spaces(obs_space, action_space)
        self.config = validate(config)
        if config.epsilon_schedule == "exponential" and min(config.epsilon, config.epsilon_final) <= 0:
            raise ConfigError(
                f"epsilon_schedule 'exponential' needs epsilon > 0 and epsilon_final > 0, got "
                f"{config.epsilon} and {config.epsilon_final}; use 'linear' to reach 0"
            )
        self.n_states, self.n_actions, self.n_envs = int(obs_space.n), int(action_space.n), n_envs
        if self.table_name == "Q":
            self.Q = np.full((self.n_states, self.n_actions), float(config.q_init))
        self.action_counts = np.zeros((self.n_states, self.n_actions), dtype=np.int64)  # n(s, a)
        self.state_visits = np.zeros(self.n_states, dtype=np.int64)  # N(s') for the bonus
        self.steps = 0
        self.total_steps = total_steps  # the run's budget (epsilon_decay_steps sets the schedule)
        self.rng = np.random.default_rng(seed)
        self.last_td_error = 0.0

    @classmethod
    def check_spaces(cls, obs_space: Any, action_space: Any) -> None:
        from gymnasium.spaces import Discrete

        for role, space in (("observation", obs_space), ("action", action_space)):
            if not isinstance(space, Discrete):
                raise EnvError(
                    f"{cls.name} cannot use {role} space {space}: tabular learners need "
                    "Discrete observation and Discrete action spaces (Discrete/Discrete)"
                )
            if int(space.start) != 0:
                raise EnvError(
                    f"{cls.name} cannot use {role} space {space}: tabular learners index tables "
                    "from 0, so the Discrete space must have start=0"
                )

    # -- exploration ----------------------------------------------------------------------

    def _scheduled(self, start: float, end: float) -> float:
        progress = self.steps / self.config.epsilon_decay_steps
        return anneal(self.config.epsilon_schedule, start, end, progress)

    @property
    def epsilon(self) -> float:
        return self._scheduled(self.config.epsilon, self.config.epsilon_final)

    @property
    def temperature(self) -> float:
        return self._scheduled(self.config.temperature, self.config.temperature_final)

    def behaviour_actions(self, states: np.ndarray) -> np.ndarray:
        q = self.Q[states]
        kind = self.config.exploration
        if kind == "epsilon-greedy":
            return explore.epsilon_greedy(q, self.epsilon, self.rng)
        if kind == "boltzmann":
            return explore.boltzmann(q, self.temperature, self.rng)
        counts = self.action_counts[states]
        return explore.ucb(q, counts, counts.sum(axis=1), self.config.ucb_c, self.rng)

    def behaviour_probs(self, states: np.ndarray) -> np.ndarray:
        """pi(. | s) of the behaviour policy for each state, [B, A]."""
        q = self.Q[states]
        kind = self.config.exploration
        if kind == "epsilon-greedy":
            return explore.epsilon_greedy_probs(q, self.epsilon)
        if kind == "boltzmann":
            return explore.boltzmann_probs(q, self.temperature)
        counts = self.action_counts[states]
        return explore.ucb_probs(q, counts, counts.sum(axis=1), self.config.ucb_c)

    def act(self, obs: Any, deterministic: bool = False) -> np.ndarray:
        states = int_batch(obs)
        if deterministic:
            return np.argmax(self.Q[states], axis=1)
        return self.behaviour_actions(states)

    # -- learning -------------------------------------------------------------------------

    def next_value(self, next_states: np.ndarray, done: np.ndarray) -> np.ndarray:
        """The bootstrap value of S' in the TD target; each algorithm defines its own."""
        raise NotImplementedError

    def _td_step(self, states, actions, target) -> np.ndarray:
        error = target - self.Q[states, actions]
        # add.at, not +=: two envs in the same (s, a) must both count
        np.add.at(self.Q, (states, actions), self.config.alpha * error)
        return error

    def observe(self, transition: Transition) -> None:
        states, actions, next_states, reward, terminated, done = flat_step(transition)
        self.steps += states.size
        np.add.at(self.action_counts, (states, actions), 1)
        np.add.at(self.state_visits, next_states, 1)
        if self.config.count_bonus > 0:
            reward = reward + explore.count_bonus(self.state_visits[next_states], self.config.count_bonus)
        target = td_target(reward, self.next_value(next_states, done), terminated, self.config.gamma)
        self.last_td_error = float(np.abs(self._td_step(states, actions, target)).mean())

    def update(self) -> dict[str, float] | None:
        """TD learners learn in `observe`; this only reports the latest diagnostics."""
        metrics = {"td/error": self.last_td_error}
        if self.config.exploration == "epsilon-greedy":
            metrics["explore/epsilon"] = self.epsilon
        elif self.config.exploration == "boltzmann":
            metrics["explore/temperature"] = self.temperature
        return metrics

    # -- checkpoints ----------------------------------------------------------------------

    def _arrays(self) -> dict[str, np.ndarray]:
        return {
            self.table_name: getattr(self, self.table_name),
            "action_counts": self.action_counts,
            "state_visits": self.state_visits,
        }

    def state_dict(self) -> dict[str, Any]:
        state: dict[str, Any] = {k: v.copy() for k, v in self._arrays().items()}
        state["steps"] = int(self.steps)
        state["rng"] = self.rng.bit_generator.state
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        missing = [k for k in (*self._arrays(), "steps", "rng") if k not in state]
        if missing:
            raise CheckpointError(f"{self.name} checkpoint is missing {', '.join(missing)}")
        for key, current in self._arrays().items():
            value = np.asarray(state[key])  # accepts numpy arrays and (CPU) torch tensors
            if value.shape != current.shape:
                raise CheckpointError(
                    f"{self.name} checkpoint {key!r} has shape {value.shape}, expected "
                    f"{current.shape} for this env's spaces"
                )
            current[...] = value.astype(current.dtype)
        self.steps = int(np.asarray(state["steps"]))
        self.rng.bit_generator.state = state["rng"]

    @property
    def V(self) -> np.ndarray:
        """Greedy state values max_a Q(s, a)."""
        return row_max(self.Q)


class QLearning(TabularLearner):
    """Off-policy control: bootstrap from the greedy action at S'."""

    name = "q-learning"

    def next_value(self, next_states, done):
        return row_max(self.Q[next_states])


class ExpectedSarsa(TabularLearner):
    """Bootstrap from the behaviour policy's expectation at S' (lower variance than SARSA)."""

    name = "expected-sarsa"

    def next_value(self, next_states, done):
        return np.einsum("ba,ba->b", self.behaviour_probs(next_states), self.Q[next_states])


class Sarsa(TabularLearner):
    """On-policy control: A' is drawn now from the behaviour policy, used in the target and
    cached, so the next `act` in that env takes exactly the A' that was learned from."""

    name = "sarsa"

    def __init__(
        self, config: Any, obs_space: Any, action_space: Any, n_envs: int, seed: int, total_steps: int = 0
    ):
        super().__init__(config, obs_space, action_space, n_envs, seed, total_steps)
        self.pending_obs = np.full(n_envs, -1, dtype=np.int64)  # -1 = no cached A'
        self.pending_action = np.zeros(n_envs, dtype=np.int64)

    def next_value(self, next_states, done):
        next_actions = self.behaviour_actions(next_states)  # chosen before Q(S, A) changes
        # after an episode end the next act sees the reset obs, so nothing is cached there
        self.pending_obs = np.where(done, -1, next_states)
        self.pending_action = next_actions
        return self.Q[next_states, next_actions]

    def act(self, obs: Any, deterministic: bool = False) -> np.ndarray:
        states = int_batch(obs)
        if deterministic:
            return np.argmax(self.Q[states], axis=1)
        if states.size != self.n_envs:  # an ad-hoc query, not the Trainer's batch
            return self.behaviour_actions(states)
        cached = self.pending_obs == states
        actions = np.where(cached, self.pending_action, 0)
        if not cached.all():
            actions[~cached] = self.behaviour_actions(states[~cached])
        self.pending_obs = np.full(self.n_envs, -1, dtype=np.int64)  # each A' is used once
        return actions

    def _arrays(self) -> dict[str, np.ndarray]:
        return {**super()._arrays(), "pending_obs": self.pending_obs, "pending_action": self.pending_action}


class TD0(TabularLearner):
    """TD(0) prediction of V^pi for the fixed behaviour policy (`policy: random`)."""

    name = "td0"
    Config = TD0Config
    table_name = "V"

    def __init__(
        self, config: Any, obs_space: Any, action_space: Any, n_envs: int, seed: int, total_steps: int = 0
    ):
        super().__init__(config, obs_space, action_space, n_envs, seed, total_steps)
        self._V = np.full(self.n_states, float(config.q_init))

    @property
    def V(self) -> np.ndarray:
        return self._V

    def behaviour_probs(self, states: np.ndarray) -> np.ndarray:
        return np.full((states.size, self.n_actions), 1.0 / self.n_actions)

    def act(self, obs: Any, deterministic: bool = False) -> np.ndarray:
        # the evaluated policy is the only policy: deterministic changes nothing
        return self.rng.integers(0, self.n_actions, size=int_batch(obs).size)

    def next_value(self, next_states, done):
        return self._V[next_states]

    def _td_step(self, states, actions, target) -> np.ndarray:
        error = target - self._V[states]
        np.add.at(self._V, states, self.config.alpha * error)
        return error

    def update(self) -> dict[str, float] | None:
        return {"td/error": self.last_td_error}


LEARNERS: dict[str, type[TabularLearner]] = {cls.name: cls for cls in (TD0, QLearning, Sarsa, ExpectedSarsa)}

"""Learning values of options from experience (Sutton, Precup & Singh 1999, sections 3 and 6).

Both learners behave the same way: in each env an option is picked epsilon-greedily among
those whose initiation set holds the current state (ties broken at random), its policy acts
until its termination condition fires (or the episode ends), then the next is picked. They
differ only in what they learn from that stream:

    SMDP Q-learning     when option o, started in s, ends k steps later in s' with
                        discounted reward G = sum_i gamma^i r_i:
                        Q(s, o) += alpha [G + gamma^k max_{o'} Q(s', o') - Q(s, o)]
    intra-option        after every step (s, a, r, s'), for every option o whose policy
    Q-learning          takes a in s (whether it is running or not):
                        Q(s, o) += alpha [r + gamma U(s', o) - Q(s, o)],
                        U(s', o) = (1 - beta_o(s')) Q(s', o) + beta_o(s') max_{o'} Q(s', o')

With the primitive options alone intra-option Q-learning is exactly one-step Q-learning.
`terminated` drops the bootstrap, `truncated` keeps it (core.agent.Transition). Greedy
acting (`act(deterministic=True)`, used by evaluation) re-picks the best option at every
step and takes its action ("interruption", section 5 of the paper): a Markov policy over
primitive actions, so it needs no per-env memory and an MDP can evaluate it exactly.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from rlplaybook.core.agent import AgentBase, Transition
from rlplaybook.core.config import param, validate
from rlplaybook.core.errors import CheckpointError, ConfigError, EnvError, unknown
from rlplaybook.hierarchy.options import OPTION_SETS, Option, option_set, stack
from rlplaybook.tabular.learners import flat_step, int_batch


@dataclass
class OptionQConfig:
    """Defaults: the Four Rooms learning settings of Sutton, Precup & Singh 1999 (alpha 1/8,
    epsilon 0.1, gamma 0.9), with hallway options beside the primitive actions."""

    alpha: float = param(0.125, "step size of the TD update: Q += alpha * (target - Q)",
                         min=0.0, max=1.0, min_exclusive=True)
    gamma: float = param(0.9, "discount factor", min=0.0, max=1.0)
    epsilon: float = param(0.1, "probability of picking a uniform random available option", min=0.0, max=1.0)
    q_init: float = param(0.0, "initial value of every Q(s, o)", min=-1e9, max=1e9)
    option_set: str = param("hallways+primitives",
                            "which options: " + ", ".join(OPTION_SETS) + " (hallways: the env's "
                            "hallway_options(), rlplaybook/FourRooms-v0)")


def _key(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name)


class OptionLearner(AgentBase):
    """Shared plumbing: the options, option choice and execution, metrics, checkpoints."""

    name: ClassVar[str] = "options"
    Config: ClassVar[type] = OptionQConfig
    trainer_defaults: ClassVar[dict[str, Any]] = {"n_envs": 1, "total_steps": 100_000}
    per_episode_logging: ClassVar[bool] = True

    def __init__(self, config: Any, obs_space: Any, action_space: Any, n_envs: int, seed: int,
                 total_steps: int = 0):
        self.check_spaces(obs_space, action_space)
        self.config = validate(config)
        if config.option_set not in OPTION_SETS:
            raise ConfigError(unknown("option_set", config.option_set, OPTION_SETS))
        self.n_states, self.n_actions, self.n_envs = int(obs_space.n), int(action_space.n), n_envs
        self.rng = np.random.default_rng(seed)
        self.steps = 0
        # the primitives need nothing from the env; any other set is built by bind_env (a run
        # calls it before training), so until then the agent has the primitive options only
        self.set_options(option_set("primitives", None, self.n_states, self.n_actions))
        self.bound = config.option_set == "primitives"

    @classmethod
    def check_spaces(cls, obs_space: Any, action_space: Any) -> None:
        from gymnasium.spaces import Discrete

        for role, space in (("observation", obs_space), ("action", action_space)):
            if not isinstance(space, Discrete) or int(space.start) != 0:
                raise EnvError(f"{cls.name} cannot use {role} space {space}: option learners are tabular "
                               "and need Discrete(n) observation and action spaces starting at 0")

    def bind_env(self, env: Any) -> None:
        """Build the configured option set from the env (its hallway geometry)."""
        self.set_options(option_set(self.config.option_set, env, self.n_states, self.n_actions))
        self.bound = True

    def set_options(self, options: list[Option]) -> None:
        """Use these options (any list of `Option`s over the env's states); resets Q."""
        self.available, self.policy, self.termination = stack(options, self.n_actions)
        if self.available.shape[0] != self.n_states:
            raise ConfigError(f"options cover {self.available.shape[0]} states; the env has {self.n_states}")
        self.options = list(options)
        O = len(options)
        self.greedy_action = np.argmax(self.policy, axis=2)  # [O, S]
        self.all_deterministic = all(o.deterministic for o in options)
        self.unavailable = np.where(self.available, 0.0, -np.inf)  # added to Q rows before a max
        self.Q = np.full((self.n_states, O), float(self.config.q_init))
        self.current = np.full(self.n_envs, -1, dtype=np.int64)  # -1: pick an option next act
        self.started_in = np.zeros(self.n_envs, dtype=np.int64)
        self.discounted = np.zeros(self.n_envs)  # SMDP: reward so far, discounted to the start
        self.duration = np.zeros(self.n_envs, dtype=np.int64)
        self.usage = np.zeros(O, dtype=np.int64)  # steps each option acted, since the last report
        self.ended_durations: list[int] = []
        self.ended_by_termination = 0
        self.report_steps = 0
        self.report: dict[str, float] = {}
        self.last_td_error = 0.0

    # -- acting ---------------------------------------------------------------------------

    def _best(self, states: np.ndarray, random_ties: bool) -> np.ndarray:
        Q = self.Q[states] + self.unavailable[states]
        if random_ties:  # else the first option always wins among equal (initial) values
            Q = np.where(Q == Q.max(axis=1, keepdims=True), self.rng.random(Q.shape), -np.inf)
        return np.argmax(Q, axis=1)

    def _choose(self, states: np.ndarray) -> np.ndarray:
        chosen = self._best(states, random_ties=True)
        explore = self.rng.random(states.size) < self.config.epsilon
        if explore.any():
            avail = self.available[states[explore]]
            scores = np.where(avail, self.rng.random(avail.shape), -1.0)
            chosen[explore] = np.argmax(scores, axis=1)
        return chosen

    def act(self, obs: Any, deterministic: bool = False) -> np.ndarray:
        states = int_batch(obs)
        if deterministic or states.size != self.n_envs:  # evaluation / ad-hoc query: interruption
            return self.greedy_action[self._best(states, random_ties=False), states]
        fresh = self.current < 0
        if fresh.any():
            self.current[fresh] = self._choose(states[fresh])
            self.started_in[fresh] = states[fresh]
            self.discounted[fresh] = 0.0
            self.duration[fresh] = 0
        options = self.current
        if self.all_deterministic:
            return self.greedy_action[options, states]
        cumulative = self.policy[options, states].cumsum(axis=1)
        return (self.rng.random((states.size, 1)) > cumulative).sum(axis=1).clip(max=self.n_actions - 1)

    # -- learning -------------------------------------------------------------------------

    def _max_q(self, states: np.ndarray) -> np.ndarray:
        best = (self.Q[states] + self.unavailable[states]).max(axis=1)
        if not np.isfinite(best).all():  # no option available there: nothing follows
            best = np.where(np.isfinite(best), best, 0.0)
        return best

    def learn(self, states, actions, reward, next_states, terminated, ending) -> np.ndarray:
        """The algorithm's update; `ending` marks envs whose running option stops now."""
        raise NotImplementedError

    def observe(self, transition: Transition) -> None:
        states, actions, next_states, reward, terminated, done = flat_step(transition)
        self.steps += states.size
        running = self.current >= 0
        if not running.all():  # observe without act (a test's hand-made transition)
            self.current[~running] = self._best(states[~running], random_ties=False)
            self.started_in[~running] = states[~running]
        options = self.current
        self.discounted += self.config.gamma ** self.duration * reward
        self.duration += 1
        if states.size == 1:
            self.usage[options[0]] += 1
        else:
            np.add.at(self.usage, options, 1)
        stops = self.rng.random(states.size) < self.termination[next_states, options]
        ending = stops | done
        error = self.learn(states, actions, reward, next_states, terminated, ending)
        if error.size:
            self.last_td_error = float(np.abs(error).mean())
        if ending.any():
            self.ended_durations.extend(self.duration[ending].tolist())
            self.ended_by_termination += int((stops & ~done).sum())
            self.current[ending] = -1
        self.report_steps += states.size
        if done.any():
            self._make_report()

    def _make_report(self) -> None:
        steps = max(self.report_steps, 1)
        self.report = {
            "td/error": self.last_td_error,
            "explore/epsilon": float(self.config.epsilon),
            "options/duration_mean": float(np.mean(self.ended_durations)) if self.ended_durations else 0.0,
            "options/termination_rate": self.ended_by_termination / steps,
            **{f"options/usage/{_key(o.name)}": float(n) / steps for o, n in zip(self.options, self.usage)},
        }
        self.usage[:] = 0
        self.ended_durations, self.ended_by_termination, self.report_steps = [], 0, 0

    def update(self) -> dict[str, float] | None:
        """Learning happens in `observe`; this reports the option statistics of the episodes
        finished since the previous report (the Trainer logs them with the episode line)."""
        return {"td/error": self.last_td_error, **self.report}

    # -- checkpoints ----------------------------------------------------------------------

    def _arrays(self) -> dict[str, np.ndarray]:
        return {"Q": self.Q, "current": self.current, "started_in": self.started_in,
                "discounted": self.discounted, "duration": self.duration, "usage": self.usage}

    def state_dict(self) -> dict[str, Any]:
        state: dict[str, Any] = {k: v.copy() for k, v in self._arrays().items()}
        state.update(steps=int(self.steps), rng=self.rng.bit_generator.state,
                     ended_durations=list(self.ended_durations),
                     ended_by_termination=int(self.ended_by_termination), report_steps=int(self.report_steps),
                     report=dict(self.report))
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        missing = [k for k in (*self._arrays(), "steps", "rng") if k not in state]
        if missing:
            raise CheckpointError(f"{self.name} checkpoint is missing {', '.join(missing)}")
        for key, current in self._arrays().items():
            value = np.asarray(state[key])
            if value.shape != current.shape:
                raise CheckpointError(f"{self.name} checkpoint {key!r} has shape {value.shape}, expected "
                                      f"{current.shape} (a different env or option_set?)")
            current[...] = value.astype(current.dtype)
        self.steps = int(np.asarray(state["steps"]))
        self.rng.bit_generator.state = state["rng"]
        self.ended_durations = [int(v) for v in state.get("ended_durations", [])]
        self.ended_by_termination = int(np.asarray(state.get("ended_by_termination", 0)))
        self.report_steps = int(np.asarray(state.get("report_steps", 0)))
        self.report = {k: float(v) for k, v in state.get("report", {}).items()}


class SMDPQLearning(OptionLearner):
    """Q-learning over options treated as indivisible SMDP actions (Bradtke & Duff 1995;
    Sutton, Precup & Singh 1999, section 4)."""

    name = "smdp-q-learning"

    def learn(self, states, actions, reward, next_states, terminated, ending):
        rows = np.flatnonzero(ending)
        if not rows.size:
            return np.zeros(0)
        s0, o = self.started_in[rows], self.current[rows]
        bootstrap = np.where(terminated[rows], 0.0, self._max_q(next_states[rows]))
        target = self.discounted[rows] + self.config.gamma ** self.duration[rows] * bootstrap
        error = target - self.Q[s0, o]
        np.add.at(self.Q, (s0, o), self.config.alpha * error)
        return error


class IntraOptionQLearning(OptionLearner):
    """One-step intra-option Q-learning (Sutton, Precup & Singh 1999, section 6): every step
    updates every option consistent with it, executed or not."""

    name = "intra-option-q-learning"

    def set_options(self, options: list[Option]) -> None:
        stochastic = [o.name for o in options if not o.deterministic]
        if stochastic:
            raise ConfigError(f"{self.name} needs deterministic option policies (section 6 of Sutton, "
                              f"Precup & Singh 1999); option {stochastic[0]!r} is stochastic; allowed: "
                              "policies given as [S] action ints, or use smdp-q-learning")
        super().set_options(options)
        # o can be running in s where it may start or where it would not have stopped
        active = self.available | (self.termination < 1.0)  # [S, O]
        # consistent[s, a, o]: o's policy takes a in s there
        self.consistent = (self.greedy_action.T[:, None, :] == np.arange(self.n_actions)[None, :, None]) \
            & active[:, None, :]

    def learn(self, states, actions, reward, next_states, terminated, ending):
        mask = self.consistent[states, actions]  # [B, O]
        beta = self.termination[next_states]  # [B, O]
        U = (1.0 - beta) * self.Q[next_states] + beta * self._max_q(next_states)[:, None]
        target = reward[:, None] + self.config.gamma * np.where(terminated[:, None], 0.0, U)
        rows, cols = np.nonzero(mask)
        error = target[rows, cols] - self.Q[states[rows], cols]
        np.add.at(self.Q, (states[rows], cols), self.config.alpha * error)
        return error

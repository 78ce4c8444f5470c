"""Exact judging of tabular option learners against the MDP, for tests, benchmarks and docs.

A learner is trained by episodes on one env (`run_episodes` drives `act` / `observe` the
way the Trainer does, without its logging, so a few hundred episodes take a second), and
after each episode its greedy policy is evaluated exactly: `policy_evaluation` on the
MDP, no sampling noise. The quantity judged is the optimality gap of the expected return
from the start distribution, (J* - J) / J* with J = mean over start states of V(s).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from rlplaybook.core.agent import Transition
from rlplaybook.hierarchy.options import Option
from rlplaybook.hierarchy.smdp import greedy_options, interruption_policy, option_models, option_policy_values
from rlplaybook.tabular.dp import policy_evaluation, value_iteration
from rlplaybook.tabular.mdp import MDP


def run_episodes(agent: Any, env: Any, episodes: int, seed: int,
                 after_episode: Callable[[int, int], bool | None] | None = None,
                 max_steps: int = 10_000) -> list[int]:
    """Train `agent` (built for n_envs=1) for `episodes` episodes on `env` (an unwrapped
    env, reset with `seed` once); `after_episode(episode, length)` returning True stops
    early. Returns the episode lengths; an episode is cut (truncated) at `max_steps`."""
    lengths = []
    obs, _ = env.reset(seed=seed)
    for episode in range(episodes):
        for t in range(1, max_steps + 1):
            state = np.array([obs])
            action = agent.act(state)
            obs, reward, terminated, truncated, _ = env.step(int(action[0]))
            truncated = truncated or t == max_steps
            agent.observe(Transition(state, action, np.array([reward]), np.array([obs]),
                                     np.array([terminated]), np.array([truncated])))
            if terminated or truncated:
                break
        lengths.append(t)
        obs, _ = env.reset()
        if after_episode is not None and after_episode(episode, t):
            break
    return lengths


def start_distribution(env: Any, n_states: int) -> np.ndarray:
    """Where episodes start, over the MDP's states (uniform over all free cells but the
    goal when the env has no fixed start)."""
    inner = getattr(env, "unwrapped", env)
    dist = np.zeros(n_states)
    if getattr(inner, "start", None) is not None:
        dist[inner.state_of(inner.start)] = 1.0
    else:
        dist[: inner.n_states] = 1.0
        dist[inner.goal_state] = 0.0
    return dist / dist.sum()


class GapJudge:
    """Optimality gap of a policy over the env's states, evaluated exactly on `mdp`."""

    def __init__(self, mdp: MDP, start: np.ndarray):
        self.mdp, self.start = mdp, start
        self.V_star = value_iteration(mdp, tol=1e-12).V
        self.J_star = float(self.start @ self.V_star)
        self._models: tuple[Any, Any] | None = None

    def gap(self, pi: np.ndarray) -> float:
        """(J* - J_pi) / |J*| for a policy [S_env, A] (the sink row is added here)."""
        S = self.mdp.n_states
        full = np.full((S, self.mdp.n_actions), 1.0 / self.mdp.n_actions)
        full[: pi.shape[0]] = pi
        J = float(self.start @ policy_evaluation(self.mdp, full).V)
        return (self.J_star - J) / abs(self.J_star)

    def option_learner_gap(self, agent: Any, interrupt: bool = True) -> float:
        """The gap of an option learner's greedy policy: with interruption (a Markov policy
        over actions, what `act(deterministic=True)` does), or each greedy option run to
        termination (the SMDP policy, evaluated on the exact option models)."""
        if interrupt:
            return self.gap(interruption_policy(agent.Q, agent.options, agent.n_actions))
        S = self.mdp.n_states
        if self._models is None or self._models[0] is not agent.options:
            padded = [_pad(o, S) for o in agent.options]
            self._models = (agent.options, option_models(self.mdp, padded))
        models = self._models[1]
        Q = np.full((S, len(agent.options)), -np.inf)
        Q[: agent.Q.shape[0]] = agent.Q
        mu = greedy_options(Q, models.available)
        J = float(self.start @ option_policy_values(models, mu))
        return (self.J_star - J) / abs(self.J_star)


def _pad(option: Option, n_states: int) -> Option:
    """The option over the MDP's states: the states it adds (its sink) cannot start it."""
    pad = n_states - option.n_states
    policy = option.policy if option.deterministic else np.vstack(
        [option.policy, np.full((pad, option.policy.shape[1]), 1.0 / option.policy.shape[1])])
    if option.deterministic:
        policy = np.concatenate([option.policy, np.zeros(pad, dtype=np.int64)])
    return Option(option.name, np.concatenate([option.initiation, np.zeros(pad, dtype=bool)]), policy,
                  np.concatenate([option.termination, np.ones(pad)]))


def episodes_to_gap(agent: Any, env: Any, judge: GapJudge, gap: float, episodes: int, seed: int,
                    policy_of: Callable[[Any], np.ndarray] | None = None,
                    interrupt: bool = True) -> tuple[int | None, list[float]]:
    """Episodes of training until the greedy policy's gap is <= `gap` (None if never within
    `episodes`), and the gap after every episode."""
    gaps: list[float] = []

    def check(episode: int, _length: int) -> bool:
        value = judge.gap(policy_of(agent)) if policy_of else judge.option_learner_gap(agent, interrupt)
        gaps.append(value)
        return value <= gap

    run_episodes(agent, env, episodes, seed, check)
    reached = len(gaps) if gaps and gaps[-1] <= gap else None
    return reached, gaps

"""Envs that take a difficulty d in [0, 1], read at every reset (d = 1: the env's own task).

Modes:
- env    the env's own `set_difficulty(d)` (our Pendulum: initial angle within d * pi of
         upright; our CartPole: initial state spread and pole length grow with d);
- start  start-near-the-goal reset curriculum for grid envs that expose their model `P`:
         a start cell uniformly among those within max(1, round(d * D)) moves of a goal,
         D = the distance of the env's own start, widening as d grows;
- goal   goal-conditioned curriculum for bit-vector goal envs (BitFlip): the desired goal
         differs from the start in a uniform 1..max(1, ceil(d * n)) bits; with HER the
         relabelled failures then cover the rest.
The difficulty an episode ran at rides in its infos (`difficulty`), with `is_success`
(the env's own when it has one, else "terminated with a positive reward"), so a scheduler
in the main process attributes every finished episode correctly even though vector envs
reset before it can react.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import gymnasium as gym
import numpy as np

from rlplaybook.core.errors import EnvError

MODES = ("env", "start", "goal")


def detect_mode(env: gym.Env, env_id: str = "") -> str:
    inner = env.unwrapped
    if hasattr(inner, "set_difficulty"):
        return "env"
    if hasattr(inner, "P") and hasattr(inner, "goals") and hasattr(inner, "s"):
        return "start"
    if hasattr(inner, "goal") and hasattr(inner, "state") and hasattr(inner, "n_bits"):
        return "goal"
    raise EnvError(
        f"env {env_id or type(inner).__name__!r} takes no difficulty: curriculum needs an env with "
        "set_difficulty(d) (rlplaybook/CartPoleParam-v0, rlplaybook/PendulumParam-v0), a grid env "
        "with a model P and goals (rlplaybook/GridWorld-v0: start mode) or a bit-vector goal env "
        "(rlplaybook/BitFlip-v0: goal mode)")


def goal_distances(inner: Any) -> np.ndarray:
    """Fewest moves from each state to a positive-reward goal (inf: unreachable), by BFS
    backwards over the transition table (done once, when the env is built)."""
    n = inner.observation_space.n
    goals = [r * inner.cols + c for (r, c), reward in inner.goals.items() if reward > 0]
    into: list[set[int]] = [set() for _ in range(n)]
    for s in range(n):
        for outcomes in inner.P[s].values():
            for prob, nxt, _reward, _term in outcomes:
                if prob > 0 and nxt != s:
                    into[nxt].add(s)
    dist = np.full(n, np.inf)
    dist[goals] = 0
    queue = deque(goals)
    while queue:
        s = queue.popleft()
        for prev in into[s]:
            if dist[prev] == np.inf and prev not in goals:
                dist[prev] = dist[s] + 1
                queue.append(prev)
    return dist


class DifficultyWrapper(gym.Wrapper):
    def __init__(self, env: gym.Env, difficulty: float, mode: str = "auto", env_id: str = "") -> None:
        super().__init__(env)
        self.mode = detect_mode(env, env_id) if mode == "auto" else mode
        if self.mode not in MODES:
            raise EnvError(f"curriculum mode {mode!r} is not one of auto, {', '.join(MODES)}")
        if mode != "auto" and detect_mode(env, env_id) != self.mode:
            raise EnvError(f"curriculum_mode={mode!r} does not suit env {env_id!r} "
                           f"(it supports {detect_mode(env, env_id)!r})")
        self.curriculum_difficulty = float(difficulty)  # set by the scheduler (envs.set_attr)
        self.episode_difficulty = self.curriculum_difficulty
        if self.mode == "start":
            inner = env.unwrapped
            self._dist = goal_distances(inner)
            self._start = inner.start[0] * inner.cols + inner.start[1]

    def reset(self, **kwargs):
        d = self.episode_difficulty = float(np.clip(self.curriculum_difficulty, 0.0, 1.0))
        inner = self.env.unwrapped
        if self.mode == "env":
            inner.set_difficulty(d)
        obs, info = self.env.reset(**kwargs)
        if self.mode == "start" and d < 1.0:
            radius = max(1, round(d * self._dist[self._start]))
            cells = np.flatnonzero((self._dist >= 1) & (self._dist <= radius))
            inner.s = int(cells[inner.np_random.integers(len(cells))])
            obs = inner.s
        elif self.mode == "goal" and d < 1.0:
            k = max(1, math.ceil(d * inner.n_bits))
            m = int(inner.np_random.integers(1, k + 1))
            flip = inner.np_random.choice(inner.n_bits, size=m, replace=False)
            inner.goal = inner.state.copy()
            inner.goal[flip] ^= 1
            obs = {**obs, "desired_goal": inner.goal.copy()}
        return obs, {**info, "difficulty": d}

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        info = {**info, "difficulty": self.episode_difficulty}
        if "is_success" not in info:
            info["is_success"] = bool(terminated and reward > 0)
        return obs, reward, terminated, truncated, info

"""A configurable gridworld that exposes its model `P` in gymnasium's toy-text format.

States are cells numbered `row * cols + col`; actions 0 up, 1 right, 2 down, 3 left (as
CliffWalking). `step()` samples from the same table `P[s][a] = [(prob, s', r, terminated)]`
that `rlplaybook.tabular.MDP.from_gymnasium` reads, so the env and its model cannot drift.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from rlplaybook.core.errors import ConfigError

MOVES = ((-1, 0), (0, 1), (1, 0), (0, -1))  # up, right, down, left
ARROWS = "^>v<"


def _cell(value: Any, what: str, rows: int, cols: int) -> tuple[int, int]:
    try:
        r, c = (int(v) for v in value)
    except (TypeError, ValueError):
        raise ConfigError(f"{what} = {value!r} is not a (row, col) pair") from None
    if not (0 <= r < rows and 0 <= c < cols):
        raise ConfigError(f"{what} = {(r, c)} is outside the {rows}x{cols} grid")
    return r, c


def _goal_cells(goals: Any, rows: int, cols: int) -> dict[tuple[int, int], float]:
    """Accept {(row, col): reward} or a YAML-friendly list of [row, col, reward]."""
    items = goals.items() if isinstance(goals, Mapping) else ((g[:2], g[2]) for g in goals)
    out = {}
    for cell, reward in items:
        out[_cell(cell, "goal cell", rows, cols)] = float(reward)
    if not out:
        raise ConfigError("goals is empty; give at least one terminal cell with its reward")
    return out


class GridWorldEnv(gym.Env):
    """Grid navigation with optional slip and walls.

    Args:
        size: (rows, cols).
        start: start cell (row, col).
        goals: terminal cells and the reward for entering each, {(r, c): reward} or
            [[r, c, reward], ...]. Default: bottom-right corner with reward 1.
        step_reward: reward of every move, the one entering a goal included (so with
            step_reward=-1 and goal reward 0, V(s) is minus the path length).
        slip: with this probability the move goes in a uniformly random direction
            (which may be the intended one), so P(intended) = 1 - slip + slip / 4.
        walls: cells that cannot be entered; bumping a wall or the edge stays put.
        render_mode: None or "ansi".
    """

    metadata = {"render_modes": ["ansi"], "render_fps": 4}

    def __init__(
        self,
        size: Any = (4, 4),
        start: Any = (0, 0),
        goals: Any = None,
        step_reward: float = 0.0,
        slip: float = 0.0,
        walls: Any = (),
        render_mode: str | None = None,
    ):
        try:
            rows, cols = (int(v) for v in size)
        except (TypeError, ValueError):
            raise ConfigError(f"size = {size!r} is not a (rows, cols) pair") from None
        if rows < 1 or cols < 1 or rows * cols < 2:
            raise ConfigError(f"size = {(rows, cols)}; need at least 2 cells")
        if not 0.0 <= float(slip) <= 1.0:
            raise ConfigError(f"slip = {slip!r} is outside the allowed range [0, 1]")
        if render_mode not in (None, "ansi"):
            raise ConfigError(f"render_mode = {render_mode!r}; allowed: None, 'ansi'")
        self.rows, self.cols = rows, cols
        self.start = _cell(start, "start", rows, cols)
        self.goals = _goal_cells({(rows - 1, cols - 1): 1.0} if goals is None else goals, rows, cols)
        self.walls = {_cell(w, "wall", rows, cols) for w in walls}
        for cell in self.goals:
            if cell in self.walls:
                raise ConfigError(f"goal cell {cell} is also a wall")
        if self.start in self.walls or self.start in self.goals:
            raise ConfigError(f"start = {self.start} is a wall or goal cell; it must be free")
        self.step_reward, self.slip = float(step_reward), float(slip)
        self.render_mode = render_mode

        self.observation_space = spaces.Discrete(rows * cols)
        self.action_space = spaces.Discrete(4)
        self.P = self._build_model()
        self.s = self._index(self.start)
        self.last_action: int | None = None

    def _index(self, cell: tuple[int, int]) -> int:
        return cell[0] * self.cols + cell[1]

    def _move(self, cell: tuple[int, int], direction: int) -> tuple[int, int]:
        r, c = cell[0] + MOVES[direction][0], cell[1] + MOVES[direction][1]
        if not (0 <= r < self.rows and 0 <= c < self.cols) or (r, c) in self.walls:
            return cell
        return r, c

    def _build_model(self) -> dict[int, dict[int, list[tuple[float, int, float, bool]]]]:
        P: dict[int, dict[int, list[tuple[float, int, float, bool]]]] = {}
        for r in range(self.rows):
            for c in range(self.cols):
                s = self._index((r, c))
                if (r, c) in self.goals or (r, c) in self.walls:
                    # never acted in: absorbing and already over (FrozenLake's convention)
                    P[s] = {a: [(1.0, s, 0.0, True)] for a in range(4)}
                    continue
                P[s] = {}
                for a in range(4):
                    outcomes: dict[int, float] = {}
                    for direction in range(4):
                        prob = self.slip / 4 + (1.0 - self.slip) * (direction == a)
                        if prob > 0:
                            nxt = self._index(self._move((r, c), direction))
                            outcomes[nxt] = outcomes.get(nxt, 0.0) + prob
                    P[s][a] = [self._outcome(p, nxt) for nxt, p in outcomes.items()]
        return P

    def _outcome(self, prob: float, nxt: int) -> tuple[float, int, float, bool]:
        cell = divmod(nxt, self.cols)
        if cell in self.goals:
            return (prob, nxt, self.step_reward + self.goals[cell], True)
        return (prob, nxt, self.step_reward, False)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.s = self._index(self.start)
        self.last_action = None
        return int(self.s), {"prob": 1.0}

    def step(self, action):
        outcomes = self.P[self.s][int(action)]
        probs = np.array([o[0] for o in outcomes])
        i = int(self.np_random.choice(len(outcomes), p=probs / probs.sum()))
        prob, nxt, reward, terminated = outcomes[i]
        self.s, self.last_action = nxt, int(action)
        return int(nxt), float(reward), bool(terminated), False, {"prob": float(prob)}

    def render(self):
        if self.render_mode != "ansi":
            return None
        lines = []
        for r in range(self.rows):
            row = []
            for c in range(self.cols):
                if self._index((r, c)) == self.s:
                    row.append("A")
                elif (r, c) in self.walls:
                    row.append("#")
                elif (r, c) in self.goals:
                    row.append("G" if self.goals[(r, c)] > 0 else "X")
                elif (r, c) == self.start:
                    row.append("S")
                else:
                    row.append(".")
            lines.append(" ".join(row))
        if self.last_action is not None:
            lines.append(f"({ARROWS[self.last_action]})")
        return "\n".join(lines) + "\n"

"""Four Rooms (Sutton, Precup & Singh 1999): the grid the options framework was shown on.

A 13x13 grid whose walls leave 104 free cells in four rooms joined by four one-cell
hallways. Actions 0 up, 1 right, 2 down, 3 left; a move goes the chosen way with
probability `success_prob` (2/3 in the paper) and otherwise one of the other three ways
uniformly (1/9 each); a move into a wall stays put. Entering the goal ends the episode.

States are the free cells numbered row-major (`cell_of(s)`, `state_of(cell)`). `P` is the
toy-text table `{s: {a: [(prob, s', reward, terminated)]}}` that `step()` samples from and
`rlplaybook.tabular.MDP.from_gymnasium` reads, so env and model cannot drift.
`hallway_options()` gives the paper's eight hallway options as plain arrays; the options
framework that uses them lives in `rlplaybook.hierarchy` (envs/ never imports it).
"""

from __future__ import annotations

from collections import deque
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from rlplaybook.core.errors import ConfigError

LAYOUT = (
    "#############",
    "#     #     #",
    "#     #     #",
    "#           #",
    "#     #     #",
    "#     #     #",
    "## ####     #",
    "#     ### ###",
    "#     #     #",
    "#     #     #",
    "#           #",
    "#     #     #",
    "#############",
)
MOVES = ((-1, 0), (0, 1), (1, 0), (0, -1))  # up, right, down, left
ARROWS = "^>v<"
# Room interiors as (row range, col range), and each room's two hallways.
ROOMS = {
    "north-west": ((1, 6), (1, 6)),
    "north-east": ((1, 7), (7, 12)),
    "south-west": ((7, 12), (1, 6)),
    "south-east": ((8, 12), (7, 12)),
}
HALLWAYS = {"north": (3, 6), "west": (6, 2), "east": (7, 9), "south": (10, 6)}
ROOM_HALLWAYS = {
    "north-west": ("north", "west"),
    "north-east": ("north", "east"),
    "south-west": ("west", "south"),
    "south-east": ("east", "south"),
}
# The goal of Sutton et al. 1999 (G1) and of Bacon et al. 2017 before it moves: the east
# hallway, a hallway state, so a hallway option can end exactly on it.
DEFAULT_GOAL = HALLWAYS["east"]


def _free_cells() -> list[tuple[int, int]]:
    return [(r, c) for r, row in enumerate(LAYOUT) for c, ch in enumerate(row) if ch == " "]


FREE_CELLS = tuple(_free_cells())
ROWS, COLS = len(LAYOUT), len(LAYOUT[0])


def _check_cell(value: Any, what: str) -> tuple[int, int]:
    allowed = (f"a free cell (row, col) of the {ROWS}x{COLS} grid, not a wall "
               f"(e.g. hallways {', '.join(f'{n} {c}' for n, c in HALLWAYS.items())})")
    try:
        r, c = (int(v) for v in value)
    except (TypeError, ValueError):
        raise ConfigError(f"{what} = {value!r} is not a (row, col) pair; allowed: {allowed}") from None
    if not (0 <= r < ROWS and 0 <= c < COLS):
        raise ConfigError(f"{what} = {(r, c)} is outside the grid; allowed: {allowed}")
    if LAYOUT[r][c] != " ":
        raise ConfigError(f"{what} = {(r, c)} is a wall; allowed: {allowed}")
    return r, c


class FourRoomsEnv(gym.Env):
    """Four Rooms with a configurable goal.

    Args:
        goal: goal cell (row, col); default the east hallway (7, 9), the paper's G1.
        start: start cell, or None for uniform over every free cell but the goal (as in
            Bacon et al. 2017).
        success_prob: probability the chosen move happens (2/3 in the paper); the rest is
            shared equally by the other three moves.
        step_reward: reward of every move (0 in the paper; -1 gives "minus steps to goal").
        goal_reward: added on entering the goal (1 in the paper).
        render_mode: None or "ansi".
    """

    metadata = {"render_modes": ["ansi"], "render_fps": 4}

    def __init__(self, goal: Any = DEFAULT_GOAL, start: Any = None, success_prob: float = 2 / 3,
                 step_reward: float = 0.0, goal_reward: float = 1.0, render_mode: str | None = None):
        if not 0.0 <= float(success_prob) <= 1.0:
            raise ConfigError(f"success_prob = {success_prob!r} is outside the allowed range [0, 1]")
        if render_mode not in (None, "ansi"):
            raise ConfigError(f"render_mode = {render_mode!r}; allowed: None, 'ansi'")
        self.success_prob = float(success_prob)
        self.step_reward, self.goal_reward = float(step_reward), float(goal_reward)
        self.render_mode = render_mode
        self.cells = FREE_CELLS
        self.index = {cell: s for s, cell in enumerate(self.cells)}
        self.n_states = len(self.cells)
        self.observation_space = spaces.Discrete(self.n_states)
        self.action_space = spaces.Discrete(4)
        # deterministic successor of every (state, direction): the only geometry the model needs
        self.successor = np.array([[self.index.get(self._moved(cell, d), s) for d in range(4)]
                                   for s, cell in enumerate(self.cells)], dtype=np.int64)
        self.start = None if start is None else _check_cell(start, "start")
        self.set_goal(goal)
        self.s = 0
        self.last_action: int | None = None

    @staticmethod
    def _moved(cell: tuple[int, int], direction: int) -> tuple[int, int]:
        return cell[0] + MOVES[direction][0], cell[1] + MOVES[direction][1]

    def cell_of(self, state: int) -> tuple[int, int]:
        return self.cells[int(state)]

    def state_of(self, cell: Any) -> int:
        return self.index[_check_cell(cell, "cell")]

    def set_goal(self, goal: Any) -> None:
        """Move the goal (the transfer experiment of Bacon et al. 2017) and rebuild `P`."""
        goal = _check_cell(goal, "goal")
        if self.start is not None and goal == self.start:
            raise ConfigError(f"goal = {goal} is the start cell; allowed: any other free cell")
        self.goal = goal
        self.goal_state = self.index[goal]
        self.P = self._build_model()

    def _build_model(self) -> dict[int, dict[int, list[tuple[float, int, float, bool]]]]:
        slip = (1.0 - self.success_prob) / 3.0
        P: dict[int, dict[int, list[tuple[float, int, float, bool]]]] = {}
        for s in range(self.n_states):
            if s == self.goal_state:  # never acted in: absorbing and already over
                P[s] = {a: [(1.0, s, 0.0, True)] for a in range(4)}
                continue
            P[s] = {}
            for a in range(4):
                outcomes: dict[int, float] = {}
                for d in range(4):
                    prob = self.success_prob if d == a else slip
                    if prob > 0:
                        nxt = int(self.successor[s, d])
                        outcomes[nxt] = outcomes.get(nxt, 0.0) + prob
                P[s][a] = [(p, nxt, self.step_reward + self.goal_reward * (nxt == self.goal_state),
                            nxt == self.goal_state) for nxt, p in outcomes.items()]
        return P

    # -- the hallway options (Sutton, Precup & Singh 1999) ---------------------------------

    def room_states(self, room: str) -> np.ndarray:
        (r0, r1), (c0, c1) = ROOMS[room]
        return np.array([s for s, (r, c) in enumerate(self.cells) if r0 <= r < r1 and c0 <= c < c1])

    def hallway_options(self) -> list[dict[str, Any]]:
        """The eight hallway options: per room, one to each of its two hallways.

        An option's domain is its room plus the room's two hallways (a hallway belongs to
        both rooms it joins, so from a hallway the options of either room can start). It can
        start anywhere in that domain except its target hallway, follows a shortest path
        within the domain (ties: the lowest action), and terminates (beta = 1) on reaching
        the target or on slipping out of the domain; beta = 0 elsewhere in the domain.
        Returned as plain arrays over the env's states: `initiation` bool [S], `policy` int
        [S], `termination` float [S].
        """
        options = []
        for room, hallways in ROOM_HALLWAYS.items():
            domain = set(self.room_states(room).tolist()) | {self.index[HALLWAYS[h]] for h in hallways}
            for target_name in hallways:
                target = self.index[HALLWAYS[target_name]]
                distance = self._distances_within(domain, target)
                policy = np.zeros(self.n_states, dtype=np.int64)
                initiation = np.zeros(self.n_states, dtype=bool)
                termination = np.ones(self.n_states)
                for s in domain - {target}:
                    nxt = self.successor[s]
                    steps = [distance.get(int(n), np.inf) for n in nxt]
                    policy[s] = int(np.argmin(steps))
                    initiation[s] = True
                    termination[s] = 0.0
                options.append({"name": f"{room}_to_{target_name}", "initiation": initiation,
                                "policy": policy, "termination": termination})
        return options

    def _distances_within(self, domain: set[int], target: int) -> dict[int, int]:
        distance, queue = {target: 0}, deque([target])
        while queue:  # BFS from the target; moves are symmetric on a grid
            s = queue.popleft()
            for n in self.successor[s]:
                n = int(n)
                if n in domain and n not in distance:
                    distance[n] = distance[s] + 1
                    queue.append(n)
        return distance

    # -- gymnasium -------------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if self.start is not None:
            self.s = self.index[self.start]
        else:
            s = int(self.np_random.integers(self.n_states - 1))
            self.s = s + (s >= self.goal_state)  # uniform over every cell but the goal
        self.last_action = None
        return int(self.s), {}

    def step(self, action):
        a = int(action)
        u = self.np_random.random()
        slip = (1.0 - self.success_prob) / 3.0
        others = [d for d in range(4) if d != a]
        # one uniform draw against the cumulative move probabilities (chosen move first)
        d = a if u < self.success_prob else others[min(int((u - self.success_prob) / slip), 2)]
        nxt = int(self.successor[self.s, d]) if self.s != self.goal_state else self.s
        self.s, self.last_action = nxt, a
        at_goal = nxt == self.goal_state
        reward = self.step_reward + self.goal_reward * at_goal
        return nxt, float(reward), bool(at_goal), False, {}

    def render(self):
        if self.render_mode != "ansi":
            return None
        grid = [list(row.replace(" ", ".")) for row in LAYOUT]
        gr, gc = self.goal
        grid[gr][gc] = "G"
        r, c = self.cells[self.s]
        grid[r][c] = "A"
        lines = [" ".join(row) for row in grid]
        if self.last_action is not None:
            lines.append(f"({ARROWS[self.last_action]})")
        return "\n".join(lines) + "\n"

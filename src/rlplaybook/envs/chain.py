"""The N-state chain: a small sure reward on the left, a large one far to the right.

Dithering exploration (epsilon-greedy) rarely walks all the way right, so the chain is the
classic test of directed exploration (Strens 2000; Osband et al. 2016). States 0..N-1,
actions 0 = left, 1 = right. Every move that ends in state 0 pays `small_reward`, every
move that ends in state N-1 pays `large_reward`, the rest pay 0. By default the chain is
continuing (the registered env adds a time limit); with `terminal_ends=True` reaching
either end terminates, and n_states=7, start=3, rewards 0 / 1 is Sutton & Barto's random
walk (Example 6.2).
"""

from __future__ import annotations

import gymnasium as gym
from gymnasium import spaces

from rlplaybook.core.errors import ConfigError

LEFT, RIGHT = 0, 1


class ChainEnv(gym.Env):
    """Args: n_states (>= 3), start state, small_reward (left end), large_reward (right
    end), slip (probability the action is flipped), terminal_ends, render_mode."""

    metadata = {"render_modes": ["ansi"], "render_fps": 4}

    def __init__(
        self,
        n_states: int = 10,
        start: int = 1,
        small_reward: float = 0.01,
        large_reward: float = 1.0,
        slip: float = 0.0,
        terminal_ends: bool = False,
        render_mode: str | None = None,
    ):
        n_states = int(n_states)
        if n_states < 3:
            raise ConfigError(f"n_states = {n_states}; the chain needs at least 3 states")
        lowest, highest = (1, n_states - 2) if terminal_ends else (0, n_states - 1)
        if not lowest <= int(start) <= highest:
            raise ConfigError(
                f"start = {start} is outside {lowest}..{highest}"
                + (" (the ends are terminal)" if terminal_ends else "")
            )
        if not 0.0 <= float(slip) <= 1.0:
            raise ConfigError(f"slip = {slip!r} is outside the allowed range [0, 1]")
        if render_mode not in (None, "ansi"):
            raise ConfigError(f"render_mode = {render_mode!r}; allowed: None, 'ansi'")
        self.n_states, self.start = n_states, int(start)
        self.small_reward, self.large_reward = float(small_reward), float(large_reward)
        self.slip, self.terminal_ends = float(slip), bool(terminal_ends)
        self.render_mode = render_mode
        self.observation_space = spaces.Discrete(n_states)
        self.action_space = spaces.Discrete(2)
        self.P = self._build_model()
        self.s = self.start

    def _outcome(self, prob: float, s: int, direction: int) -> tuple[float, int, float, bool]:
        nxt = max(s - 1, 0) if direction == LEFT else min(s + 1, self.n_states - 1)
        reward = 0.0
        if nxt == 0:
            reward = self.small_reward
        elif nxt == self.n_states - 1:
            reward = self.large_reward
        at_end = nxt in (0, self.n_states - 1)
        return (prob, nxt, reward, self.terminal_ends and at_end)

    def _build_model(self) -> dict[int, dict[int, list[tuple[float, int, float, bool]]]]:
        P: dict[int, dict[int, list[tuple[float, int, float, bool]]]] = {}
        for s in range(self.n_states):
            if self.terminal_ends and s in (0, self.n_states - 1):
                P[s] = {a: [(1.0, s, 0.0, True)] for a in (LEFT, RIGHT)}
                continue
            P[s] = {}
            for a in (LEFT, RIGHT):
                intended = self._outcome(1.0 - self.slip, s, a)
                flipped = self._outcome(self.slip, s, 1 - a)
                P[s][a] = [o for o in (intended, flipped) if o[0] > 0]
        return P

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.s = self.start
        return int(self.s), {"prob": 1.0}

    def step(self, action):
        outcomes = self.P[self.s][int(action)]
        # second entry (if any) is the flipped move, taken with probability slip
        flip = len(outcomes) == 2 and self.np_random.random() < outcomes[1][0]
        prob, nxt, reward, terminated = outcomes[int(flip)]
        self.s = nxt
        return int(nxt), float(reward), bool(terminated), False, {"prob": float(prob)}

    def render(self):
        if self.render_mode != "ansi":
            return None
        return " ".join("A" if s == self.s else "." for s in range(self.n_states)) + "\n"

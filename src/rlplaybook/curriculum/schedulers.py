"""Difficulty schedulers (docs/shaping_curriculum.md): where d in [0, 1] goes next.

Adaptive:  every `window` finished episodes,  d <- clip(d + eta (p_hat - p*), 0, 1),
           p_hat = the success rate of those episodes. The seed prints the sign the other
           way, d + eta (p* - p_hat), which raises the difficulty when the agent fails
           more than targeted and drives d to a bound instead of holding p_hat near p*
           (tests/curriculum shows both); success falls as d rises, so the stable update
           moves d with the surplus p_hat - p*.
Bandit:    K buckets of difficulty [k/K, (k+1)/K); each new episode draws its d uniformly
           from the bucket whose recent success rate (last `window` of its episodes) is
           nearest p*, or from a uniform random bucket with probability epsilon (so every
           bucket's estimate stays fresh). A bucket never tried counts as p = p*, so each is
           tried early.
Both see (difficulty, success) of finished episodes and hand out the next difficulties.
"""

from __future__ import annotations

from collections import deque

import numpy as np


class AdaptiveScheduler:
    def __init__(self, start: float, eta: float, target: float, window: int, seed_sign: bool = False) -> None:
        self.difficulty, self.eta, self.target, self.window = float(start), eta, target, window
        self.sign = -1.0 if seed_sign else 1.0  # seed_sign: the seed's printed update, for comparison
        self._pending: list[float] = []
        self.last_success_rate: float | None = None

    def record(self, difficulties: np.ndarray, successes: np.ndarray) -> bool:
        """Take in finished episodes; True when the difficulty was updated."""
        self._pending.extend(np.asarray(successes, dtype=np.float64).tolist())
        if len(self._pending) < self.window:
            return False
        p_hat = float(np.mean(self._pending))
        self._pending.clear()
        self.last_success_rate = p_hat
        step = self.sign * self.eta * (p_hat - self.target)
        self.difficulty = float(np.clip(self.difficulty + step, 0.0, 1.0))
        return True

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        return np.full(n, self.difficulty)

    def state_dict(self) -> dict:
        return {"difficulty": self.difficulty, "pending": list(self._pending)}

    def load_state_dict(self, state: dict) -> None:
        self.difficulty, self._pending = float(state["difficulty"]), list(state["pending"])


class BanditScheduler:
    def __init__(self, buckets: int, target: float, window: int, epsilon: float) -> None:
        self.k, self.target, self.epsilon = buckets, target, epsilon
        self.history = [deque(maxlen=window) for _ in range(buckets)]

    def bucket_of(self, difficulties: np.ndarray) -> np.ndarray:
        return np.minimum((np.asarray(difficulties) * self.k).astype(np.int64), self.k - 1)

    def success_rates(self) -> np.ndarray:
        return np.array([np.mean(h) if h else np.nan for h in self.history])

    def record(self, difficulties: np.ndarray, successes: np.ndarray) -> bool:
        for b, s in zip(self.bucket_of(difficulties), np.asarray(successes, dtype=np.float64)):
            self.history[b].append(s)
        return True

    def best_bucket(self) -> int:
        rates = np.nan_to_num(self.success_rates(), nan=self.target)
        return int(np.argmin(np.abs(rates - self.target)))  # ties: the easiest bucket

    @property
    def difficulty(self) -> float:
        return (self.best_bucket() + 0.5) / self.k

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        bucket = np.where(rng.random(n) < self.epsilon, rng.integers(0, self.k, n), self.best_bucket())
        return (bucket + rng.random(n)) / self.k

    def state_dict(self) -> dict:
        return {"history": [list(h) for h in self.history]}

    def load_state_dict(self, state: dict) -> None:
        for h, saved in zip(self.history, state["history"]):
            h.clear()
            h.extend(saved)

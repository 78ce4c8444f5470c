"""Running mean/variance of a stream of batches, and PPO-style reward scaling.

numpy only; state dicts hold numpy arrays and floats, and loading accepts torch tensors too
(anything `np.asarray` takes), so a checkpoint can store them either way.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np


class RunningMeanStd:
    """Mean and (population) variance over every sample seen, updated a batch at a time.

    Starts from mean 0, var 1 with a pseudo-count `epsilon`, so normalising before the first
    update is the identity and a first tiny batch cannot divide by a zero variance.
    """

    def __init__(self, shape: tuple[int, ...] | int = (), epsilon: float = 1e-4):
        self.shape = (shape,) if isinstance(shape, int) else tuple(shape)
        self.mean = np.zeros(self.shape, dtype=np.float64)
        self.var = np.ones(self.shape, dtype=np.float64)
        self.count = float(epsilon)

    def update(self, x) -> None:
        """Fold in a batch `x` of shape [B, *shape] (a single sample of `shape` also works)."""
        batch = np.asarray(x, dtype=np.float64).reshape(-1, *self.shape)
        if batch.shape[0] == 0:
            return
        self.update_from_moments(batch.mean(axis=0), batch.var(axis=0), batch.shape[0])

    def update_from_moments(self, batch_mean, batch_var, batch_count: int) -> None:
        # Chan et al. parallel combination: M2 = M2_a + M2_b + delta^2 n_a n_b / n
        total = self.count + batch_count
        delta = batch_mean - self.mean
        m2 = self.var * self.count + batch_var * batch_count
        m2 = m2 + np.square(delta) * self.count * batch_count / total
        self.mean = self.mean + delta * (batch_count / total)
        self.var = m2 / total
        self.count = total

    @property
    def std(self) -> np.ndarray:
        return np.sqrt(self.var)

    def normalize(self, x, clip: float | None = 10.0, eps: float = 1e-8) -> np.ndarray:
        """(x - mean) / sqrt(var + eps), clipped to [-clip, clip]; float32 out."""
        out = (np.asarray(x, dtype=np.float64) - self.mean) / np.sqrt(self.var + eps)
        if clip is not None:
            out = np.clip(out, -clip, clip)
        return out.astype(np.float32)

    def state_dict(self) -> dict[str, Any]:
        return {"mean": self.mean.copy(), "var": self.var.copy(), "count": float(self.count)}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        mean = np.asarray(state["mean"], dtype=np.float64).reshape(self.shape)
        var = np.asarray(state["var"], dtype=np.float64).reshape(self.shape)
        self.mean, self.var = mean.copy(), var.copy()
        self.count = float(np.asarray(state["count"]))


class ReturnNormalizer:
    """Scale rewards by the std of a running discounted return (PPO "reward normalization").

    Each env keeps R <- gamma R + r; the rewards are divided (not centred, so their sign and
    the optimal policy are kept) by the running std of R. R restarts where an episode ended.
    """

    def __init__(self, n_envs: int, gamma: float, clip: float | None = 10.0, eps: float = 1e-8):
        self.gamma = float(gamma)
        self.clip = clip
        self.eps = eps
        self.returns = np.zeros(n_envs, dtype=np.float64)
        self.return_stats = RunningMeanStd(shape=())

    def normalize(self, rewards, dones) -> np.ndarray:
        """Update with this vector step's rewards, then return them scaled (float32)."""
        self.returns = self.returns * self.gamma + np.asarray(rewards, dtype=np.float64)
        self.return_stats.update(self.returns)
        self.returns[np.asarray(dones, dtype=bool)] = 0.0
        return self.scale(rewards)

    __call__ = normalize

    def scale(self, rewards) -> np.ndarray:
        """Scale without updating the statistics (evaluation, or re-scaling stored rewards)."""
        out = np.asarray(rewards, dtype=np.float64) / np.sqrt(self.return_stats.var + self.eps)
        if self.clip is not None:
            out = np.clip(out, -self.clip, self.clip)
        return out.astype(np.float32)

    def state_dict(self) -> dict[str, Any]:
        stats = self.return_stats.state_dict()
        return {"returns": self.returns.copy(), **stats}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        returns = np.asarray(state["returns"], dtype=np.float64)
        if returns.shape != self.returns.shape:
            raise ValueError(
                f"ReturnNormalizer state has {returns.shape[0]} envs, this one {self.returns.size}"
            )
        self.returns = returns.copy()
        self.return_stats.load_state_dict(state)

"""Return and advantage estimators, written once and shared by every algorithm.

All functions are numpy-only. Arrays are time-major: shape [T] or [T, n_envs].
"""

from __future__ import annotations

import numpy as np
from scipy.signal import lfilter


def discounted_return(rewards, gamma: float) -> float:
    """G_0 = sum_k gamma^k r_{k+1} for one reward sequence."""
    rewards = np.asarray(rewards, dtype=np.float64)
    return float(np.sum(rewards * gamma ** np.arange(len(rewards))))


def reward_to_go(rewards, gamma: float) -> np.ndarray:
    """G_t = r_{t+1} + gamma G_{t+1} for every t of one episode (a reversed IIR filter)."""
    rewards = np.asarray(rewards, dtype=np.float64)
    if rewards.size == 0:
        return rewards
    return lfilter([1.0], [1.0, -gamma], rewards[::-1], axis=0)[::-1].copy()


def td_target(reward, next_value, terminated, gamma: float):
    """One-step TD target r + gamma (1 - terminated) V(s'): no bootstrap past a terminal state."""
    return reward + gamma * (1.0 - np.asarray(terminated, dtype=np.float64)) * next_value


def gae(
    rewards: np.ndarray,
    values: np.ndarray,
    next_values: np.ndarray,
    terminated: np.ndarray,
    dones: np.ndarray,
    gamma: float,
    lam: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Generalized advantage estimation (seed §GAE) -> (advantages, returns).

    delta_t = r_t + gamma (1 - terminated_t) V(s_{t+1}) - V(s_t)
    A_t     = delta_t + gamma lam (1 - done_t) A_{t+1}

    `next_values[t]` is V of the true successor of step t (the final observation where an
    episode was truncated), so truncation bootstraps and termination does not; `dones`
    (terminated or truncated) stops the accumulation at episode boundaries.
    """
    rewards = np.asarray(rewards, dtype=np.float32)
    values = np.asarray(values, dtype=np.float32)
    not_term = 1.0 - np.asarray(terminated, dtype=np.float32)
    not_done = 1.0 - np.asarray(dones, dtype=np.float32)
    deltas = rewards + gamma * not_term * np.asarray(next_values, dtype=np.float32) - values
    adv = np.zeros_like(deltas)
    running = np.zeros_like(deltas[0])
    for t in range(len(deltas) - 1, -1, -1):
        running = deltas[t] + gamma * lam * not_done[t] * running
        adv[t] = running
    return adv, adv + values

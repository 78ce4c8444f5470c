"""Return and advantage estimators, written once and shared by every algorithm.

All functions are numpy-only (`normalize_advantages` and `lambda_returns` also take torch
tensors, as arithmetic). Arrays are time-major: shape [T] or [T, n_envs].
"""

from __future__ import annotations

import numpy as np


def discounted_return(rewards, gamma: float) -> float:
    """G_0 = sum_k gamma^k r_{k+1} for one reward sequence."""
    rewards = np.asarray(rewards, dtype=np.float64)
    return float(np.sum(rewards * gamma ** np.arange(len(rewards))))


def reward_to_go(rewards, gamma: float) -> np.ndarray:
    """G_t = r_{t+1} + gamma G_{t+1} for every t of one episode (axis 0 is time)."""
    rewards = np.asarray(rewards, dtype=np.float64)
    out = np.empty_like(rewards)
    running = np.zeros_like(rewards[0]) if rewards.size else 0.0
    for t in range(len(rewards) - 1, -1, -1):  # a closed form via gamma^-t overflows
        running = rewards[t] + gamma * running
        out[t] = running
    return out


def normalize_advantages(advantages, eps: float = 1e-8):
    """(A - mean A) / (std A + eps) over a batch, the sample std (n - 1): what PPO (per
    minibatch), A2C (per rollout) and REINFORCE (per batch of episodes) apply when
    `normalize_advantages` is on. Torch tensors keep their type (no gradient flows through
    the statistics of detached advantages); anything else becomes a float64 numpy array."""
    if not hasattr(advantages, "std") or isinstance(advantages, np.ndarray):
        advantages = np.asarray(advantages, dtype=np.float64)
        return (advantages - advantages.mean()) / (advantages.std(ddof=1) + eps)
    return (advantages - advantages.mean()) / (advantages.std() + eps)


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
    """Generalized advantage estimation (Schulman et al. 2016, eq. 16) -> (advantages, returns).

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


def n_step_return(rewards, terminated, dones, valid, gamma: float):
    """Truncated n-step return over windows of consecutive steps -> (G, discount, last).

    Inputs are [B, n]: row b holds the n steps that follow a sampled transition (column 0 is
    the transition itself); `valid` is False for steps not stored yet (a prefix is True).
    A window stops after the first done (termination or truncation: the next step belongs
    to another episode) or at the last valid step, at offset `last` (m = last + 1 steps), so

        G        = sum_{i < m} gamma^i r_{t+i}
        discount = gamma^m (1 - terminated_{t+last})      (no bootstrap past a terminal state)

    and the target is G + discount * V(s'_{t+last}), with s' the true successor there.
    """
    rewards = np.asarray(rewards, dtype=np.float64)
    dones = np.asarray(dones, dtype=bool)
    n = rewards.shape[1]
    ended_before = np.cumsum(dones, axis=1) - dones  # episode ends strictly before step i
    used = np.asarray(valid, dtype=bool) & (ended_before == 0)
    powers = gamma ** np.arange(n)
    returns = (rewards * powers * used).sum(axis=1)
    steps_used = used.sum(axis=1)
    last = steps_used - 1
    last_terminated = np.asarray(terminated, dtype=bool)[np.arange(len(last)), last]
    discount = gamma ** steps_used * (1.0 - last_terminated)
    return returns, discount, last


def lambda_returns(rewards, next_values, discounts, lam: float):
    """TD(lambda) returns over a finite horizon (Hafner et al. 2020, Dreamer's V_lambda):

        G_t = r_t + d_t [(1 - lam) V(s_{t+1}) + lam G_{t+1}],   G_H = V(s_H)

    the recursive form of G_t^lambda = (1 - lam) sum_{n>=1} lam^(n-1) G_t^(n), with the
    weight of n-step returns past the horizon put on the longest one. `next_values[t]` is
    V(s_{t+1}) and `discounts[t]` is gamma times the probability that the episode goes on
    after step t. Arrays are time-major [H, ...]. Only arithmetic and indexing are used, so
    torch tensors go through too and keep their graph (Dreamer's actor backpropagates
    through these returns); anything else is converted to a float64 numpy array.
    """
    if not hasattr(rewards, "shape"):
        rewards, next_values, discounts = (np.asarray(x, dtype=np.float64)
                                           for x in (rewards, next_values, discounts))
    out = rewards * 0.0  # same kind (numpy or torch), dtype and device as the rewards
    running = next_values[-1]
    for t in range(len(rewards) - 1, -1, -1):  # a recursion: each step needs the next
        running = rewards[t] + discounts[t] * ((1.0 - lam) * next_values[t] + lam * running)
        out[t] = running
    return out

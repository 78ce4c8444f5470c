"""Action selection for tabular agents and bandits (Sutton & Barto 2018, ch. 2; docs/tabular.md).

Every function takes a batch of value rows `q` [B, A] (one row per state or bandit run)
and a `numpy.random.Generator`, and returns one action per row without a Python loop.
Greedy choices break ties uniformly at random: with all-equal initial values a fixed
argmax would always pick action 0 and never explore.
"""

from __future__ import annotations

import numpy as np


def _as_rows(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    return q[None, :] if q.ndim == 1 else q


def greedy(q: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """argmax_a q[b, a] with ties broken uniformly at random, [B] ints."""
    q = _as_rows(q)
    is_best = q == q.max(axis=1, keepdims=True)
    # a random key per entry, -1 where not maximal: argmax picks a uniform maximiser
    keys = np.where(is_best, rng.random(q.shape), -1.0)
    return np.argmax(keys, axis=1)


def sample_categorical(probs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One draw per row of a [B, A] probability table (inverse-CDF, vectorized)."""
    probs = _as_rows(probs)
    cdf = np.cumsum(probs, axis=1)
    u = rng.random((probs.shape[0], 1)) * cdf[:, -1:]  # rescale: rows may sum to 1 +- eps
    return np.minimum((cdf <= u).sum(axis=1), probs.shape[1] - 1)


def greedy_probs(q: np.ndarray) -> np.ndarray:
    """The greedy policy as probabilities: mass split evenly over tied maximisers."""
    q = _as_rows(q)
    is_best = (q == q.max(axis=1, keepdims=True)).astype(np.float64)
    return is_best / is_best.sum(axis=1, keepdims=True)


def epsilon_greedy_probs(q: np.ndarray, epsilon: float) -> np.ndarray:
    """pi(a|s) = epsilon / A + (1 - epsilon) [a is greedy] (ties share the greedy mass)."""
    q = _as_rows(q)
    return epsilon / q.shape[1] + (1.0 - epsilon) * greedy_probs(q)


def epsilon_greedy(q: np.ndarray, epsilon: float, rng: np.random.Generator) -> np.ndarray:
    """With probability epsilon a uniform random action, else greedy (Sutton & Barto 2018, sec. 2.2)."""
    q = _as_rows(q)
    actions = greedy(q, rng)
    explore = rng.random(q.shape[0]) < epsilon
    actions[explore] = rng.integers(0, q.shape[1], size=int(explore.sum()))
    return actions


def boltzmann_probs(q: np.ndarray, temperature: float) -> np.ndarray:
    """pi(a|s) = exp(Q(s,a)/tau) / sum_a' exp(Q(s,a')/tau): softmax action selection (Sutton &
    Barto 2018, ch. 2).

    Subtracting the row max first keeps exp() in [0, 1], so no overflow at tiny tau or
    large Q (the max entry is exp(0) = 1, so the denominator is never 0).
    """
    if not temperature > 0:
        raise ValueError(f"Boltzmann temperature must be > 0, got {temperature}")
    q = _as_rows(q)
    z = np.exp((q - q.max(axis=1, keepdims=True)) / temperature)
    return z / z.sum(axis=1, keepdims=True)


def boltzmann(q: np.ndarray, temperature: float, rng: np.random.Generator) -> np.ndarray:
    """Sample from the Boltzmann / softmax policy at temperature tau."""
    return sample_categorical(boltzmann_probs(q, temperature), rng)


def ucb_scores(q: np.ndarray, counts: np.ndarray, t, c: float) -> np.ndarray:
    """Q(a) + c sqrt(ln t / n(a)) (Auer et al. 2002; Sutton & Barto 2018, sec. 2.7);
    untried actions (n = 0) score +inf.

    `t` is a scalar step or a [B] array (e.g. the state's visit count N(s)); ln t is
    clipped at 0 so t <= 1 gives no bonus rather than a NaN.
    """
    q = _as_rows(q)
    counts = _as_rows(counts)
    log_t = np.log(np.maximum(np.asarray(t, dtype=np.float64), 1.0))
    log_t = log_t[:, None] if log_t.ndim == 1 else log_t
    tried = counts > 0
    ratio = np.zeros(np.broadcast_shapes(log_t.shape, counts.shape))
    np.divide(log_t, counts, out=ratio, where=tried)
    return np.where(tried, q + c * np.sqrt(ratio), np.inf)


def ucb(q: np.ndarray, counts: np.ndarray, t, c: float, rng: np.random.Generator) -> np.ndarray:
    """argmax of the UCB scores: untried actions first (random among them), ties random."""
    return greedy(ucb_scores(q, counts, t, c), rng)


def ucb_probs(q: np.ndarray, counts: np.ndarray, t, c: float) -> np.ndarray:
    """The (deterministic up to ties) UCB choice as probabilities, for Expected SARSA."""
    return greedy_probs(ucb_scores(q, counts, t, c))


def count_bonus(visits: np.ndarray, beta: float) -> np.ndarray:
    """Intrinsic reward r_int(s) = beta / sqrt(N(s))  (count-based exploration;
    Strehl & Littman 2008, Bellemare et al. 2016).

    N(s) is clipped at 1 so an unvisited state gets the largest bonus beta, not inf.
    """
    return beta / np.sqrt(np.maximum(np.asarray(visits, dtype=np.float64), 1.0))

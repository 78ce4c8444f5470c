"""Batched action selection: frequencies, tie-breaking, numerical stability, UCB order."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from rlplaybook.core.schedules import anneal
from rlplaybook.tabular import exploration as ex

N = 20_000


def rng():
    return np.random.default_rng(0)


def frequencies(actions: np.ndarray, n_actions: int) -> np.ndarray:
    return np.bincount(actions, minlength=n_actions) / actions.size


def test_greedy_breaks_ties_uniformly():
    q = np.tile([1.0, 1.0, 0.0], (N, 1))
    freq = frequencies(ex.greedy(q, rng()), 3)
    assert freq[2] == 0 and abs(freq[0] - 0.5) < 0.02


def test_epsilon_greedy_frequencies_match_probs():
    q = np.tile([0.0, 1.0, 0.0, 0.0], (N, 1))
    freq = frequencies(ex.epsilon_greedy(q, 0.2, rng()), 4)
    probs = ex.epsilon_greedy_probs(q[:1], 0.2)[0]
    np.testing.assert_allclose(probs, [0.05, 0.85, 0.05, 0.05])
    np.testing.assert_allclose(freq, probs, atol=0.01)


def test_epsilon_greedy_probs_share_greedy_mass_over_ties():
    probs = ex.epsilon_greedy_probs(np.array([[2.0, 2.0, 0.0]]), 0.3)[0]
    np.testing.assert_allclose(probs, [0.1 + 0.35, 0.1 + 0.35, 0.1])


def test_boltzmann_is_stable_for_huge_values_and_tiny_temperature():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        probs = ex.boltzmann_probs(np.array([[1000.0, 0.0, -1000.0]]), 1e-3)
    np.testing.assert_allclose(probs, [[1.0, 0.0, 0.0]])
    probs = ex.boltzmann_probs(np.array([[1e308, 1e308]]), 1.0)
    np.testing.assert_allclose(probs, [[0.5, 0.5]])


def test_boltzmann_sampling_matches_softmax():
    q = np.tile([0.0, 1.0, 2.0], (N, 1))
    expected = np.exp([0.0, 1.0, 2.0]) / np.exp([0.0, 1.0, 2.0]).sum()
    np.testing.assert_allclose(ex.boltzmann_probs(q[:1], 1.0)[0], expected)
    np.testing.assert_allclose(frequencies(ex.boltzmann(q, 1.0, rng()), 3), expected, atol=0.015)
    with pytest.raises(ValueError, match="temperature must be > 0, got 0"):
        ex.boltzmann_probs(q, 0.0)


def test_ucb_tries_untried_actions_first_then_uses_bonus():
    q = np.array([[5.0, 0.0, 0.0], [0.0, 1.0, 0.9]])
    counts = np.array([[3, 0, 1], [10, 10, 1]])
    actions = ex.ucb(q, counts, counts.sum(axis=1), 1.0, rng())
    assert actions[0] == 1  # untried beats a high estimate
    # row 1: scores 0 + sqrt(ln 21 / 10), 1 + sqrt(ln 21/10), 0.9 + sqrt(ln 21 / 1)
    assert actions[1] == 2
    scores = ex.ucb_scores(q, counts, counts.sum(axis=1), 1.0)
    assert scores[1, 2] == pytest.approx(0.9 + np.sqrt(np.log(21)))
    assert np.isinf(scores[0, 1])


def test_ucb_random_among_untried():
    q = np.zeros((N, 3))
    counts = np.tile([1, 0, 0], (N, 1))
    freq = frequencies(ex.ucb(q, counts, 1, 2.0, rng()), 3)
    assert freq[0] == 0 and abs(freq[1] - 0.5) < 0.02


def test_count_bonus():
    np.testing.assert_allclose(ex.count_bonus(np.array([0, 1, 4, 100]), 0.5), [0.5, 0.5, 0.25, 0.05])


@pytest.mark.parametrize(
    "kind,expected", [("constant", 1.0), ("linear", 0.55), ("exponential", np.sqrt(0.1))]
)
def test_schedules_come_from_core_anneal(kind, expected):
    assert anneal(kind, 1.0, 0.1, 0.5) == pytest.approx(expected)

"""Value iteration, policy iteration and policy evaluation against independent references."""

from __future__ import annotations

import itertools
import time

import numpy as np
import pytest

from rlplaybook.core.errors import ConfigError
from rlplaybook.tabular import (
    MDP,
    bellman_optimality_backup,
    dp,
    policy_evaluation,
    policy_iteration,
    random_mdp,
    value_iteration,
)


def small_random_mdp(seed: int, S: int = 4, A: int = 3, gamma: float = 0.9) -> MDP:
    rng = np.random.default_rng(seed)
    P = rng.random((S, A, S)) * (rng.random((S, A, S)) < 0.6)  # some zeros
    P[:, :, 0] += 1e-3  # no empty rows
    P /= P.sum(axis=2, keepdims=True)
    return MDP(P, rng.normal(size=(S, A)), gamma)


def direct_value(mdp: MDP, pi: np.ndarray) -> np.ndarray:
    """Reference: numpy dense solve of (I - gamma P_pi) V = R_pi."""
    P = mdp.dense_P()
    P_pi = np.einsum("sa,sat->st", pi, P)
    R_pi = np.einsum("sa,sa->s", pi, mdp.R)
    return np.linalg.solve(np.eye(mdp.n_states) - mdp.gamma * P_pi, R_pi)


@pytest.mark.parametrize("seed", range(5))
def test_value_and_policy_iteration_match_brute_force(seed):
    mdp = small_random_mdp(seed)
    S, A = mdp.n_states, mdp.n_actions
    best = np.full(S, -np.inf)
    for actions in itertools.product(range(A), repeat=S):  # all A^S deterministic policies
        best = np.maximum(best, direct_value(mdp, np.eye(A)[list(actions)]))
    vi, pi = value_iteration(mdp, tol=1e-10), policy_iteration(mdp)
    np.testing.assert_allclose(vi.V, best, atol=1e-9)
    np.testing.assert_allclose(pi.V, best, atol=1e-9)
    np.testing.assert_array_equal(vi.policy, pi.policy)
    np.testing.assert_allclose(direct_value(mdp, np.eye(A)[pi.policy]), best, atol=1e-9)


@pytest.mark.parametrize("krylov", [False, True])
def test_policy_evaluation_matches_linear_solve(krylov, monkeypatch):
    if krylov:  # force the large-MDP path on a small problem
        monkeypatch.setattr(dp, "DIRECT_SOLVE_MAX_STATES", 0)
    mdp = small_random_mdp(7, S=12, A=3, gamma=0.95)
    pi = np.random.default_rng(0).dirichlet(np.ones(3), size=12)
    result = policy_evaluation(mdp, pi, tol=1e-12)
    np.testing.assert_allclose(result.V, direct_value(mdp, pi), atol=1e-9)
    np.testing.assert_allclose(result.Q, mdp.R + mdp.gamma * mdp.dense_P() @ result.V)


def test_policy_evaluation_accepts_action_ints():
    mdp = small_random_mdp(1)
    policy = np.array([0, 2, 1, 1])
    np.testing.assert_allclose(
        policy_evaluation(mdp, policy).V, direct_value(mdp, np.eye(3)[policy]), atol=1e-10
    )


def test_policy_errors_are_named():
    mdp = small_random_mdp(1)
    with pytest.raises(ConfigError, match=r"policy has shape \(3, 3\); expected \[S, A\] = \(4, 3\)"):
        policy_evaluation(mdp, np.ones((3, 3)) / 3)
    with pytest.raises(ConfigError, match=r"policy row 0 sums to 2"):
        policy_evaluation(mdp, np.ones((4, 3)) * 2 / 3)
    with pytest.raises(ConfigError, match=r"policy\[1\] = 5 is not an action in 0..2"):
        policy_evaluation(mdp, np.array([0, 5, 0, 0]))


def test_improper_policy_with_gamma_one_is_refused():
    P = np.zeros((2, 2, 2))
    P[0, 0, 0] = 1.0  # action 0 in state 0 loops forever
    P[0, 1, 1] = 1.0
    P[1, :, 1] = 1.0  # terminal
    mdp = MDP(P, np.array([[-1.0, -1.0], [0.0, 0.0]]), 1.0, terminal=np.array([False, True]))
    with pytest.raises(ConfigError, match=r"never reaches a terminal state from state 0"):
        policy_evaluation(mdp, np.array([0, 0]))
    result = policy_iteration(mdp)
    assert result.policy[0] == 1 and result.V[0] == pytest.approx(-1.0)


def test_gamma_zero_is_greedy_on_reward():
    mdp = small_random_mdp(2, gamma=0.0)
    result = value_iteration(mdp)
    np.testing.assert_allclose(result.V, mdp.R.max(axis=1))
    assert result.iterations == 1


def test_value_iteration_tol_bounds_error():
    mdp = random_mdp(500, gamma=0.99, seed=4)
    exact = policy_iteration(mdp).V
    for tol in (1e-3, 1e-8):
        assert np.abs(value_iteration(mdp, tol=tol).V - exact).max() <= tol


def test_sparse_1e5_state_value_iteration():
    start = time.perf_counter()
    mdp = random_mdp(100_000, n_actions=4, n_successors=4, gamma=0.99, seed=0)
    result = value_iteration(mdp, tol=1e-8)
    elapsed = time.perf_counter() - start
    residual = np.abs(bellman_optimality_backup(mdp, result.V) - result.V).max()
    assert residual < 2.5e-8 and result.V.shape == (100_000,) and result.Q.shape == (100_000, 4)
    assert elapsed < 30  # ~0.5 s on a laptop core; generous for shared CI

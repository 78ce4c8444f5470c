"""MDP construction, validation messages, and models read from gymnasium toy-text envs."""

from __future__ import annotations

import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
import scipy.sparse as sp

from rlplaybook.core.errors import ConfigError, EnvError
from rlplaybook.tabular import MDP, policy_evaluation, random_mdp, value_iteration


def two_state_P() -> np.ndarray:
    P = np.zeros((2, 2, 2))
    P[:, 0, 0] = 1.0  # action 0 -> state 0
    P[:, 1, 1] = 1.0  # action 1 -> state 1
    return P


def test_no_torch_on_import():
    code = (
        "import sys, rlplaybook.tabular, rlplaybook.envs.gridworld, rlplaybook.envs.chain; "
        "assert 'torch' not in sys.modules, 'torch imported'"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_dense_and_sparse_inputs_agree():
    mdp = random_mdp(30, n_actions=3, n_successors=4, gamma=0.9, seed=3)
    P = mdp.dense_P()
    per_action = [sp.csr_matrix(P[:, a, :]) for a in range(3)]
    dense = MDP(P, mdp.R, 0.9)
    sparse = MDP(per_action, mdp.R, 0.9)
    assert (dense.transition_matrix != sparse.transition_matrix).nnz == 0
    np.testing.assert_allclose(value_iteration(dense).V, value_iteration(sparse).V)


def test_bad_P_shape_is_named():
    with pytest.raises(ConfigError, match=r"P has shape \(2, 3\); expected a dense \[S, A, S\]"):
        MDP(np.ones((2, 3)), np.zeros((2, 3)), 0.9)
    with pytest.raises(ConfigError, match=r"P\[1\] has shape \(3, 3\) but P\[0\] has \(2, 2\)"):
        MDP([np.eye(2), np.eye(3)], np.zeros((2, 2)), 0.9)


def test_rows_not_summing_to_one_name_first_pair():
    P = two_state_P()
    P[1, 0] = [0.5, 0.4]
    with pytest.raises(ConfigError, match=r"P\[s=1, a=0, :\] sums to 0\.9; each row .* must sum to 1"):
        MDP(P, np.zeros((2, 2)), 0.9)


def test_negative_probability_is_named():
    P = two_state_P()
    P[0, 1] = [-0.5, 1.5]
    with pytest.raises(ConfigError, match=r"P\[s=0, a=1, s'=0\] = -0\.5 is negative"):
        MDP(P, np.zeros((2, 2)), 0.9)


def test_reward_shape_is_named():
    with pytest.raises(ConfigError, match=r"R has shape \(2,\); expected \[S, A\] = \(2, 2\)"):
        MDP(two_state_P(), np.zeros(2), 0.9)


@pytest.mark.parametrize("gamma", [1.5, -0.1, float("nan")])
def test_bad_gamma_is_named(gamma):
    with pytest.raises(ConfigError, match=rf"gamma = {gamma} is outside the allowed range \[0, 1\]"):
        MDP(two_state_P(), np.zeros((2, 2)), gamma)


def test_gamma_one_needs_terminal():
    with pytest.raises(ConfigError, match=r"gamma = 1\.0 needs absorbing terminal states"):
        MDP(two_state_P(), np.zeros((2, 2)), 1.0)


def test_gamma_one_needs_terminal_reachable():
    P = np.zeros((3, 1, 3))
    P[0, 0, 1] = P[1, 0, 0] = 1.0  # 0 <-> 1 cycle
    P[2, 0, 2] = 1.0  # terminal
    terminal = np.array([False, False, True])
    with pytest.raises(ConfigError, match=r"state 0 cannot reach any terminal state \(2 such states\)"):
        MDP(P, np.zeros((3, 1)), 1.0, terminal=terminal)
    P[1, 0] = [0.0, 0.5, 0.5]
    assert MDP(P, np.zeros((3, 1)), 1.0, terminal=terminal).gamma == 1.0


def test_terminal_must_be_absorbing_with_zero_reward():
    with pytest.raises(ConfigError, match=r"terminal state 0 is not absorbing: P\[s=0, a=1, s'=0\] = 0"):
        MDP(two_state_P(), np.zeros((2, 2)), 0.9, terminal=np.array([True, False]))
    P = two_state_P()
    P[0, 1] = [1.0, 0.0]
    with pytest.raises(ConfigError, match=r"terminal state 0 has reward R\[0, 1\] = 2"):
        MDP(P, np.array([[0.0, 2.0], [0.0, 0.0]]), 0.9, terminal=np.array([True, False]))


def test_env_without_P_raises_env_error():
    with pytest.raises(EnvError, match=r"env 'CartPole-v1' has no transition table"):
        MDP.from_gymnasium(gym.make("CartPole-v1"))


@pytest.mark.parametrize("env_id", ["FrozenLake-v1", "CliffWalking-v1", "Taxi-v4"])
def test_from_gymnasium_builds_toy_text_models(env_id):
    env = gym.make(env_id)
    mdp = MDP.from_gymnasium(env, gamma=0.95)
    n = env.observation_space.n
    assert mdp.n_states == n + 1 and mdp.sink_state == n
    assert mdp.n_actions == env.action_space.n
    assert mdp.terminal.sum() == 1 and mdp.terminal[n]
    # expected reward R[s, a] = sum prob * reward
    table = env.unwrapped.P
    s, a = n // 2, 1
    assert mdp.R[s, a] == pytest.approx(sum(p * r for p, _, r, _ in table[s][a]))


def test_cliffwalking_optimal_value_is_minus_13():
    mdp = MDP.from_gymnasium(gym.make("CliffWalking-v1"), gamma=1.0)
    result = value_iteration(mdp)
    assert result.V[36] == pytest.approx(-13.0)


def test_taxi_values_equal_returns_of_greedy_rollouts():
    env = gym.make("Taxi-v4").unwrapped
    result = value_iteration(MDP.from_gymnasium(env, gamma=1.0))
    for seed in range(10):
        obs, _ = env.reset(seed=seed)
        start, episode_return, terminated = obs, 0.0, False
        while not terminated:
            obs, reward, terminated, _, _ = env.step(int(result.policy[obs]))
            episode_return += reward
        assert episode_return == pytest.approx(result.V[start])


def test_frozenlake_value_matches_monte_carlo():
    env = gym.make("FrozenLake-v1").unwrapped  # slippery, no time limit
    gamma = 0.9
    result = value_iteration(MDP.from_gymnasium(env, gamma=gamma))
    returns = []
    env.reset(seed=0)
    for _ in range(1500):
        obs, _ = env.reset()
        ret, discount, terminated = 0.0, 1.0, False
        while not terminated and discount > 1e-6:
            obs, reward, terminated, _, _ = env.step(int(result.policy[obs]))
            ret += discount * reward
            discount *= gamma
        returns.append(ret)
    stderr = np.std(returns) / np.sqrt(len(returns))
    assert abs(np.mean(returns) - result.V[0]) < 4 * stderr


def test_from_transitions_missing_entry_is_named():
    with pytest.raises(ConfigError, match=r"no outcomes for state 0, action 1"):
        MDP.from_transitions({0: {0: [(1.0, 0, 0.0, False)]}}, n_states=1, n_actions=2)


def test_policy_evaluation_from_gymnasium_counts_final_reward_once():
    # one step to the goal: the reward of the terminating step is kept, nothing follows
    table = {0: {0: [(1.0, 1, 5.0, True)]}, 1: {0: [(1.0, 1, 0.0, True)]}}
    mdp = MDP.from_transitions(table, n_states=2, n_actions=1, gamma=1.0)
    result = policy_evaluation(mdp, np.zeros(3, dtype=int))
    np.testing.assert_allclose(result.V, [5.0, 0.0, 0.0])


def test_from_transitions_next_state_out_of_range_is_named():
    with pytest.raises(ConfigError, match=r"state 0, action 0 names next state 1, outside 0..0"):
        MDP.from_transitions({0: {0: [(1.0, 1, 0.0, False)]}}, n_states=1, n_actions=1)


def test_from_transitions_probabilities_are_validated():
    with pytest.raises(ConfigError, match=r"P\[s=0, a=0, :\] sums to 0\.5"):
        MDP.from_transitions({0: {0: [(0.5, 0, 0.0, False)]}}, n_states=1, n_actions=1)

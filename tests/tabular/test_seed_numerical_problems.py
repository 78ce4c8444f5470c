"""The seed's twelve "Numerical Problems and Solutions", answered by the library itself."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium import spaces

from rlplaybook.core.agent import Transition
from rlplaybook.core.returns import discounted_return, reward_to_go
from rlplaybook.core.schedules import anneal
from rlplaybook.tabular import (
    MDP,
    QLearning,
    TabularConfig,
    bellman_optimality_backup,
    policy_evaluation,
    q_learning_update,
)
from rlplaybook.tabular.bandits import ActionValueEstimates, GaussianTestbed


def q_learning_step(q_sa, reward, next_q, alpha, gamma) -> float:
    """Run one real QLearning.observe on a 2-state table holding the problem's numbers."""
    agent = QLearning(
        TabularConfig(alpha=alpha, gamma=gamma), spaces.Discrete(2), spaces.Discrete(len(next_q)), 1, 0
    )
    agent.Q[0, 0] = q_sa
    agent.Q[1] = next_q
    agent.observe(
        Transition(
            np.array([0]),
            np.array([0]),
            np.array([reward]),
            np.array([1]),
            np.array([False]),
            np.array([False]),
        )
    )
    return float(agent.Q[0, 0])


def horizon_mdp(rewards_per_action: list[float], steps: int, gamma: float) -> MDP:
    """A chain of `steps` decisions then an absorbing end: returns over a fixed horizon."""
    S, A = steps + 1, len(rewards_per_action)
    P = np.zeros((S, A, S))
    P[np.arange(steps), :, np.arange(1, steps + 1)] = 1.0
    P[steps, :, steps] = 1.0
    R = np.zeros((S, A))
    R[:steps] = rewards_per_action
    terminal = np.zeros(S, dtype=bool)
    terminal[steps] = True
    return MDP(P, R, gamma, terminal=terminal)


def test_problem_1_q_learning_update():
    # Q = 5, r = 10, gamma = 0.9, max_a' Q(s', a') = 7, alpha = 0.1 -> target 16.3, new Q 6.13
    assert q_learning_step(5.0, 10.0, [7.0, 2.0], alpha=0.1, gamma=0.9) == pytest.approx(6.13)
    assert q_learning_update(5.0, 10.0, [7.0, 2.0], alpha=0.1, gamma=0.9) == pytest.approx(6.13)


def test_problem_2_discounted_reward_sum():
    assert discounted_return([3, 5, 2], 0.8) == pytest.approx(8.28)


def test_problem_3_expected_two_step_return_per_action():
    # each action pays its reward with some probability; two steps, gamma = 0.95
    table = {
        0: {
            0: [(0.7, 1, 8.0, False), (0.3, 1, 0.0, False)],
            1: [(0.5, 1, 12.0, False), (0.5, 1, 0.0, False)],
        },
        1: {0: [(0.7, 2, 8.0, True), (0.3, 2, 0.0, True)], 1: [(0.5, 2, 12.0, True), (0.5, 2, 0.0, True)]},
        2: {0: [(1.0, 2, 0.0, True)], 1: [(1.0, 2, 0.0, True)]},
    }
    mdp = MDP.from_transitions(table, n_states=3, n_actions=2, gamma=0.95)
    np.testing.assert_allclose(mdp.R[0], [5.6, 6.0])  # expected reward per step
    always_a = policy_evaluation(mdp, np.zeros(4, dtype=int)).V[0]
    always_b = policy_evaluation(mdp, np.ones(4, dtype=int)).V[0]
    assert always_a == pytest.approx(10.92) and always_b == pytest.approx(11.7)
    assert always_b > always_a  # action B offers the higher expected return


def test_problem_4_expected_reward_of_epsilon_greedy_over_10_actions():
    # exploit (reward 9) with probability 0.8, explore (reward 3) with 0.2, for 10 actions
    mdp = horizon_mdp([9.0, 3.0], steps=10, gamma=1.0)
    pi = np.tile([0.8, 0.2], (11, 1))
    result = policy_evaluation(mdp, pi)
    assert result.V[9] == pytest.approx(7.8)  # one action left: 0.8 * 9 + 0.2 * 3
    assert result.V[0] == pytest.approx(78.0)


def test_problem_5_epsilon_decay():
    # linear decay of 0.1 per episode from 1: after 5 of the 10 episodes to 0, epsilon is 0.5
    assert anneal("linear", 1.0, 0.0, progress=5 / 10) == pytest.approx(0.5)
    agent = QLearning(
        TabularConfig(epsilon=1.0, epsilon_final=0.0, epsilon_schedule="linear", epsilon_decay_steps=10),
        spaces.Discrete(1),
        spaces.Discrete(2),
        1,
        0,
    )
    agent.steps = 5
    assert agent.epsilon == pytest.approx(0.5)


def test_problem_6_bellman_backup_for_state_value():
    # r = 4, V(s') = 10, gamma = 0.85 -> 4 + 0.85 * 10 = 12.5
    P = np.zeros((2, 1, 2))
    P[:, 0, 1] = 1.0
    mdp = MDP(P, np.array([[4.0], [0.0]]), 0.85)
    backed_up = bellman_optimality_backup(mdp, np.array([0.0, 10.0]))
    assert backed_up[0] == pytest.approx(12.5)


def test_problem_7_cumulative_discounted_reward_over_4_steps():
    assert discounted_return([2, 4, 6, 8], 0.9) == pytest.approx(16.292)


def test_problem_8_q_learning_update_other_parameters():
    # Q = 7, r = 5, gamma = 0.95, max Q(s') = 10, alpha = 0.2 -> target 14.5, new Q 8.5
    assert q_learning_step(7.0, 5.0, [10.0, -3.0], alpha=0.2, gamma=0.95) == pytest.approx(8.5)


def test_problem_9_reward_to_go():
    assert reward_to_go([3, 6, 9], 0.8)[1] == pytest.approx(13.2)


def test_problem_10_expected_reward_of_a_probabilistic_move():
    # the move succeeds with 0.3 (reward 5), else goes astray with 0.7 (reward -1)
    table = {
        0: {0: [(0.3, 1, 5.0, True), (0.7, 2, -1.0, True)]},
        1: {0: [(1.0, 1, 0.0, True)]},
        2: {0: [(1.0, 2, 0.0, True)]},
    }
    mdp = MDP.from_transitions(table, n_states=3, n_actions=1, gamma=1.0)
    assert mdp.R[0, 0] == pytest.approx(0.8)
    assert policy_evaluation(mdp, np.zeros(4, dtype=int)).V[0] == pytest.approx(0.8)


def test_problem_11_bandit_total_and_average_reward():
    # three arms with mean rewards 4, 7, 10 (noise-free), each pulled 5 times
    testbed = GaussianTestbed(
        arms=3, runs=1, rng=np.random.default_rng(0), q_star=[[4.0, 7.0, 10.0]], reward_std=0.0
    )
    estimates = ActionValueEstimates(runs=1, arms=3)
    rewards = []
    for arm in np.repeat([0, 1, 2], 5):
        reward = testbed.pull(np.array([arm]))
        estimates.update(np.array([arm]), reward)
        rewards.append(float(reward[0]))
    assert sum(rewards) == pytest.approx(105.0)
    assert np.mean(rewards) == pytest.approx(7.0)
    np.testing.assert_allclose(estimates.Q[0], [4.0, 7.0, 10.0])


def test_problem_12_discounted_sum_and_relative_weights():
    assert discounted_return([1, 2, 3, 4, 5], 0.9) == pytest.approx(11.4265)
    # weight of a reward = its discounted value per unit: first 1, last 0.9^4
    assert discounted_return([1, 0, 0, 0, 0], 0.9) == pytest.approx(1.0)
    assert discounted_return([0, 0, 0, 0, 1], 0.9) == pytest.approx(0.6561)

"""Exact checks of potential-based shaping on tabular MDPs with value iteration.

Derived in rlplaybook/shaping/mdp.py: Q'*(s, a) = Q*(s, a) - Phi(s) with Phi(terminal) = 0,
so every shaped-optimal action is optimal in the original MDP."""

from __future__ import annotations

import numpy as np
import pytest

from rlplaybook.core.errors import ConfigError
from rlplaybook.envs.gridworld import GridWorldEnv
from rlplaybook.shaping.mdp import add_bonus, shape_mdp, shaping_rewards, with_rewards
from rlplaybook.shaping.potentials import grid_distance_table
from rlplaybook.tabular.dp import policy_evaluation, value_iteration
from rlplaybook.tabular.mdp import MDP, random_mdp

TOL = 1e-10


def slippery_grid(gamma=0.95):
    env = GridWorldEnv(size=(5, 6), goals=[[4, 5, 1.0], [0, 5, -1.0]], step_reward=-0.02, slip=0.2,
                       walls=[[2, 2], [3, 2]])
    return env, MDP.from_gymnasium(env, gamma=gamma)


def assert_shaped_optimum_is_optimal(mdp, phi):
    plain = value_iteration(mdp, tol=TOL)
    shaped = value_iteration(shape_mdp(mdp, phi), tol=TOL)
    phi0 = np.where(mdp.terminal, 0.0, phi)
    np.testing.assert_allclose(shaped.Q, plain.Q - phi0[:, None], atol=1e-7)
    np.testing.assert_allclose(shaped.V, plain.V - phi0, atol=1e-7)
    # the shaped greedy policy is optimal in the original MDP (robust to ties)
    chosen = plain.Q[np.arange(mdp.n_states), shaped.policy]
    np.testing.assert_allclose(chosen, plain.V, atol=1e-7)
    return plain, shaped


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_potential_on_random_mdp(seed):
    mdp = random_mdp(60, n_actions=4, gamma=0.9, seed=seed)
    phi = np.random.default_rng(seed).normal(0, 5.0, mdp.n_states)
    plain, shaped = assert_shaped_optimum_is_optimal(mdp, phi)
    assert (shaped.policy == plain.policy).all()  # continuous random rewards: no ties
    assert np.abs(shaped.Q - plain.Q).max() > 1.0  # the values did move: not a vacuous check


@pytest.mark.parametrize("gamma", [0.9, 0.99, 1.0])
def test_distance_and_random_potentials_on_slippery_grid(gamma):
    env, mdp = slippery_grid(gamma)
    dist = np.append(grid_distance_table(env.rows, env.cols, [(4, 5)]), 7.0)  # sink entry forced to 0
    assert_shaped_optimum_is_optimal(mdp, 0.3 * dist)
    rng = np.random.default_rng(3)
    assert_shaped_optimum_is_optimal(mdp, rng.normal(0, 2.0, mdp.n_states))


def test_shaping_term_telescopes_along_a_deterministic_path():
    env = GridWorldEnv(size=(3, 3))
    mdp = MDP.from_gymnasium(env, gamma=1.0)
    phi = np.append(grid_distance_table(3, 3, [(2, 2)]), 0.0)
    F = shaping_rewards(mdp, phi)
    path = [(0, 1), (1, 1), (4, 2), (7, 1)]  # right, down, down, right -> goal (sink)
    total = sum(F[s, a] for s, a in path)
    assert total == pytest.approx(0.0 - phi[0])  # gamma = 1: sum = Phi(terminal) - Phi(s0)


def test_nonzero_terminal_potential_moves_the_optimum():
    # A 3-cell corridor: walking right into the goal (reward 1) is optimal.
    env = GridWorldEnv(size=(1, 3), goals=[[0, 2, 1.0]])
    mdp = MDP.from_gymnasium(env, gamma=0.9)
    plain = value_iteration(mdp, tol=TOL)
    phi = np.zeros(mdp.n_states)
    phi[mdp.sink_state] = -20.0  # wrong: potential on the terminal state kept in the reward
    expected_next = (mdp.transition_matrix @ phi).reshape(mdp.n_states, mdp.n_actions)
    R = mdp.R + mdp.gamma * expected_next - phi[:, None]
    R[mdp.terminal] = 0.0
    broken = value_iteration(with_rewards(mdp, R), tol=TOL)
    assert plain.policy[1] == 1  # go right into the goal
    # the broken shaping's optimum never enters the goal: worth 0 instead of 1 in the true MDP
    assert policy_evaluation(mdp, broken.policy).V[1] == pytest.approx(0.0, abs=1e-9)
    # the same potential through shape_mdp (terminal zeroed) keeps the optimum
    assert_shaped_optimum_is_optimal(mdp, phi)


def test_non_potential_bonus_changes_the_optimal_policy():
    # "+0.1 for bumping into a wall" cannot be written as gamma Phi(s') - Phi(s): looping
    # on it forever (0.1 / (1 - gamma) = 10) beats the goal's reward of 1.
    det_env = GridWorldEnv(size=(5, 6), goals=[[4, 5, 1.0]], walls=[[2, 2], [3, 2]])
    mdp = MDP.from_gymnasium(det_env, gamma=0.99)
    S, A = mdp.n_states, mdp.n_actions
    stay = np.asarray(mdp.transition_matrix[np.arange(S * A), np.repeat(np.arange(S), A)]).reshape(S, A)
    bonus = 0.1 * (stay == 1.0)
    plain = value_iteration(mdp, tol=TOL)
    bonused = value_iteration(add_bonus(mdp, bonus), tol=TOL)
    assert plain.V[0] > 0.9
    assert policy_evaluation(mdp, bonused.policy).V[0] == pytest.approx(0.0, abs=1e-9)
    lost = plain.V - plain.Q[np.arange(S), bonused.policy]
    assert (lost[~mdp.terminal] > 1e-3).sum() >= 10  # most states now prefer the wall


def test_bad_potential_shapes_are_config_errors():
    mdp = random_mdp(5, 2, seed=0)
    with pytest.raises(ConfigError, match=r"potential has shape \(4,\); expected \[5\]"):
        shape_mdp(mdp, np.zeros(4))
    with pytest.raises(ConfigError, match="NaN or inf"):
        shape_mdp(mdp, np.full(5, np.nan))
    with pytest.raises(ConfigError, match=r"bonus has shape"):
        add_bonus(mdp, np.zeros((5, 3)))

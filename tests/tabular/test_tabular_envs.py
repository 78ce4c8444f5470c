"""GridWorld and Chain: gymnasium's env checker, and P agreeing with step()."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from rlplaybook.core.errors import ConfigError
from rlplaybook.envs.chain import ChainEnv
from rlplaybook.envs.gridworld import GridWorldEnv
from rlplaybook.tabular import MDP, value_iteration

ENVS = {
    "grid-default": lambda: GridWorldEnv(),
    "grid-slippery": lambda: GridWorldEnv(
        size=(3, 5),
        slip=0.3,
        walls=[(1, 1)],
        goals=[[2, 4, 1.0], [0, 4, -1.0]],
        step_reward=-0.1,
        render_mode="ansi",
    ),
    "chain": lambda: ChainEnv(),
    "chain-slip-terminal": lambda: ChainEnv(
        n_states=7, start=3, slip=0.2, terminal_ends=True, render_mode="ansi"
    ),
}


@pytest.mark.parametrize("name", sorted(ENVS))
def test_passes_gymnasium_env_checker(name):
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*not having a spec.*")
        check_env(ENVS[name]())


@pytest.mark.parametrize("name", ["grid-slippery", "chain-slip-terminal"])
def test_step_samples_from_P(name):
    env = ENVS[name]()
    env.reset(seed=0)
    state = env.s
    for action in range(env.action_space.n):
        counts: dict[tuple, int] = {}
        for _ in range(4000):
            env.s = state
            nxt, reward, terminated, truncated, _ = env.step(action)
            key = (nxt, reward, terminated)
            counts[key] = counts.get(key, 0) + 1
        expected = {(s2, r, d): p for p, s2, r, d in env.P[state][action]}
        assert set(counts) == set(expected)
        for key, p in expected.items():
            assert counts[key] / 4000 == pytest.approx(p, abs=0.03)


def test_slip_probability_of_intended_move():
    env = GridWorldEnv(size=(3, 3), slip=0.4, goals={(2, 2): 1.0})
    center = 4
    outcomes = {s2: p for p, s2, _, _ in env.P[center][1]}  # right
    assert outcomes[5] == pytest.approx(1 - 0.4 + 0.4 / 4)
    assert sum(outcomes.values()) == pytest.approx(1.0)


def test_gridworld_values_from_model():
    env = GridWorldEnv(size=(4, 4), step_reward=-1.0, goals={(3, 3): 0.0})
    result = value_iteration(MDP.from_gymnasium(env, gamma=1.0))
    # undiscounted shortest path: V(r, c) = -(distance to the goal), the last step included
    rows, cols = np.divmod(np.arange(16), 4)
    np.testing.assert_allclose(result.V[:16], -((3 - rows) + (3 - cols)))


def test_walls_block_and_render():
    env = GridWorldEnv(size=(2, 3), walls=[(0, 1)], goals={(1, 2): 1.0}, render_mode="ansi")
    env.reset(seed=0)
    obs, *_ = env.step(1)  # right into the wall: stay
    assert obs == 0
    assert env.render().splitlines()[0] == "A # ."


def test_chain_rewards():
    env = ChainEnv(n_states=4, start=1, small_reward=0.1, large_reward=2.0)
    env.reset(seed=0)
    assert env.step(0)[:3] == (0, 0.1, False)  # left end pays the small reward
    assert env.step(0)[1] == 0.1  # staying there keeps paying it
    for _ in range(2):
        env.step(1)
    assert env.step(1)[:3] == (3, 2.0, False)


def test_chain_optimal_policy_goes_right():
    result = value_iteration(MDP.from_gymnasium(ChainEnv(n_states=10, slip=0.1), gamma=0.99))
    assert (result.policy[:10] == 1).all()


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(size=(1, 1)), r"size = \(1, 1\); need at least 2 cells"),
        (dict(start=(5, 0)), r"start = \(5, 0\) is outside the 4x4 grid"),
        (dict(walls=[(0, 0)]), r"start = \(0, 0\) is a wall or goal cell"),
        (dict(slip=1.5), r"slip = 1.5 is outside the allowed range \[0, 1\]"),
        (dict(goals={}), r"goals is empty"),
    ],
)
def test_gridworld_errors_name_the_bad_value(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        GridWorldEnv(**kwargs)


def test_chain_errors_name_the_bad_value():
    with pytest.raises(ConfigError, match=r"n_states = 2; the chain needs at least 3 states"):
        ChainEnv(n_states=2)
    with pytest.raises(ConfigError, match=r"start = 0 is outside 1..5 \(the ends are terminal\)"):
        ChainEnv(n_states=7, start=0, terminal_ends=True)

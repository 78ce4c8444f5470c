"""Deep sea's `obs_noise` option: continuous observations that still name the cell."""

from __future__ import annotations

import numpy as np
import pytest

from rlplaybook.core.errors import ConfigError
from rlplaybook.envs.deepsea import DeepSeaEnv
from rlplaybook.explore.bonuses import CountBonus, SimHashBonus


def rollout(env: DeepSeaEnv, steps: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(observations, cell index) over episodes of random actions."""
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    observations, cells = [obs], [env.row * env.size + env.col]
    for _ in range(steps):
        obs, _, terminated, _, _ = env.step(int(rng.integers(2)))
        if terminated:
            obs, _ = env.reset()
        observations.append(obs)
        cells.append(env.row * env.size + env.col)
    return np.stack(observations), np.asarray(cells)


def test_default_observation_is_still_the_exact_one_hot():
    env = DeepSeaEnv(size=5)
    obs, cells = rollout(env, 50)
    assert env.observation_space.low.min() == 0.0 and env.observation_space.high.max() == 1.0
    np.testing.assert_array_equal(obs, np.eye(25, dtype=np.float32)[cells])


def test_noisy_observation_is_continuous_and_still_names_the_cell():
    env = DeepSeaEnv(size=5, obs_noise=0.01)
    obs, cells = rollout(env, 200)
    assert env.observation_space.contains(obs[0])
    assert len(np.unique(obs, axis=0)) == len(obs)  # no observation repeats
    np.testing.assert_array_equal(obs.argmax(axis=1), cells)
    assert 0.005 < np.std(obs - np.eye(25, dtype=np.float32)[cells]) < 0.015


def test_simhash_counts_noisy_visits_of_a_cell_where_exact_counts_do_not():
    env = DeepSeaEnv(size=14, obs_noise=0.01)
    obs, cells = rollout(env, 2000)
    exact = CountBonus(env.observation_space, seed=0).reward(None, None, obs)
    simhash = SimHashBonus(env.observation_space, seed=0, bits=16)
    codes, hashed = simhash.keys(obs), simhash.reward(None, None, obs)
    start = cells == 0  # the start cell: visited once per episode, 154 times here
    assert start.sum() > 100
    assert np.all(exact == 1.0)  # every noisy observation is new to an exact count
    # the noise flips a few low-margin bits, so a cell spreads over some codes (19 here), but
    # most visits land in its main ones: the hash has seen it many times
    assert len(np.unique(codes[start])) < 0.25 * start.sum()
    assert np.median(hashed[start][-20:]) < 0.35


def test_negative_obs_noise_is_a_config_error():
    with pytest.raises(ConfigError, match="obs_noise = -0.1"):
        DeepSeaEnv(obs_noise=-0.1)

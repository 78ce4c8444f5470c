"""Probe envs (one skill each), their registration and pass criteria; FrameStack wrapper."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.utils.env_checker import check_env

from rlplaybook.core.errors import EnvError
from rlplaybook.envs.probes import (
    PROBES,
    judge_probe,
    probe_criterion,
    probe_env_id,
    register_probes,
)
from rlplaybook.envs.wrappers import FrameStack, channel_axis, is_image_space

KINDS = ["Constant", "ObsReward", "TwoStep", "ActionReward", "ObsActionReward"]


def test_every_probe_has_both_versions():
    assert set(PROBES) == set(KINDS) | {k + "Continuous" for k in KINDS}


@pytest.mark.parametrize("name", sorted(PROBES))
def test_probe_passes_gymnasium_env_checker(name):
    spec = PROBES[name]
    env = spec.env_class(**spec.kwargs)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a checker warning is a failure too
        check_env(env, skip_render_check=True)
    assert env.observation_space.dtype == np.float32
    expected = spaces.Box if name.endswith("Continuous") else spaces.Discrete
    assert isinstance(env.action_space, expected)


def test_register_probes_is_idempotent_and_ids_make_envs():
    register_probes()
    register_probes()
    for name in PROBES:
        env = gym.make(probe_env_id(name))
        obs, _ = env.reset(seed=0)
        assert env.observation_space.contains(obs)
    assert "rlplaybook/ProbeConstant-v0" in gym.registry
    assert "rlplaybook/ProbeObsActionRewardContinuous-v0" in gym.registry


def run_episode(env, policy, seed):
    obs, _ = env.reset(seed=seed)
    total, steps, observations = 0.0, 0, [obs]
    while True:
        obs, reward, terminated, truncated, _ = env.step(policy(obs))
        total += reward
        steps += 1
        if terminated or truncated:
            assert terminated and not truncated  # probes end by termination only
            return total, steps, observations
        observations.append(obs)


@pytest.mark.parametrize("continuous", [False, True])
def test_rewards_isolate_the_intended_skill(continuous):
    make = {k: PROBES[k + ("Continuous" if continuous else "")] for k in KINDS}
    envs = {k: s.env_class(**s.kwargs) for k, s in make.items()}
    good = (lambda obs: np.array([0.5 * np.sign(obs[0])], np.float32)) if continuous else (
        lambda obs: int(obs[0] > 0))
    fixed = (lambda obs: np.array([0.5], np.float32)) if continuous else (lambda obs: 1)
    wrong = (lambda obs: np.array([-0.5], np.float32)) if continuous else (lambda obs: 0)
    for seed in range(20):
        # Constant: +1 whatever the action, one step, obs 0
        total, steps, obs = run_episode(envs["Constant"], wrong, seed)
        assert (total, steps) == (1.0, 1) and obs[0][0] == 0.0
        # ObsReward: reward equals the random obs
        total, _, obs = run_episode(envs["ObsReward"], wrong, seed)
        assert total == obs[0][0] and obs[0][0] in (-1.0, 1.0)
        # TwoStep: the cue is kept, the reward arrives at the end of step 2 only
        env = envs["TwoStep"]
        first, _ = env.reset(seed=seed)
        second, r1, term1, _, _ = env.step(env.action_space.sample())
        _, r2, term2, _, _ = env.step(env.action_space.sample())
        assert (r1, term1, term2) == (0.0, False, True)
        assert r2 == first[0] and second.tolist() == [first[0], 1.0] and first[1] == 0.0
        # ActionReward: the right action earns 1, the other less
        assert run_episode(envs["ActionReward"], fixed, seed)[0] == pytest.approx(1.0)
        assert run_episode(envs["ActionReward"], wrong, seed)[0] <= 0.0
        # ObsActionReward: only the obs-conditioned action earns 1
        assert run_episode(envs["ObsActionReward"], good, seed)[0] == pytest.approx(1.0)
    # ...and an obs-blind action fails about half the time
    blind = [run_episode(envs["ObsActionReward"], fixed, s)[0] for s in range(40)]
    assert 0.2 < np.mean(np.isclose(blind, 1.0)) < 0.8


def test_continuous_reward_is_smooth_towards_the_target():
    env = PROBES["ActionRewardContinuous"].env_class(continuous=True)
    rewards = []
    for a in (-1.0, 0.0, 0.25, 0.5, 0.75):
        env.reset(seed=0)
        rewards.append(env.step(np.array([a], np.float32))[1])
    assert rewards == sorted(rewards[:4]) + [rewards[4]] and rewards[3] == 1.0
    assert rewards[4] == pytest.approx(rewards[2])


def test_probe_criteria_and_judging():
    gamma = 0.9
    two_step = probe_criterion("TwoStep", gamma)
    assert dict(two_step.value_targets)[(1.0, 0.0)] == pytest.approx(gamma)
    assert two_step.min_return is None  # every policy earns the same: judged by V
    assert probe_criterion("rlplaybook/ProbeActionRewardContinuous-v0").optimal_return == 1.0
    ok, _ = judge_probe("ActionReward", 1.0)
    bad, msg = judge_probe("ActionReward", 0.5)
    assert ok and not bad and "0.500" in msg
    values = {(1.0, 1.0): 1.0, (-1.0, 1.0): -1.0, (1.0, 0.0): 0.9, (-1.0, 0.0): -0.9}
    assert judge_probe("TwoStepContinuous", 0.0, values, gamma)[0]
    failed, msg = judge_probe("TwoStep", 0.0, {**values, (1.0, 0.0): 1.0}, gamma=0.5)
    assert not failed and "V(1.0, 0.0)" in msg
    assert not judge_probe("Constant", 1.0)[0]  # a value probe needs V estimates
    assert judge_probe("Constant", 1.0, {(0.0,): 0.97})[0]
    with pytest.raises(EnvError, match="did you mean 'TwoStep'"):
        probe_criterion("TwoStepp")


# ---- FrameStack (envs/wrappers.py) ------------------------------------------------------


class CountingEnv(gym.Env):
    """Observation t (as a vector or an image) at step t."""

    def __init__(self, shape, dtype=np.float32):
        self.observation_space = spaces.Box(0, 255, shape, dtype)
        self.action_space = spaces.Discrete(1)
        self.t = 0

    def obs(self):
        return np.full(self.observation_space.shape, self.t, self.observation_space.dtype)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self.obs(), {}

    def step(self, action):
        self.t += 1
        return self.obs(), 0.0, False, False, {}


def test_frame_stack_vectors_oldest_first_and_returns_independent_arrays():
    env = FrameStack(CountingEnv((2,)), 3)
    assert env.observation_space.shape == (6,)
    first, _ = env.reset()
    assert first.tolist() == [0] * 6
    kept = [env.step(0)[0] for _ in range(3)]
    assert kept[0].tolist() == [0, 0, 0, 0, 1, 1]
    assert kept[2].tolist() == [1, 1, 2, 2, 3, 3]
    assert first.tolist() == [0] * 6  # earlier observations did not change under us
    env.reset()
    assert env.step(0)[0].tolist() == [0, 0, 0, 0, 1, 1]


@pytest.mark.parametrize("shape, axis", [((2, 5, 5), 0), ((5, 5, 3), -1)])
def test_frame_stack_images_along_channels(shape, axis):
    env = FrameStack(CountingEnv(shape, np.uint8), 4)
    stacked_shape = list(shape)
    stacked_shape[axis] *= 4
    assert env.observation_space.shape == tuple(stacked_shape)
    assert is_image_space(env.observation_space)
    env.reset()
    for _ in range(5):
        obs = env.step(0)[0]
    channels = np.moveaxis(obs, axis, 0)[:, 0, 0]
    assert channels.tolist() == sum(([t] * shape[axis] for t in (2, 3, 4, 5)), [])
    assert obs.dtype == np.uint8 and env.observation_space.contains(obs)


def test_channel_axis_guess():
    assert channel_axis((4, 84, 84)) == 0
    assert channel_axis((84, 84, 3)) == -1
    assert channel_axis((7, 7, 3)) == -1
    assert channel_axis((64, 64, 9)) == -1  # three stacked RGB frames
    assert channel_axis((64, 64, 1)) == -1
    assert channel_axis((9, 64, 64)) == 0
    assert channel_axis((3, 7, 7)) == 0
    assert not is_image_space(spaces.Box(0, 1, (84, 84, 3), np.float32))

"""PixelPendulum: gymnasium's checker, Pendulum-v1's dynamics and rewards behind the frames,
the pole drawn where the angle says, the registered id and its one-line errors."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from rlplaybook.core.errors import EnvError
from rlplaybook.envs.make import make_env, make_vec_env
from rlplaybook.envs.pixel_pendulum import PixelPendulumEnv


def test_passes_gymnasium_env_checker_with_a_grey_uint8_frame():
    env = PixelPendulumEnv()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a checker warning is a failure, but Pendulum's [-2, 2] torque
        warnings.filterwarnings("ignore", message=".*symmetric and normalized space")
        check_env(env, skip_render_check=True)
    assert env.observation_space.shape == (64, 64, 1) and env.observation_space.dtype == np.uint8
    assert env.action_space == gym.make("Pendulum-v1").action_space


def test_rewards_and_angles_are_pendulum_v1s_on_the_same_seed_and_actions():
    pixels, states = PixelPendulumEnv(size=16), gym.make("Pendulum-v1").unwrapped
    pixels.reset(seed=7)
    states.reset(seed=7)
    rng = np.random.default_rng(0)
    for _ in range(100):
        action = rng.uniform(-2.0, 2.0, size=1).astype(np.float32)
        _, reward, terminated, truncated, _ = pixels.step(action)
        _, expected, *_ = states.step(action)
        assert reward == pytest.approx(expected, rel=1e-5, abs=1e-6) and not (terminated or truncated)
        assert np.cos(pixels.theta) == pytest.approx(np.cos(states.state[0]), abs=1e-6)


def test_the_pole_points_up_at_theta_zero_and_sideways_at_a_quarter_turn():
    env = PixelPendulumEnv(size=32)
    up, right = env.render_frame(0.0)[..., 0], env.render_frame(np.pi / 2)[..., 0]
    rows, cols = np.nonzero(up > 128)
    assert rows.mean() < 10 and abs(cols.mean() - 15.5) < 0.6  # above the centre, on the axis
    rows, cols = np.nonzero(right > 128)
    assert cols.mean() > 21 and abs(rows.mean() - 15.5) < 0.6
    assert not np.array_equal(env.render_frame(0.02), env.render_frame(0.0))  # sub-pixel angles show
    a, _ = env.reset(seed=3)
    b, _ = PixelPendulumEnv(size=32).reset(seed=3)
    np.testing.assert_array_equal(a, b)
    rgb = PixelPendulumEnv(size=32, render_mode="rgb_array")
    rgb.reset(seed=0)
    assert rgb.render().shape == (32, 32, 3)


def test_registered_with_a_200_step_limit_and_stacks_into_channels():
    env = make_env("rlplaybook/PixelPendulum-v0", env_kwargs={"size": 16})
    env.reset(seed=0)
    steps, truncated = 0, False
    while not truncated:
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        assert not terminated
        steps += 1
    assert steps == 200
    envs = make_vec_env("rlplaybook/PixelPendulum-v0", 2, env_kwargs={"size": 16}, frame_stack=3)
    obs, _ = envs.reset(seed=0)
    assert obs.shape == (2, 16, 16, 3)
    envs.close()


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"size": 4}, "size must be in \\[8, 256\\] pixels, got 4"),
    ({"pole_radius": 0.0}, "pole_radius must be in \\(0, 0.5\\], got 0.0"),
])
def test_bad_constructor_arguments_are_env_errors_naming_the_value(kwargs, message):
    with pytest.raises(EnvError, match=f"PixelPendulum {message}"):
        make_env("rlplaybook/PixelPendulum-v0", env_kwargs=kwargs)
    with pytest.raises(EnvError, match="PixelPendulum render_mode must be None or 'rgb_array', got 'human'"):
        PixelPendulumEnv(render_mode="human")

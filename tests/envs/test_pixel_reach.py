"""PixelReach: gymnasium's checker, deterministic numpy rendering, the reward and the
registered id."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from rlplaybook.core.errors import EnvError
from rlplaybook.envs.make import make_env, make_vec_env
from rlplaybook.envs.pixel_reach import PixelReachEnv


def test_passes_gymnasium_env_checker():
    env = PixelReachEnv()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a checker warning is a failure too
        check_env(env, skip_render_check=True)
    assert env.observation_space.shape == (32, 32, 3) and env.observation_space.dtype == np.uint8


def test_rendering_is_deterministic_and_shows_both_discs_where_they_are():
    env = PixelReachEnv(size=32)
    a, _ = env.reset(seed=3)
    b, _ = PixelReachEnv(size=32).reset(seed=3)
    np.testing.assert_array_equal(a, b)
    frame = env.render_frame(np.array([-0.5, 0.5]), np.array([0.5, -0.5]))
    np.testing.assert_array_equal(frame, env.render_frame(np.array([-0.5, 0.5]), np.array([0.5, -0.5])))
    red_rows, red_cols = np.nonzero(frame[..., 0] > 128)
    green_rows, green_cols = np.nonzero(frame[..., 1] > 128)
    # (-0.5, 0.5) is the upper-left quadrant, row 0 being the top; pixel centre 8 = -0.5
    assert abs(red_rows.mean() - 7.5) < 0.6 and abs(red_cols.mean() - 7.5) < 0.6
    assert abs(green_rows.mean() - 23.5) < 0.6 and abs(green_cols.mean() - 23.5) < 0.6
    assert frame[..., 2].max() == 0
    # a sub-pixel move changes the anti-aliased rim
    moved = env.render_frame(np.array([-0.5 + 0.02, 0.5]), np.array([0.5, -0.5]))
    assert not np.array_equal(frame[..., 0], moved[..., 0])


def test_reward_is_minus_the_distance_after_the_move_and_success_within_the_radius():
    env = PixelReachEnv(speed=0.1, goal_radius=0.1)
    env.reset(seed=0)
    env.position, env.goal = np.array([0.0, 0.0]), np.array([0.3, 0.4])
    _, reward, terminated, truncated, info = env.step(np.array([1.0, 1.0], np.float32))
    np.testing.assert_allclose(env.position, [0.1, 0.1])
    assert reward == pytest.approx(-np.hypot(0.2, 0.3))
    assert not terminated and not truncated and not info["is_success"]
    env.position = np.array([0.3, 0.35])
    _, reward, _, _, info = env.step(np.array([0.0, 0.0], np.float32))
    assert reward == pytest.approx(-0.05) and info["is_success"]
    # actions are clipped to [-1, 1] and the mass to the arena
    env.position = np.array([0.95, 0.0])
    env.step(np.array([5.0, 0.0], np.float32))
    np.testing.assert_allclose(env.position, [1.0, 0.0])


def test_registered_with_a_50_step_limit_and_vectorises():
    env = make_env("rlplaybook/PixelReach-v0")
    env.reset(seed=0)
    steps = 0
    truncated = False
    while not truncated:
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        assert not terminated
        steps += 1
    assert steps == 50
    envs = make_vec_env("rlplaybook/PixelReach-v0", 2)
    obs, _ = envs.reset(seed=0)
    assert obs.shape == (2, 32, 32, 3)
    envs.close()


@pytest.mark.parametrize(("kwargs", "bad"), [({"size": 4}, "4"), ({"speed": 0.0}, "0.0"),
                                             ({"goal_radius": -1.0}, "-1.0")])
def test_bad_constructor_arguments_are_env_errors_naming_the_value(kwargs, bad):
    with pytest.raises(EnvError, match=f"PixelReach .* must be .*got {bad}"):
        make_env("rlplaybook/PixelReach-v0", env_kwargs=kwargs)
    with pytest.raises(EnvError, match="render_mode must be None or 'rgb_array', got 'human'"):
        PixelReachEnv(render_mode="human")

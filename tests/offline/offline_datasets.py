"""Pendulum-v1 datasets for the offline tests, written once per test module into a temporary
Minari root (MINARI_DATASETS_PATH), from a hand-written controller rather than a trained
agent, so no test pays for online training.

The controller (`pendulum_controller`): energy pumping towards the upright energy, then a PD
law near the top. Pendulum-v1's dynamics are theta'' = 15 sin(theta) + 3u (g = 10, m = l = 1),
so E = theta'^2 / 2 + 15 cos(theta) is conserved at u = 0, dE/dt = 3 u theta', and upright at
rest is E = 15. Greedy it scores about -184 over 20 episodes (SAC's usual: about -150)."""

from __future__ import annotations

from collections.abc import Callable, Iterator

import numpy as np
import pytest
from gymnasium import spaces

from rlplaybook.envs.make import make_env
from rlplaybook.offline.collect import record_episodes
from rlplaybook.offline.datasets import write_dataset

PENDULUM = "Pendulum-v1"
EXPERT, MIXED, RANDOM = "test/pendulum-expert-v0", "test/pendulum-mixed-v0", "test/pendulum-random-v0"


def pendulum_controller(obs: np.ndarray) -> np.ndarray:
    cos, sin, speed = obs
    if cos > 0.85:  # near the top: PD on the angle
        torque = -(12.0 * np.arctan2(sin, cos) + 2.5 * speed)
    else:  # pump energy: dE/dt = 3 u theta'
        torque = 0.5 * (15.0 - (0.5 * speed**2 + 15.0 * cos)) * speed
    return np.array([np.clip(torque, -2.0, 2.0)], dtype=np.float32)


def write(dataset_id, episodes, env) -> None:
    write_dataset(
        dataset_id,
        episodes,
        PENDULUM,
        env.observation_space,
        env.action_space,
        "heuristic",
        "tests/offline/conftest.py",
    )


def build_datasets(expert_episodes: int = 20, noise: float = 0.2) -> None:
    """expert: the controller with Gaussian noise (noise x the half-range); mixed: half of
    those episodes and as many of uniformly random actions (medium-expert style); random."""
    env = make_env(PENDULUM)
    try:
        expert = record_episodes(env, pendulum_controller, expert_episodes, seed=1000, noise=noise)
        space = env.action_space
        assert isinstance(space, spaces.Box)
        rng = np.random.default_rng(7)
        uniform = lambda _obs: rng.uniform(space.low, space.high).astype(np.float32)  # noqa: E731
        random = record_episodes(env, uniform, expert_episodes // 2, seed=2000)
        write(EXPERT, expert, env)
        write(MIXED, expert[: expert_episodes // 2] + random, env)
        write(RANDOM, random, env)
    finally:
        env.close()


def write_raw(
    dataset_id: str, episodes, observation_space, action_space, env_id: str | None = PENDULUM
) -> None:
    """A dataset written by Minari itself, with none of our checks: what a foreign tool might
    leave in the root (for the load-time checks)."""
    import warnings

    import minari
    from minari.data_collector import EpisodeBuffer

    buffers = [
        EpisodeBuffer(
            id=i,
            observations=np.asarray(ep.observations),
            actions=np.asarray(ep.actions),
            rewards=list(map(float, ep.rewards)),
            terminations=list(map(bool, ep.terminations)),
            truncations=list(map(bool, ep.truncations)),
            infos={},
        )
        for i, ep in enumerate(episodes)
    ]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        minari.create_dataset_from_buffers(
            dataset_id,
            buffers,
            env=env_id,
            observation_space=observation_space,
            action_space=action_space,
            algorithm_name="raw",
            author="tests",
            code_permalink="tests",
            description="raw",
        )


CARTPOLE = "CartPole-v1"
CARTPOLE_EXPERT = "test/cartpole-expert-v0"


def cartpole_controller(obs: np.ndarray) -> np.int64:
    """Push towards where the pole is falling (angle, its rate, a little of the cart's drift):
    500 on every seed tried."""
    x, speed, angle, spin = obs
    return np.int64(angle + 0.5 * spin + 0.01 * x + 0.1 * speed > 0)


def build_cartpole_datasets(episodes: int = 10) -> None:
    """expert: `episodes` noise-free episodes of the controller (each 500 steps, truncated):
    one action per state, none of the other, and no terminal state."""
    env = make_env(CARTPOLE)
    try:
        expert = record_episodes(env, cartpole_controller, episodes, seed=1000)
        write_dataset(CARTPOLE_EXPERT, expert, CARTPOLE, env.observation_space, env.action_space,
                      "heuristic", "tests/offline/offline_datasets.py")
    finally:
        env.close()


def dataset_root(tmp_path_factory, *builders: Callable[[], None]) -> Iterator:
    """A module fixture's body: a fresh Minari root, MINARI_DATASETS_PATH pointing at it while
    the module runs, the datasets `builders` write in it."""
    root = tmp_path_factory.mktemp("minari")
    mp = pytest.MonkeyPatch()
    mp.setenv("MINARI_DATASETS_PATH", str(root))
    for build in builders:
        build()
    yield root
    mp.undo()

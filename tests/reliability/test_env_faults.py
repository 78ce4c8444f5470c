"""A failing env: an exception inside a sync or async worker is reported with the env
index, its step and the original error; a worker process that dies or hangs stops the run
with a clear EnvError (bounded by step_timeout), never a hang."""

import os
import time

import gymnasium as gym
import pytest
from gymnasium.envs.classic_control import CartPoleEnv

from rlplaybook.core.errors import EnvError
from rlplaybook.experiment import run


class FaultyCartPole(CartPoleEnv):
    """Env `index` of the vector env misbehaves at its step `at`: raise, exit or hang."""

    def __init__(self, fault="raise", at=30, index=1):
        super().__init__()
        self.fault, self.at, self.index, self.t = fault, at, index, 0
        self.me = None

    def reset(self, **kwargs):
        if self.me is None:  # which slot am I? the seed says: seed + i
            self.me = (kwargs.get("seed") or 0) - 11
        return super().reset(**kwargs)

    def step(self, action):
        self.t += 1
        if self.me == self.index and self.t == self.at:
            if self.fault == "raise":
                raise ValueError("simulated physics blow-up")
            if self.fault == "exit":
                os._exit(3)
            if self.fault == "hang":
                time.sleep(60)
        return super().step(action)


gym.register("reliability/FaultyCartPole-v0", entry_point=FaultyCartPole, max_episode_steps=200)


def train(tmp_path, vectorization, **env_kwargs):
    spec = run.resolve("ppo", "reliability/FaultyCartPole-v0",
                       sets={"tensorboard": False, "progress": "off", "n_envs": 3, "n_steps": 16,
                             "vectorization": vectorization, "step_timeout": 3.0,
                             "env_kwargs": env_kwargs},
                       flags={"seed": 11, "total_steps": 3_000})
    return run.train(spec, str(tmp_path / "run"), console=False)


@pytest.mark.parametrize("vectorization", ["sync", "async"])
def test_an_exception_in_an_env_names_the_env_its_step_and_the_error(vectorization, tmp_path):
    with pytest.raises(EnvError) as err:
        train(tmp_path, vectorization, fault="raise", at=30, index=1)
    message = str(err.value)
    assert "env 1 (reliability/FaultyCartPole-v0) failed in step 30" in message
    assert "ValueError: simulated physics blow-up" in message
    assert "trainer step 87" in message  # 29 good vector steps x 3 envs before it


@pytest.mark.parametrize("fault,expected", [
    ("exit", r"worker process died: env 2 \(exit code 3\)"),
    ("hang", r"no answer within step_timeout=3.0s"),
])
def test_a_dead_or_hung_async_worker_stops_the_run_with_a_clear_error(fault, expected, tmp_path):
    start = time.monotonic()
    with pytest.raises(EnvError, match=expected):
        train(tmp_path, "async", fault=fault, at=20, index=2)
    assert time.monotonic() - start < 30  # bounded by step_timeout, not the 60 s hang

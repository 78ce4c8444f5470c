"""The Trainer keeps one evaluation env set between evaluations (experiment/evaluation.py,
EvalEnvs) and every evaluation still counts the same episodes as a freshly built env would."""

import gymnasium as gym
import numpy as np
import pytest

from rlplaybook.envs import make as make_module
from rlplaybook.experiment import evaluation, run
from rlplaybook.experiment.evaluation import EvalEnvs, EvalObserver, eval_seed, evaluate
from rlplaybook.experiment.trainer import Trainer

QUIET = {"tensorboard": False, "progress": "off"}


class Balancing:
    """Long CartPole episodes (truncated at 500 for most start states), deterministic; it
    can also be trained (it learns nothing)."""

    nan_count = nan_streak = 0

    def act(self, obs, deterministic=True, **_):
        return (obs[:, 2] + 0.5 * obs[:, 3] > 0).astype(np.int64)

    def observe(self, transition):
        pass

    def update(self):
        return None


class Wobbly(Balancing):
    """Episodes of many different lengths, so the quota of each env matters."""

    def act(self, obs, deterministic=True, **_):
        return (obs[:, 2] + 0.05 * obs[:, 1] > 0).astype(np.int64)


@pytest.fixture
def builds(monkeypatch):
    count = {"n": 0}
    real = evaluation.make_vec_env

    def counting(*args, **kwargs):
        count["n"] += 1
        return real(*args, **kwargs)

    monkeypatch.setattr(evaluation, "make_vec_env", counting)
    return count


def trainer_for(agent, env="CartPole-v1", **sets):
    spec = run.resolve("ppo", env, sets={**QUIET, **sets}, flags={"total_steps": 1000})
    return Trainer(agent, run.make_collector(spec), spec.trainer, env)


@pytest.mark.parametrize("episodes", [3, 10, 17])
def test_kept_envs_give_what_a_fresh_env_gives_at_every_evaluation(builds, episodes):
    trainer = trainer_for(Wobbly(), eval_episodes=episodes)
    fresh = evaluate(Wobbly(), "CartPole-v1", episodes, eval_seed(0), vectorization="sync")
    assert builds["n"] == 1
    results = [trainer.evaluate() for _ in range(3)]
    assert builds["n"] == 2  # one env set for all three
    for result in results:
        assert {k: v for k, v in result.items() if not k.startswith("time/")} == fresh
    assert fresh["eval/episodes"] == episodes
    trainer.close_eval_envs()
    assert trainer._eval_envs is None


def test_native_and_sync_evaluations_agree():
    for agent in (Balancing(), Wobbly()):
        a = evaluate(agent, "CartPole-v1", 10, 123, vectorization="sync")
        b = evaluate(agent, "CartPole-v1", 10, 123, vectorization="native")
        assert a == b


class EpisodeCounter(gym.Wrapper):
    """State that outlives reset: start states depend on how many episodes came before."""

    def __init__(self, env):
        super().__init__(env)
        self.episodes_seen = 0

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.episodes_seen += 1
        self.env.unwrapped.state[0] += 0.01 * self.episodes_seen
        return np.array(self.env.unwrapped.state, dtype=np.float32), info


def test_a_wrapper_with_state_across_episodes_sees_the_same_start_states_each_time():
    wrap = lambda env, index: EpisodeCounter(env)  # noqa: E731
    fresh = [evaluate(Wobbly(), "CartPole-v1", 6, 5, wrap=wrap) for _ in range(2)]
    kept = EvalEnvs("CartPole-v1", wrap=wrap)
    try:
        again = [evaluate(Wobbly(), "CartPole-v1", 6, 5, env_set=kept) for _ in range(3)]
    finally:
        kept.close()
    assert fresh[0] == fresh[1] == again[0] == again[1] == again[2]


def test_a_new_seed_or_episode_count_on_kept_envs_is_honoured(builds):
    kept = EvalEnvs("CartPole-v1")
    try:
        a = evaluate(Wobbly(), "CartPole-v1", 4, 1, env_set=kept)
        b = evaluate(Wobbly(), "CartPole-v1", 4, 2, env_set=kept)
        c = evaluate(Wobbly(), "CartPole-v1", 12, 1, env_set=kept)
    finally:
        kept.close()
    assert b == evaluate(Wobbly(), "CartPole-v1", 4, 2)
    assert c == evaluate(Wobbly(), "CartPole-v1", 12, 1)
    assert a == evaluate(Wobbly(), "CartPole-v1", 4, 1)
    assert a != b


class LengthObserver(EvalObserver):
    info_key = "step_cost"

    def metrics(self, sums, prefix):
        return {f"{prefix}/cost_return": float(sums.mean()), f"{prefix}/cost_episodes": len(sums)}


class StepCost(gym.Wrapper):
    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, terminated, truncated, {**info, "step_cost": 1.0}


def test_observers_and_the_nan_guard_work_on_kept_envs():
    wrap = lambda env, index: StepCost(env)  # noqa: E731
    kept = EvalEnvs("CartPole-v1", wrap=wrap)
    try:
        for _ in range(2):
            result = evaluate(Wobbly(), "CartPole-v1", 5, 0, observers=[LengthObserver()],
                              env_set=kept)
            assert result["eval/cost_episodes"] == 5
            assert result["eval/cost_return"] == result["eval/len_mean"]
    finally:
        kept.close()

    class NanReward(gym.Wrapper):
        def step(self, action):
            obs, reward, terminated, truncated, info = self.env.step(action)
            return obs, float("nan"), terminated, truncated, info

    kept = EvalEnvs("CartPole-v1", wrap=lambda env, index: NanReward(env))
    try:
        for _ in range(2):
            result = evaluate(Wobbly(), "CartPole-v1", 2, 0, env_set=kept)
            assert result["eval/nan_count"] > 0 and result["eval/return_mean"] == 0.0
    finally:
        kept.close()


def test_the_eval_step_cap_still_ends_endless_episodes():
    # CliffWalking has no time limit of its own: a greedy policy that never reaches the goal
    # must still end at EVAL_TIME_LIMIT steps
    class Stay:
        def act(self, obs, deterministic=True, **_):
            return np.zeros(len(obs), dtype=np.int64)

    kept = EvalEnvs("CliffWalking-v1")
    try:
        result = evaluate(Stay(), "CliffWalking-v1", 1, 0, env_set=kept)
    finally:
        kept.close()
    assert result["eval/len_mean"] == evaluation.EVAL_TIME_LIMIT


def test_a_native_evaluation_env_is_kept_until_training_ends(builds):
    trainer = trainer_for(Balancing())
    trainer.evaluate()
    assert isinstance(trainer._eval_envs.envs, make_module.NativeCartPole)
    trainer.evaluate()
    assert builds["n"] == 1
    trainer.train()  # a finished training releases them
    assert trainer._eval_envs is None

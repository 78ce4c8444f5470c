"""Curriculum: schedulers against a known success curve, difficulty envs, the extension in
real runs (sync and async), errors, and success held near p* in a run."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

from rlplaybook.core.errors import ConfigError, EnvError
from rlplaybook.curriculum.schedulers import AdaptiveScheduler, BanditScheduler
from rlplaybook.curriculum.wrappers import DifficultyWrapper, goal_distances
from rlplaybook.envs.bitflip import BitFlipEnv
from rlplaybook.envs.gridworld import GridWorldEnv
from rlplaybook.envs.make import register_envs
from rlplaybook.experiment import run

register_envs()

QUIET = {"tensorboard": False, "progress": "off"}


def simulate(scheduler, episodes=4000, seed=0):
    """Episodes whose success probability is 1 - d (harder = less success)."""
    rng = np.random.default_rng(seed)
    trace = []
    for _ in range(episodes // 4):
        d = scheduler.sample(4, rng)
        success = rng.random(4) < 1.0 - d
        scheduler.record(d, success)
        trace.append((d.mean(), success.mean()))
    return np.array(trace)


def test_adaptive_scheduler_settles_where_success_is_the_target():
    sched = AdaptiveScheduler(start=0.9, eta=0.1, target=0.7, window=20)
    trace = simulate(sched)
    late = trace[len(trace) // 2:]
    assert late[:, 1].mean() == pytest.approx(0.7, abs=0.03)
    assert late[:, 0].mean() == pytest.approx(0.3, abs=0.05)  # 1 - d = p*


def test_the_seeds_printed_sign_runs_away_from_the_target():
    # d <- d + eta (p* - p_hat) as printed: failing more raises d further, so d pins at 1
    sched = AdaptiveScheduler(start=0.5, eta=0.1, target=0.7, window=20, seed_sign=True)
    trace = simulate(sched)
    assert sched.difficulty == 1.0 and trace[-200:, 1].mean() < 0.05


def test_bandit_scheduler_samples_the_bucket_nearest_the_target():
    sched = BanditScheduler(buckets=5, target=0.7, window=20, epsilon=0.1)
    trace = simulate(sched, episodes=2000)
    assert sched.best_bucket() == 1  # d in [0.2, 0.4): success 1 - d ~ 0.7
    chosen = np.floor(trace[len(trace) // 2:, 0] * 5)
    assert np.isfinite(sched.success_rates()).all()  # epsilon kept every bucket measured
    assert trace[len(trace) // 2:, 1].mean() == pytest.approx(0.7, abs=0.08)
    assert chosen.size


def test_start_near_the_goal_widens_with_difficulty():
    env = GridWorldEnv(size=(6, 6), walls=[[1, 1], [2, 2]])
    dist = goal_distances(env)
    assert dist[0] == 10 and dist[35] == 0 and dist[34] == 1
    wrapped = DifficultyWrapper(env, 0.0)
    assert wrapped.mode == "start"
    starts = {d: [] for d in (0.0, 0.5, 1.0)}
    for d in starts:
        wrapped.curriculum_difficulty = d
        for i in range(50):
            obs, info = wrapped.reset(seed=i)
            assert info["difficulty"] == d
            starts[d].append(dist[obs])
    assert set(starts[0.0]) == {1.0}  # next to the goal
    assert max(starts[0.5]) == 5 and min(starts[0.5]) == 1  # within round(0.5 * 10) moves
    assert set(starts[1.0]) == {10.0}  # the real task: the env's own start


def test_goal_curriculum_limits_the_bits_to_flip():
    wrapped = DifficultyWrapper(BitFlipEnv(n_bits=10), 0.2)
    assert wrapped.mode == "goal"
    for i in range(30):
        obs, _ = wrapped.reset(seed=i)
        differ = int((obs["observation"] != obs["desired_goal"]).sum())
        assert 1 <= differ <= 2
        obs, reward, terminated, truncated, info = wrapped.step(0)
        assert info["difficulty"] == 0.2 and "is_success" in info


@pytest.mark.parametrize("sets, err, message", [
    ({"curriculum": "adaptiv"}, ConfigError, r"did you mean 'adaptive'"),
    ({"curriculum": "adaptive", "curriculum_start": 1.5}, ConfigError, r"'curriculum_start': value 1.5 is out of range \[0, 1\]"),
    ({"curriculum": "adaptive", "curriculum_target": -0.1}, ConfigError, r"curriculum_target"),
    ({"curriculum": "adaptive", "curriculum_eval_difficulty": 2}, ConfigError, r"curriculum_eval_difficulty"),
    ({"curriculum": "bandit", "curriculum_buckets": 1}, ConfigError, r"curriculum_buckets"),
    ({"curriculum": "adaptive", "curriculum_mode": "goal"}, EnvError, r"curriculum_mode='goal' does not suit"),
])
def test_bad_curriculum_settings_are_errors_before_anything_is_written(sets, err, message, tmp_path):
    with pytest.raises(err, match=message):
        spec = run.resolve("random", "rlplaybook/GridWorld-v0", sets={**sets, **QUIET})
        run.train(spec, str(tmp_path / "r"), console=False)
    assert not (tmp_path / "r").exists()


def test_env_without_difficulty_is_an_env_error(tmp_path):
    with pytest.raises(EnvError, match=r"env 'CartPole-v1' takes no difficulty"):
        run.train(run.resolve("random", "CartPole-v1", sets={"curriculum": "adaptive", **QUIET}),
                  str(tmp_path / "r"), console=False)


@pytest.mark.parametrize("vectorization", ["sync", "async"])
def test_scheduler_reaches_the_envs_in_sync_and_async_runs(vectorization, tmp_path):
    spec = run.resolve("random", "rlplaybook/GridWorld-v0", sets={
        "curriculum": "adaptive", "curriculum_window": 8, "curriculum_eta": 0.5, "n_envs": 2,
        "vectorization": vectorization, "env_kwargs": {"size": [12, 12]}, **QUIET},
        flags={"total_steps": 3000})
    _, run_dir = run.train(spec, str(tmp_path / "r"), console=False)
    rows = [json.loads(x) for x in open(f"{run_dir}/metrics.jsonl")]
    cur = [r for r in rows if "curriculum/difficulty" in r]
    assert len(cur) >= 3
    # the random walk rarely reaches a far goal: the scheduler lowers d and the envs follow
    assert cur[-1]["curriculum/difficulty"] < 0.2
    assert cur[-1]["curriculum/next_difficulty"] < cur[0]["curriculum/difficulty"]


def test_goal_curriculum_with_dqn_her_runs(tmp_path):
    spec = run.resolve("dqn", "rlplaybook/BitFlip-v0", sets={
        "curriculum": "adaptive", "curriculum_window": 10, "env_kwargs": {"n_bits": 8},
        "learning_starts": 200, "eval_episodes": 4, "eval_every": 0, **QUIET}, flags={"total_steps": 600})
    summary, run_dir = run.train(spec, str(tmp_path / "r"), console=False)
    rows = [json.loads(x) for x in open(f"{run_dir}/metrics.jsonl")]
    assert any("curriculum/success_rate" in r for r in rows)
    assert "eval/success_rate" in summary  # evaluated on the real task (d = 1)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_adaptive_curriculum_holds_success_near_the_target_in_a_run(tmp_path, seed):
    # A random walker on a 9x9 grid (50-step episodes) with start-near-the-goal resets: its
    # success falls with d (0 at d = 1), so the scheduler must find and hold the d where
    # p_hat ~ p*. p* = 0.3 puts that d inside (0, 1) for a walker that never learns.
    spec = run.resolve("random", "rlplaybook/GridWorld-v0", sets={
        "curriculum": "adaptive", "curriculum_start": 1.0, "curriculum_eta": 0.3,
        "curriculum_target": 0.3, "n_envs": 4, "seed": seed,
        "env_kwargs": {"size": [9, 9], "max_episode_steps": 50}, **QUIET}, flags={"total_steps": 30_000})
    _, run_dir = run.train(spec, str(tmp_path / "r"), console=False)
    rows = [r for r in map(json.loads, open(f"{run_dir}/metrics.jsonl")) if "curriculum/success_rate" in r]
    success = np.array([r["curriculum/success_rate"] for r in rows])
    difficulty = np.array([r["curriculum/difficulty"] for r in rows])
    assert difficulty[0] == 1.0 and success[0] < 0.1  # the full task is too hard for it
    late = slice(len(rows) // 3, None)
    print(f"seed {seed}: {len(rows)} windows, late success {success[late].mean():.3f}, "
          f"in band {np.mean(np.abs(success[late] - 0.3) <= 0.15):.2f}, d {difficulty[late].mean():.3f}")
    assert len(success[late]) >= 15
    assert abs(success[late].mean() - 0.3) <= 0.08
    assert np.mean(np.abs(success[late] - 0.3) <= 0.15) >= 0.7  # 20-episode windows within p* +- 0.15
    assert 0.15 < difficulty[late].mean() < 0.8


def test_bandit_curriculum_spreads_episodes_over_buckets_in_a_run(tmp_path):
    spec = run.resolve("random", "rlplaybook/GridWorld-v0", sets={
        "curriculum": "bandit", "curriculum_window": 10, "curriculum_epsilon": 0.3, "n_envs": 2,
        "env_kwargs": {"size": [8, 8], "max_episode_steps": 40}, **QUIET}, flags={"total_steps": 3000})
    _, run_dir = run.train(spec, str(tmp_path / "r"), console=False)
    rows = [r for r in map(json.loads, open(f"{run_dir}/metrics.jsonl")) if "curriculum/difficulty" in r]
    assert len(rows) >= 5
    assert 0.0 < min(r["curriculum/difficulty"] for r in rows) < max(r["curriculum/difficulty"] for r in rows)
    # the random walker succeeds from near the goal only: the bucket nearest p* = 0.7 is an easy one
    assert rows[-1]["curriculum/next_difficulty"] <= 0.5


def test_pendulum_difficulty_is_the_initial_angle():
    wrapped = DifficultyWrapper(gym.make("rlplaybook/PendulumParam-v0"), 0.1)
    assert wrapped.mode == "env"
    angles = []
    for i in range(50):
        obs, info = wrapped.reset(seed=i)
        angles.append(abs(np.arctan2(obs[1], obs[0])))
        assert info["difficulty"] == pytest.approx(0.1) and "is_success" in info
    assert max(angles) <= 0.1 * np.pi + 1e-6
    wrapped.curriculum_difficulty = 1.0
    wide = [abs(np.arctan2(*wrapped.reset(seed=i)[0][[1, 0]])) for i in range(50)]
    assert max(wide) > 0.5 * np.pi

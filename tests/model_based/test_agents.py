"""MPC and MBPO through the run builder: metric keys, checkpoint round trips, the known
reward, and clear errors for bad input (fast; the learning tests are in test_mpc_learning.py and test_mbpo_learning.py)."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
import torch
from gymnasium import spaces

from rlplaybook.core.errors import ConfigError, EnvError
from rlplaybook.experiment import run
from rlplaybook.experiment.callbacks import Callback
from rlplaybook.model_based.mbpo import MBPO
from rlplaybook.model_based.mpc import MPC, pendulum_reward

TINY_MODEL = {"ensemble_size": 3, "model_hidden_sizes": (16, 16), "model_max_epochs": 5,
              "tensorboard": False, "progress": "off", "eval_episodes": 1,
              "env_kwargs": {"max_episode_steps": 50}}  # short episodes: refits and pairing happen
TINY_MPC = {**TINY_MODEL, "population": 16, "elites": 4, "horizon": 5, "iterations": 2,
            "random_steps": 50, "refit_every": 50, "buffer_size": 1_000}
TINY_MBPO = {**TINY_MODEL, "hidden_sizes": (16, 16), "batch_size": 32, "learning_starts": 50,
             "model_refresh_every": 50, "rollout_starts": 64, "rollout_length": 2, "log_every": 50,
             "buffer_size": 1_000, "gradient_steps": 1}


class KeepAgent(Callback):
    def on_end(self, trainer) -> None:
        self.agent = trainer.agent


def short_run(algo, sets, tmp_path, name="run", steps=150):
    spec = run.resolve(algo, "Pendulum-v1", sets=sets, flags={"seed": 1, "total_steps": steps})
    keep = KeepAgent()
    summary, run_dir = run.train(spec, str(tmp_path / name), callbacks=[keep], console=False)
    rows = [json.loads(line) for line in open(os.path.join(run_dir, "metrics.jsonl"))]
    return summary, run_dir, keep.agent, rows


def test_mpc_logs_the_seed_metric_keys_and_round_trips_a_checkpoint(tmp_path):
    summary, run_dir, agent, rows = short_run("mpc", TINY_MPC, tmp_path)
    keys = set().union(*rows)
    for key in ("model/one_step_loss", "model/k_step_loss", "model/reward_loss",
                "model/ensemble_disagreement", "mpc/H", "mpc/N", "mpc/elites_M", "mpc/iters_L",
                "mpc/plan_value", "mpc/realized_return"):
        assert key in keys, key
    row = next(r for r in rows if "mpc/H" in r)
    assert (row["mpc/H"], row["mpc/N"], row["mpc/elites_M"], row["mpc/iters_L"]) == (5, 16, 4, 2)
    assert np.isfinite(summary["eval/return_mean"])
    # the reloaded agent plans exactly like the trained one (same weights, same generator)
    spec, loaded, _ = run.load_run(run_dir)
    obs = np.array([[1.0, 0.0, 0.5]], np.float32)
    state = agent.state_dict()
    loaded.load_state_dict(state)
    agent.planners[True].reset()
    assert np.array_equal(agent.act(obs, deterministic=True), loaded.act(obs, deterministic=True))
    assert loaded.buffer.size == agent.buffer.size == 150  # the real data travels (refits need it)


def test_mpc_realized_return_pairs_plans_with_the_following_rewards():
    env_space = spaces.Box(-np.inf, np.inf, (3,), np.float32)
    cfg = MPC.Config(horizon=3, gamma=0.5)
    agent = MPC(cfg, env_space, spaces.Box(-2, 2, (1,), np.float32), n_envs=1, seed=0)
    agent.ep_rewards[0] = [1.0, 2.0, 4.0, 8.0]
    agent.ep_plans[0] = [np.nan, 10.0, 20.0, 30.0]  # the first step acted at random
    agent.pair_plans_with_outcomes(0)
    # realized_t = r_t + 0.5 r_{t+1} + 0.25 r_{t+2}, cut at the episode end
    assert agent.plan_values == [10.0, 20.0, 30.0]
    assert agent.realized_returns == [2 + 2 + 2, 4 + 4, 8]


def test_mbpo_logs_the_seed_metric_keys_and_mixes_imagined_data(tmp_path):
    _, run_dir, agent, rows = short_run("mbpo", {**TINY_MBPO, "imagined_ratio": 3.0}, tmp_path)
    keys = set().union(*rows)
    for key in ("mbpo/rollout_K", "mbpo/imagined_real_ratio", "model/one_step_loss", "model/k_step_loss",
                "model/reward_loss", "model/ensemble_disagreement", "sac/critic1_loss"):
        assert key in keys, key
    row = next(r for r in rows if r.get("mbpo/imagined_real_ratio", 0) > 0)
    assert row["mbpo/rollout_K"] == 2 and row["mbpo/imagined_real_ratio"] == pytest.approx(24 / 8)
    assert agent.imagined_size == 64 * 2 * 3  # three refreshes (50, 100, 150) of 64 x K=2
    spec, loaded, _ = run.load_run(run_dir)
    obs = np.array([[1.0, 0.0, 0.5]], np.float32)
    assert np.array_equal(agent.act(obs, deterministic=True), loaded.act(obs, deterministic=True))
    assert loaded.imagined_size == agent.imagined_size
    assert torch.equal(loaded.imagined_obs, agent.imagined_obs)


def test_imagined_rollouts_follow_the_model_without_gradients(tmp_path):
    _, _, agent, _ = short_run("mbpo", {**TINY_MBPO, "rollout_length": 1}, tmp_path, steps=60)
    n = agent.imagined_size
    s, a = agent.imagined_obs[:n], agent.imagined_actions[:n]
    assert not agent.imagined_obs.requires_grad and not agent.imagined_next_obs.requires_grad
    mean, std = agent.model.predict(s, a)
    delta = agent.imagined_next_obs[:n] - s
    # each imagined step lies within a few std of some member's prediction
    z = ((delta[None] - mean[..., :3]) / std[..., :3]).abs().amax(-1).amin(0)
    assert (z < 6).all()


def test_known_pendulum_reward_matches_the_env():
    import gymnasium as gym
    env = gym.make("Pendulum-v1")
    obs, _ = env.reset(seed=0)
    for u in (-2.0, 0.3, 1.7):
        _, r, *_ = env.step(np.array([u], np.float32))
        expected = float(pendulum_reward(torch.tensor(obs), torch.tensor([u])))
        assert r == pytest.approx(expected, abs=1e-4)
        obs = env.unwrapped._get_obs()
        obs = obs.astype(np.float32)
    env.close()


def test_reward_env_is_refused_for_an_env_without_a_known_reward(tmp_path):
    spec = run.resolve("mpc", "MountainCarContinuous-v0", sets={**TINY_MPC, "reward": "env"})
    with pytest.raises(EnvError, match="MountainCarContinuous-v0.*allowed: Pendulum-v1"):
        run.train(spec, str(tmp_path / "r"), console=False)
    assert not os.path.exists(tmp_path / "r")  # refused before anything was written


@pytest.mark.parametrize("algo", ["mpc", "mbpo"])
def test_discrete_actions_and_image_observations_are_refused(algo):
    cls = {"mpc": MPC, "mbpo": MBPO}[algo]
    box = spaces.Box(-1, 1, (3,), np.float32)
    with pytest.raises(EnvError, match="Box action space"):
        cls.check_spaces(box, spaces.Discrete(3))
    with pytest.raises(EnvError, match="vector observations|1-D Box observation space"):
        cls.check_spaces(spaces.Box(0, 255, (8, 8, 3), np.uint8), spaces.Box(-1, 1, (1,), np.float32))
    with pytest.raises(EnvError):
        run.build_agent(run.resolve(algo, "CartPole-v1"))


@pytest.mark.parametrize("sets, match", [
    ({"n_step": 3}, "mbpo needs n_step=1"),
    ({"prioritized": True}, "prioritized=true and her=true are not supported"),
    ({"rollout_length": 0}, "'rollout_length': value 0 is out of range"),
    ({"imagined_ratio": -1}, "'imagined_ratio': value -1.0 is out of range"),
    ({"model_refresh_every": 0}, "'model_refresh_every': value 0 is out of range"),
    ({"ensemble_size": 0}, "'ensemble_size': value 0 is out of range"),
    ({"reward": "true"}, "unknown value for 'reward'"),
])
def test_bad_mbpo_configs_are_refused_by_name(sets, match):
    with pytest.raises(ConfigError, match=match):
        run.resolve("mbpo", "Pendulum-v1", sets=sets)


@pytest.mark.parametrize("algo, sets", [("mpc", TINY_MPC), ("mbpo", TINY_MBPO)])
def test_two_runs_with_one_seed_log_identical_metrics(algo, sets, tmp_path):
    wall = {"time/wall_clock", "time/fps", "mpc/plan_ms"}
    runs = [short_run(algo, sets, tmp_path, name, steps=110)[3] for name in ("a", "b")]
    first, second = ([{k: v for k, v in r.items() if k not in wall} for r in rows] for rows in runs)
    assert first == second and any("model/one_step_loss" in r for r in first)

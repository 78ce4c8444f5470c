"""Save, evaluate, resume and bad inputs for the on-policy algorithms (fast, not learning)."""

import json
import os

import gymnasium as gym
import numpy as np
import pytest

from rlplaybook.core.errors import ConfigError, EnvError
from rlplaybook.experiment import run

SHORT = {"tensorboard": False, "n_envs": 2, "n_steps": 16}


def short_run(tmp_path, algo="ppo", env="CartPole-v1", steps=512, name="run", **sets):
    spec = run.resolve(algo, env, sets={**SHORT, **sets}, flags={"total_steps": steps, "seed": 3})
    return run.train(spec, str(tmp_path / name), console=False)


@pytest.mark.parametrize("algo", ["ppo", "a2c"])
def test_eval_of_a_run_reproduces_its_final_evaluation(algo, tmp_path):
    summary, run_dir = short_run(tmp_path, algo)
    again = run.evaluate_run(run_dir)
    assert again["eval/return_mean"] == summary["eval/return_mean"]
    assert again["eval/episodes"] == summary["eval/episodes"] == 10


def test_resume_continues_from_the_checkpoint_without_duplicate_lines(tmp_path):
    _, run_dir = short_run(tmp_path, steps=512, checkpoint_every=256)
    summary, _ = run.resume(run_dir, total_steps=1024, console=False)
    assert summary["time/steps"] == 1024
    rows = [json.loads(line) for line in open(os.path.join(run_dir, "metrics.jsonl"))]
    update_steps = [r["time/steps"] for r in rows if "ppo/approx_kl" in r]
    assert update_steps == sorted(set(update_steps))  # strictly increasing: nothing logged twice
    assert update_steps[-1] == 1024 and 512 in update_steps


def test_checkpoint_restores_the_exact_policy(tmp_path):
    _, run_dir = short_run(tmp_path, normalize_obs=True, normalize_reward=True)
    spec, agent, _ = run.load_run(run_dir)
    _, agent2, _ = run.load_run(run_dir)
    obs = np.random.default_rng(0).normal(size=(5, 4)).astype(np.float32)
    np.testing.assert_array_equal(agent.predict_values(obs), agent2.predict_values(obs))
    np.testing.assert_allclose(agent.obs_rms.mean, agent2.obs_rms.mean)
    assert agent.obs_rms.count > 100  # the normalizer statistics were saved, not re-initialised


def test_squashed_actions_stay_inside_the_box_without_clipping(tmp_path):
    _, run_dir = short_run(tmp_path, env="Pendulum-v1", steps=256, squash=True, normalize_obs=True,
                           log_std_init=1.0)
    _, agent, _ = run.load_run(run_dir)
    obs = np.random.default_rng(0).normal(size=(512, 3)).astype(np.float32)
    raw = agent.net.act(agent.normalize(obs, update=False)).actions  # before any env clipping
    assert np.abs(raw).max() <= 2.0  # Pendulum's torque bound, enforced by tanh alone
    assert np.abs(raw).max() > 1.5  # wide std: samples really reach toward the bounds
    assert agent.obs_rms.count >= 256


def test_unsupported_action_space_is_a_clear_error():
    class TupleActions(gym.Env):
        observation_space = gym.spaces.Box(-1, 1, (2,))
        action_space = gym.spaces.Tuple((gym.spaces.Discrete(2), gym.spaces.Discrete(3)))

    from rlplaybook.algos.ppo import PPO

    with pytest.raises(EnvError, match=r"action space Tuple\(Discrete\(2\), Discrete\(3\)\) is not supported"):
        PPO.check_spaces(TupleActions.observation_space, TupleActions.action_space)


def test_tabular_learner_rejects_a_continuous_env():
    with pytest.raises(EnvError, match="Discrete"):
        run.build_agent(run.resolve("q-learning", "CartPole-v1"))


def test_ppo_config_errors_name_the_value():
    with pytest.raises(ConfigError, match=r"'clip_eps': value 0.0 is out of range \(0, inf\)"):
        run.resolve("ppo", "CartPole-v1", sets={"clip_eps": 0.0})
    with pytest.raises(ConfigError, match="did you mean 'gae_lambda'"):
        run.resolve("ppo", "CartPole-v1", sets={"gae_lamda": 0.9})


def test_presets_are_applied_and_overridable():
    spec = run.resolve("ppo", "CartPole-v1")
    assert spec.agent.n_epochs == 20 and spec.trainer.n_envs == 8  # the shipped preset
    spec = run.resolve("ppo", "CartPole-v1", sets={"n_epochs": 3})
    assert spec.agent.n_epochs == 3

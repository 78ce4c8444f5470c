"""The Python API for any env: resolve/train with an Env class, instance or factory, and
the façade rlplaybook.train / load / resume with predict on one observation or a batch."""

from __future__ import annotations

import os
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
import rlp_user_envs
import yaml

import rlplaybook
from rlplaybook.core.errors import ConfigError, EnvError
from rlplaybook.experiment import run

SMALL = {"eval_episodes": 1, "tensorboard": False, "progress": "off", "n_envs": 2, "n_steps": 32,
         "batch_size": 32, "n_epochs": 1}


def config_of(run_dir):
    with open(os.path.join(run_dir, "config.yaml")) as fh:
        return yaml.safe_load(fh)


def one_line(exc_info) -> str:
    text = str(exc_info.value)
    assert "\n" not in text, text
    return text


def test_import_rlplaybook_stays_light():
    code = "import sys, rlplaybook; print(sorted(m for m in ('torch', 'gymnasium', 'numpy') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and out.stdout.strip() == "[]", out.stderr
    assert callable(rlplaybook.train) and callable(rlplaybook.load) and callable(rlplaybook.resume)


def test_train_an_importable_class_records_its_import_path(tmp_path):
    with warnings.catch_warnings():
        warnings.simplefilter("error", run.EnvReloadWarning)  # importable: no warning
        summary = rlplaybook.train("ppo", rlp_user_envs.TinyEnv, steps=64, run_dir=str(tmp_path / "r"),
                                   seed=1, console=False, lr=1e-3, **SMALL)
    assert summary["run_dir"] == str(tmp_path / "r") and summary["time/steps"] == 64
    assert summary["eval/len_mean"] == 8.0  # TinyEnv's default length
    saved = config_of(summary["run_dir"])
    assert saved["env"] == "rlp_user_envs:TinyEnv" and saved["lr"] == 1e-3 and saved["seed"] == 1
    assert saved["env_python_only"] == ""


def test_an_importable_factory_records_its_import_path_and_builds_every_env(tmp_path):
    spec = run.resolve("ppo", rlp_user_envs.make_tiny, sets=SMALL, flags={"total_steps": 64})
    assert spec.env == "rlp_user_envs:make_tiny"
    summary, _ = run.train(spec, str(tmp_path / "r"), console=False)
    assert summary["eval/len_mean"] == 6.0  # the factory's TinyEnv(length=6), in evaluation too


def test_an_instance_is_deep_copied_per_env_and_never_stepped(tmp_path):
    instance = rlp_user_envs.TinyEnv(length=4)
    instance.t = 123
    with pytest.warns(run.EnvReloadWarning, match="an instance of TinyEnv"):
        spec = run.resolve("ppo", instance, sets=SMALL, flags={"total_steps": 64})
    assert spec.env.startswith("rlplaybook-user/") and "instance" in spec.trainer.env_python_only
    instance.length = 99  # later changes do not reach the run: it copied the instance when given
    envs = run.make_train_envs(spec, extensions=[])
    units = [e.unwrapped for e in envs.envs]
    envs.close()
    assert len({id(u) for u in units}) == 2 and instance not in units
    assert [u.length for u in units] == [4, 4]
    summary, run_dir = run.train(spec, str(tmp_path / "r"), console=False)
    assert instance.t == 123 and summary["eval/len_mean"] == 4.0
    assert rlplaybook.load(run_dir).predict(np.zeros(2, np.float32)) in (0, 1)  # same process: works


def test_a_lambda_factory_warns_and_trains(tmp_path):
    with pytest.warns(run.EnvReloadWarning, match="a lambda"):
        summary = rlplaybook.train("ppo", lambda: rlp_user_envs.TinyEnv(length=5), steps=64,
                                   run_dir=str(tmp_path / "r"), console=False, **SMALL)
    assert summary["eval/len_mean"] == 5.0
    assert config_of(summary["run_dir"])["env_python_only"].startswith("a lambda")


@pytest.mark.parametrize("env,error,pattern", [
    (42, ConfigError, r"env must be an env id string, a gymnasium.Env subclass, an Env instance or a "
                      r"zero-argument factory; got int"),
    (dict, ConfigError, r"env class dict is not a gymnasium.Env subclass"),
    (rlp_user_envs.ScaleObs, ConfigError, r"env class ScaleObs is not a gymnasium.Env subclass"),
    (lambda: 3, EnvError, r"env factory .* returned a int, not a gymnasium.Env"),
])
def test_bad_env_objects_are_one_line_errors(env, error, pattern):
    import re

    with pytest.raises(error) as exc, warnings.catch_warnings():
        warnings.simplefilter("ignore", run.EnvReloadWarning)
        run.build_agent(run.resolve("ppo", env, sets=SMALL))
    assert re.search(pattern, one_line(exc)), str(exc.value)


def test_a_vector_env_or_an_uncopyable_instance_is_refused():
    vec = gym.vector.SyncVectorEnv([rlp_user_envs.TinyEnv])
    with pytest.raises(ConfigError, match="env is a VectorEnv; pass one env"):
        run.resolve("ppo", vec)
    vec.close()
    instance = rlp_user_envs.TinyEnv()
    instance.lock = __import__("threading").Lock()
    with pytest.raises(ConfigError) as exc:
        run.resolve("ppo", instance)
    assert "cannot be deep-copied" in one_line(exc) and "pass its class or a zero-argument factory" in str(exc.value)


def test_an_instance_takes_no_env_kwargs():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", run.EnvReloadWarning)
        spec = run.resolve("ppo", rlp_user_envs.TinyEnv(), sets={"env_kwargs": {"length": 3}})
    with pytest.raises(EnvError) as exc:
        run.build_agent(spec)
    assert "is an instance, so it takes no env_kwargs (got {'length': 3})" in one_line(exc)


def test_a_python_only_run_reloads_when_the_same_env_is_passed_again(tmp_path, monkeypatch):
    class LocalEnv(rlp_user_envs.TinyEnv):
        pass

    with pytest.warns(run.EnvReloadWarning):
        summary = rlplaybook.train("ppo", LocalEnv, steps=64, run_dir=str(tmp_path / "r"), console=False,
                                   checkpoint_every=32, **SMALL)
    run_dir, env_id = summary["run_dir"], config_of(summary["run_dir"])["env"]
    batch = np.random.default_rng(0).uniform(-1, 1, (6, 2)).astype(np.float32)
    before = rlplaybook.load(run_dir).predict(batch)
    monkeypatch.delitem(gym.registry, env_id)  # as in a fresh process
    with pytest.raises(EnvError) as exc:
        rlplaybook.load(run_dir)
    assert "LocalEnv defined inside a function" in one_line(exc)
    with pytest.raises(ConfigError, match="pass that object"):
        rlplaybook.load(run_dir, env=env_id)
    agent = rlplaybook.load(run_dir, env=LocalEnv)
    assert np.array_equal(agent.predict(batch), before)
    monkeypatch.delitem(gym.registry, env_id)
    resumed = rlplaybook.resume(run_dir, steps=128, env=LocalEnv, console=False)
    assert resumed["time/steps"] == 128


def test_load_with_another_env_than_the_run_recorded_is_refused(tmp_path):
    summary = rlplaybook.train("ppo", "rlp_user_envs:TinyEnv", steps=64, run_dir=str(tmp_path / "r"),
                               console=False, **SMALL)
    with pytest.raises(ConfigError) as exc:
        rlplaybook.load(summary["run_dir"], env=rlp_user_envs.MissionEnv)
    assert "trained on env 'rlp_user_envs:TinyEnv'; the env passed is 'rlp_user_envs:MissionEnv'" in one_line(exc)
    assert rlplaybook.load(summary["run_dir"], env=rlp_user_envs.TinyEnv).predict([0.5, 1.0]) in (0, 1)


def test_predict_single_and_batch_shapes_discrete(tmp_path):
    summary = rlplaybook.train("ppo", rlp_user_envs.TinyEnv, steps=64, run_dir=str(tmp_path / "r"),
                               console=False, **SMALL)
    agent = rlplaybook.load(summary["run_dir"])
    assert agent.steps == 64 and "TinyEnv" in repr(agent)
    batch = np.random.default_rng(1).uniform(-1, 1, (5, 2)).astype(np.float32)
    actions = agent.predict(batch)
    assert isinstance(actions, np.ndarray) and actions.shape == (5,)
    assert np.array_equal(actions, agent.agent.act(batch, deterministic=True))  # the greedy action
    singles = [agent.predict(o) for o in batch]
    assert all(isinstance(a, int) for a in singles) and singles == actions.tolist()
    assert agent.predict(batch[0].tolist()) == singles[0]  # plain lists are fine
    with pytest.raises(EnvError) as exc:
        agent.predict(np.zeros(3))
    assert "observation of shape (3,) is neither one observation (2,) nor a batch (N, 2,)" in one_line(exc)
    env = agent.make_env()
    obs, _ = env.reset(seed=0)
    assert env.action_space.contains(agent.predict(obs))
    assert agent.evaluate(1)["eval/episodes"] == 1


def test_sampled_predict_leaves_the_loaded_agent_untouched(tmp_path):
    """predict(deterministic=False) draws from pi(a|s) with the Policy's own generator: the
    observation normaliser and the torch RNG do not move, so greedy predictions after it are
    unchanged; an algorithm that cannot sample for evaluation says so."""
    import torch

    run_dir = rlplaybook.train("ppo", "Pendulum-v1", steps=64, run_dir=str(tmp_path / "p"), console=False,
                               normalize_obs=True, **SMALL)["run_dir"]
    agent = rlplaybook.load(run_dir)
    batch = np.random.default_rng(0).uniform(-1, 1, (256, 3)).astype(np.float32)
    greedy = agent.predict(batch)
    norm_before = {k: np.copy(v) for k, v in vars(agent.agent.obs_rms).items() if isinstance(v, np.ndarray)}
    torch_state = torch.get_rng_state()
    sampled = agent.predict(batch, deterministic=False)
    assert sampled.shape == greedy.shape and not np.allclose(sampled, greedy)  # drawn, not the mean
    assert torch.equal(torch.get_rng_state(), torch_state)
    assert all(np.array_equal(v, getattr(agent.agent.obs_rms, k)) for k, v in norm_before.items())
    assert np.array_equal(agent.predict(batch), greedy)

    dqn_run = rlplaybook.train("dqn", "CartPole-v1", steps=64, run_dir=str(tmp_path / "d"), console=False,
                               learning_starts=32, eval_episodes=1, tensorboard=False)["run_dir"]
    with pytest.raises(ConfigError, match="predict\\(deterministic=False\\) is not available for dqn"):
        rlplaybook.load(dqn_run).predict(np.zeros(4, np.float32), deterministic=False)


def test_predict_dict_observations_and_continuous_actions(tmp_path):
    dict_run = rlplaybook.train("ppo", rlp_user_envs.MissionEnv, steps=64, run_dir=str(tmp_path / "d"),
                                console=False, drop_obs_keys=["mission"], **SMALL)["run_dir"]
    agent = rlplaybook.load(dict_run)
    env = agent.make_env()
    obs, _ = env.reset(seed=0)
    assert set(obs) == {"image", "direction"}
    single = agent.predict(obs)
    assert isinstance(single, int) and 0 <= single < 3
    batch = {k: np.stack([v, v, v]) for k, v in obs.items()}
    assert agent.predict(batch).tolist() == [single] * 3
    with pytest.raises(EnvError, match="observation has no key 'image'"):
        agent.predict({"direction": 1})

    box_run = rlplaybook.train("ppo", "Pendulum-v1", steps=64, run_dir=str(tmp_path / "p"), console=False,
                               **SMALL)["run_dir"]
    agent = rlplaybook.load(box_run)
    one = agent.predict(np.zeros(3, np.float32))
    many = agent.predict(np.zeros((4, 3), np.float32))
    assert one.shape == (1,) and many.shape == (4, 1) and np.allclose(many, one)


def test_why_an_env_object_cannot_be_imported_is_named():
    import functools

    from rlplaybook.envs.sources import import_path

    class InMain(rlp_user_envs.TinyEnv):
        pass

    InMain.__module__, InMain.__qualname__ = "__main__", "InMain"
    assert import_path(rlp_user_envs.TinyEnv) == ("rlp_user_envs:TinyEnv", "")
    assert import_path(rlp_user_envs.make_tiny) == ("rlp_user_envs:make_tiny", "")
    assert import_path(InMain)[1].startswith("class InMain defined in __main__ (a script or notebook)")
    assert import_path(lambda: None)[1].startswith("a lambda")
    assert import_path(functools.partial(rlp_user_envs.TinyEnv, 3))[1] == (
        "a partial object, which has no importable name")
    shadow = type("TinyEnv", (rlp_user_envs.TinyEnv,), {"__module__": "rlp_user_envs"})
    assert import_path(shadow)[1] == "class TinyEnv not importable as rlp_user_envs:TinyEnv"

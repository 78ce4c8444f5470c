"""Envs from anywhere: `module:EnvId`, `module:Class`, `env_imports`, `env_wrappers`,
`drop_obs_keys`, and runs that `rlplaybook eval` / `train --resume` rebuild in a fresh process."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import gymnasium as gym
import numpy as np
import pytest
import rlp_user_envs
import yaml

from rlplaybook.core.errors import ConfigError, EnvError
from rlplaybook.envs.make import check_env_id, make_env, make_vec_env
from rlplaybook.experiment import run

HERE = os.path.dirname(os.path.abspath(__file__))
TINY = "rlp-test/Tiny-v0"
QUIET = {"eval_episodes": 1, "tensorboard": False, "progress": "off"}
PPO_SMALL = {**QUIET, "n_envs": 2, "n_steps": 32, "batch_size": 32, "n_epochs": 1}


@pytest.fixture
def fresh_module(monkeypatch):
    """As in a new process: rlp_user_envs not imported, its id not registered."""
    monkeypatch.delitem(sys.modules, "rlp_user_envs")
    monkeypatch.delitem(gym.registry, TINY)


def one_line(exc_info) -> str:
    text = str(exc_info.value)
    assert "\n" not in text, text
    return text


# ---- item 1: env ids from anywhere -------------------------------------------------------

def test_module_colon_id_imports_the_module_then_makes_the_id(fresh_module):
    assert check_env_id(f"rlp_user_envs:{TINY}") == TINY
    assert "rlp_user_envs" in sys.modules and TINY in gym.registry
    env = make_env(f"rlp_user_envs:{TINY}")
    assert env.spec.max_episode_steps == 50 and env.observation_space.shape == (2,)


def test_module_colon_id_is_recorded_as_given_and_finds_the_preset_by_id():
    spec = run.resolve("ppo", "gymnasium.envs.classic_control.cartpole:CartPole-v1")
    assert spec.env == "gymnasium.envs.classic_control.cartpole:CartPole-v1"
    plain = run.resolve("ppo", "CartPole-v1")
    assert spec.agent == plain.agent  # the CartPole-v1 preset applied to both
    assert spec.to_dict()["env"] == "gymnasium.envs.classic_control.cartpole:CartPole-v1"


def test_env_imports_registers_ids_before_the_check(fresh_module):
    with pytest.raises(EnvError) as exc:
        run.resolve("random", TINY)
    text = one_line(exc)
    assert f"unknown env id {TINY!r}" in text and "env_imports" in text
    spec = run.resolve("random", TINY, sets={"env_imports": "rlp_user_envs"})
    assert spec.trainer.env_imports == ("rlp_user_envs",)
    assert spec.to_dict()["env_imports"] == ["rlp_user_envs"]  # YAML-safe in config.yaml
    assert run.make_single_env(spec).observation_space.shape == (2,)


@pytest.mark.parametrize("env,sets,pattern", [
    ("CartPole-v1", {"env_imports": "no_such_pkg_xyz"},
     r"env_imports entry 'no_such_pkg_xyz': module 'no_such_pkg_xyz' is not installed; install .*pip install no-such-pkg-xyz"),
    ("CartPole-v1", {"env_imports": "not a module"}, r"'not a module' is not a module name"),
    ("no_such_pkg_xyz.envs:Foo-v0", {}, r"env 'no_such_pkg_xyz.envs:Foo-v0': module 'no_such_pkg_xyz.envs' is not installed"),
    ("rlp_user_envs:rlp-test/Tiny-v9", {}, r"unknown env id or Env class \(after importing 'rlp_user_envs'\) "
                                           r"'rlp-test/Tiny-v9'; did you mean 'rlp-test/Tiny-v0'"),
    ("rlp_user_envs:NOT_CALLABLE", {}, r"rlp_user_envs.NOT_CALLABLE is a int, not a gymnasium.Env subclass"),
    ("rlp_user_envs:ScaleObs", {}, r"rlp_user_envs.ScaleObs is a gymnasium.Wrapper, not an env; wrappers go in env_wrappers"),
])
def test_bad_env_sources_are_one_line_errors(env, sets, pattern):
    import re

    with pytest.raises(EnvError) as exc:
        run.resolve("random", env, sets=sets)
    assert re.search(pattern, one_line(exc)), str(exc.value)


def test_ids_of_well_known_packages_import_them_or_say_what_to_install():
    for env_id, module, pip in [("ALE/Pong-v5", "ale_py", "pip install ale-py"),
                                ("MiniGrid-DoorKey-5x5-v0", "minigrid", "rlplaybook[minigrid]")]:
        from rlplaybook.envs.sources import installed

        if installed(module):
            spec = run.resolve("random", env_id)
            assert module in spec.trainer.env_imports  # recorded, so eval/--resume import it
            continue
        with pytest.raises(EnvError) as exc:
            run.resolve("random", env_id)
        text = one_line(exc)
        assert f"env {env_id!r} comes from module {module!r}, which is not installed" in text and pip in text


def test_list_envs_hides_ids_that_cannot_be_made_here(capsys):
    from rlplaybook.cli import main
    from rlplaybook.envs.sources import installed

    assert main(["list", "envs"]) == 0
    ids = capsys.readouterr().out.split()
    assert "CartPole-v1" in ids and "rlplaybook/GridWorld-v0" in ids
    assert "Hopper-v2" not in ids and "GymV26Environment-v0" not in ids  # placeholders
    assert ("Hopper-v5" in ids) == installed("mujoco")
    assert ("LunarLander-v3" in ids) == installed("Box2D")


@pytest.mark.parametrize("source", ["module", "python-only"])
def test_vector_env_factories_rebuild_the_env_in_a_fresh_interpreter(tmp_path, source):
    """What a spawned async worker does: unpickle the factory in a new process and call it.
    A module env is re-imported by name; a Python-only env's registration travels along."""
    import cloudpickle

    from rlplaybook.envs.sources import env_source

    class LocalTiny(rlp_user_envs.TinyEnv):
        pass

    env_id = "rlp_user_envs:TinyEnv" if source == "module" else env_source(LocalTiny)[0]
    envs = make_vec_env(env_id, 2, env_wrappers=["rlp_user_envs:ScaleObs"])
    blob = tmp_path / "fn.pkl"
    blob.write_bytes(cloudpickle.dumps(envs.env_fns[1]))
    envs.close()
    code = textwrap.dedent(f"""
        import pickle, sys
        assert "rlp_user_envs" not in sys.modules
        env = pickle.loads(open({str(blob)!r}, "rb").read())()
        print(type(env.unwrapped).__name__, env.index, env.observation_space.shape, "rlp_user_envs" in sys.modules)
    """)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                          env={**os.environ, "PYTHONPATH": HERE})
    assert proc.returncode == 0, proc.stderr
    name = "TinyEnv" if source == "module" else "LocalTiny"
    assert proc.stdout.split() == [name, "1", "(2,)", "True"]


# ---- item 2: wrappers by configuration ---------------------------------------------------

def test_env_wrappers_apply_in_order_with_kwargs_in_training_and_evaluation(tmp_path):
    wrappers = ["rlp_user_envs:add_marker",
                {"name": "rlp_user_envs:ScaleObs", "kwargs": {"scale": 3.0}},
                {"name": "gymnasium.wrappers:TimeLimit", "kwargs": {"max_episode_steps": 3}}]
    spec = run.resolve("random", "rlp_user_envs:TinyEnv", sets={**QUIET, "env_wrappers": wrappers},
                       flags={"total_steps": 24})
    env = run.make_single_env(spec)
    assert isinstance(env, gym.wrappers.TimeLimit) and isinstance(env.env, rlp_user_envs.ScaleObs)
    assert env.env.env.marked  # applied first, innermost
    obs, _ = env.reset(seed=0)
    assert np.allclose(obs, [0.0, 3.0])
    summary, run_dir = run.train(spec, str(tmp_path / "run"), console=False)
    assert summary["eval/len_mean"] == 3.0  # the evaluation env has the TimeLimit too
    saved = yaml.safe_load(open(os.path.join(run_dir, "config.yaml")))
    assert saved["env_wrappers"] == wrappers
    assert run.evaluate_run(run_dir)["eval/len_mean"] == 3.0


def test_env_wrappers_from_the_command_line_syntax():
    spec = run.resolve("random", "CartPole-v1", sets={
        "env_wrappers": "[{name: 'gymnasium.wrappers:TimeLimit', kwargs: {max_episode_steps: 7}}, "
                        "gymnasium.wrappers:FlattenObservation]"})
    assert spec.trainer.env_wrappers == (
        {"name": "gymnasium.wrappers:TimeLimit", "kwargs": {"max_episode_steps": 7}},
        "gymnasium.wrappers:FlattenObservation")
    spec = run.resolve("random", "CartPole-v1", sets={"env_wrappers": "gymnasium.wrappers:FlattenObservation"})
    assert spec.trainer.env_wrappers == ("gymnasium.wrappers:FlattenObservation",)


@pytest.mark.parametrize("entry,pattern", [
    ("no_such_pkg_xyz:Wrap", r"env_wrappers entry 'no_such_pkg_xyz:Wrap': module 'no_such_pkg_xyz' is not installed"),
    ("gymnasium.wrappers", r"is not 'module:Wrapper'"),
    ("gymnasium.wrappers:TimeLimitt", r"unknown wrapper in module 'gymnasium.wrappers'.*'TimeLimitt'; did you mean 'TimeLimit'"),
    ("rlp_user_envs:NotAWrapper", r"is class NotAWrapper, which is not a gymnasium.Wrapper subclass"),
    ("rlp_user_envs:NOT_CALLABLE", r"is a int, not a gymnasium.Wrapper subclass or a function"),
    ({"name": "rlp_user_envs:ScaleObs", "kwargs": {"scael": 2}}, r"kwargs \{'scael': 2\} do not fit it .*scale"),
    ({"name": "rlp_user_envs:ScaleObs", "kwarg": {}}, r"keys \['kwarg'\] are not allowed \(allowed: name, kwargs\)"),
    ({"name": "rlp_user_envs:ScaleObs", "kwargs": [1]}, r"kwargs \[1\] is not a mapping"),
    (7, r"env_wrappers entry 7 is a int"),
    ("gymnasium.wrappers:TimeLimit", r"kwargs \{\} do not fit it \(missing required argument 'max_episode_steps'"),
])
def test_bad_env_wrappers_are_one_line_config_errors(entry, pattern):
    import re

    with pytest.raises(ConfigError) as exc:
        run.resolve("random", "rlp_user_envs:TinyEnv", sets={"env_wrappers": [entry]})
    assert re.search(pattern, one_line(exc)), str(exc.value)


def test_a_wrapper_that_fails_on_the_env_is_one_line_before_anything_is_written(tmp_path):
    spec = run.resolve("random", "CartPole-v1", sets={
        **QUIET, "env_wrappers": [{"name": "gymnasium.wrappers:TimeLimit", "kwargs": {"max_episode_steps": -1}}]})
    with pytest.raises(EnvError) as exc:
        run.train(spec, str(tmp_path / "run"), console=False)
    assert "env_wrappers entry 'gymnasium.wrappers:TimeLimit' failed on env 'CartPole-v1'" in one_line(exc)
    assert not (tmp_path / "run").exists()


def test_text_key_in_a_dict_observation_names_the_key_and_the_ways_out():
    spec = run.resolve("ppo", "rlp_user_envs:MissionEnv", sets=PPO_SMALL)
    with pytest.raises(EnvError) as exc:
        run.build_agent(spec)
    text = one_line(exc)
    assert "Dict observation key 'mission'" in text and "drop_obs_keys=mission" in text
    assert "env_wrappers" in text


def test_drop_obs_keys_trains_on_the_rest(tmp_path):
    spec = run.resolve("ppo", "rlp_user_envs:MissionEnv", sets={**PPO_SMALL, "drop_obs_keys": "mission"},
                       flags={"total_steps": 64})
    env = run.make_single_env(spec)
    assert set(env.observation_space.spaces) == {"image", "direction"}
    obs, _ = env.reset(seed=0)
    assert set(obs) == {"image", "direction"}
    summary, run_dir = run.train(spec, str(tmp_path / "run"), console=False)
    assert summary["time/steps"] == 64 and summary["eval/episodes"] == 1
    assert yaml.safe_load(open(os.path.join(run_dir, "config.yaml")))["drop_obs_keys"] == ["mission"]


@pytest.mark.parametrize("env,keys,pattern", [
    ("rlp_user_envs:MissionEnv", "misson", r"key 'misson' is not in env .*; did you mean 'mission'\? \(keys: "),
    ("rlp_user_envs:MissionEnv", "mission,image,direction", r"drops every key"),
    ("CartPole-v1", "mission", r"drop_obs_keys=\['mission'\] needs a Dict observation; env 'CartPole-v1' observes Box"),
])
def test_bad_drop_obs_keys_are_one_line(env, keys, pattern):
    import re

    spec = run.resolve("random", env, sets={"drop_obs_keys": keys})
    with pytest.raises(EnvError) as exc:
        run.build_agent(spec)
    assert re.search(pattern, one_line(exc)), str(exc.value)


# ---- a run rebuilt by the CLI in a fresh process -----------------------------------------

CLI_DRIVER = textwrap.dedent("""
    import contextlib, io, json, sys
    from rlplaybook.cli import main
    results = []
    for args in json.loads(sys.argv[1]):
        out, err = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = main(args)
        results.append({"code": code, "out": out.getvalue(), "err": err.getvalue()})
    print(json.dumps(results))
""")


def cli_in_fresh_process(*commands, pythonpath=HERE):
    env = {**os.environ, "PYTHONPATH": pythonpath}
    proc = subprocess.run([sys.executable, "-c", CLI_DRIVER, json.dumps(commands)], capture_output=True,
                          text=True, timeout=300, env=env, cwd=HERE)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _trained(tmp_path, name, env, **fields):
    import rlplaybook

    run_dir = str(tmp_path / name)
    rlplaybook.train("ppo", env, steps=128, run_dir=run_dir, seed=3, console=False,
                     checkpoint_every=64, **PPO_SMALL, **fields)
    return run_dir


def test_cli_eval_and_resume_rebuild_module_envs_in_a_fresh_process(tmp_path):
    by_id = _trained(tmp_path, "by-id", f"rlp_user_envs:{TINY}")
    by_class = _trained(tmp_path, "by-class", rlp_user_envs.TinyEnv,
                        env_wrappers=[{"name": "rlp_user_envs:ScaleObs", "kwargs": {"scale": 2.0}}])
    assert yaml.safe_load(open(os.path.join(by_class, "config.yaml")))["env"] == "rlp_user_envs:TinyEnv"
    expected = {d: run.evaluate_run(d)["eval/return_mean"] for d in (by_id, by_class)}
    results = cli_in_fresh_process(
        ["eval", by_id, "--json"], ["train", "--resume", by_id, "--steps", "192", "--json"],
        ["eval", by_class, "--json"], ["train", "--resume", by_class, "--steps", "192", "--json"])
    for r in results:
        assert r["code"] == 0, r["err"]
    assert json.loads(results[0]["out"])["eval/return_mean"] == expected[by_id]
    assert json.loads(results[2]["out"])["eval/return_mean"] == expected[by_class]
    assert json.loads(results[1]["out"])["time/steps"] == 192
    assert json.loads(results[3]["out"])["time/steps"] == 192


def test_a_python_only_run_says_why_in_eval_and_resume_from_a_fresh_process(tmp_path):
    class LocalEnv(rlp_user_envs.TinyEnv):
        pass

    with pytest.warns(run.EnvReloadWarning, match="LocalEnv defined inside a function"):
        run_dir = _trained(tmp_path, "local", LocalEnv)
    saved = yaml.safe_load(open(os.path.join(run_dir, "config.yaml")))
    assert saved["env"].startswith("rlplaybook-user/") and "inside a function" in saved["env_python_only"]
    for result in cli_in_fresh_process(["eval", run_dir], ["train", "--resume", run_dir, "--steps", "256"]):
        assert result["code"] == 2
        lines = result["err"].strip().splitlines()
        assert len(lines) == 1 and "LocalEnv defined inside a function" in lines[0]
        assert "rlplaybook.load(RUN_DIR, env=...)" in lines[0]


# ---- Tuple observations through the Dict encoders ----------------------------------------

def test_tuple_observations_train_evaluate_and_predict_through_the_dict_encoders(tmp_path):
    import rlplaybook

    summary = rlplaybook.train("ppo", "Blackjack-v1", steps=64, run_dir=str(tmp_path / "bj"), console=False,
                               **PPO_SMALL)
    assert summary["eval/episodes"] == 1 and np.isfinite(summary["eval/return_mean"])
    agent = rlplaybook.load(summary["run_dir"])
    assert list(agent.observation_space.spaces) == ["0", "1", "2"]
    raw = gym.make("Blackjack-v1")
    obs, _ = raw.reset(seed=0)
    assert isinstance(obs, tuple)
    single = agent.predict(obs)  # the env's own tuple
    assert single == agent.predict(dict(zip(["0", "1", "2"], obs))) and single in (0, 1)
    batch = tuple(np.array([v, v]) for v in obs)
    assert agent.predict(batch).tolist() == [single, single]


def test_tuple_keys_keep_the_tuple_order_past_ten_parts():
    from rlplaybook.envs.sources import TupleAsDict

    class Long(rlp_user_envs.TinyEnv):
        def __init__(self):
            super().__init__()
            self.observation_space = gym.spaces.Tuple([gym.spaces.Discrete(i + 2) for i in range(12)])

        def _obs(self):
            return tuple(range(12))

    env = TupleAsDict(Long())
    assert list(env.observation_space.spaces) == [f"{i:02d}" for i in range(12)]
    assert [env.observation_space[k].n for k in env.observation_space.spaces] == list(range(2, 14))
    obs, _ = env.reset(seed=0)
    assert [obs[k] for k in env.keys] == list(range(12))


def test_nested_spaces_in_a_dict_observation_name_the_key():
    from rlplaybook.envs.sources import check_obs_space

    space = gym.spaces.Dict({"pos": gym.spaces.Box(-1, 1, (2,)),
                             "inner": gym.spaces.Tuple([gym.spaces.Discrete(2)])})
    with pytest.raises(EnvError) as exc:
        check_obs_space(space, "my-env")
    assert "Dict observation key 'inner' is Tuple(Discrete(2))" in one_line(exc)

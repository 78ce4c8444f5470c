"""Every bad input: exit status 2, one line on stderr naming the bad value, nothing written."""

import os
import subprocess
import sys

import pytest

from rlplaybook.cli import main


def run_cli(args, tmp_path, capsys):
    code = main(args)
    captured = capsys.readouterr()
    return code, captured.out, captured.err


@pytest.mark.parametrize(
    "args,pattern",
    [
        (["train", "ppp", "--env", "CartPole-v1"], "unknown algorithm 'ppp'; did you mean 'ppo'"),
        (["train", "random", "--env", "CartPol-v1"], "unknown env id 'CartPol-v1'; did you mean 'CartPole-v1'"),
        (["train", "random", "--env", "CartPole-v1", "--set", "eval_episode=3"],
         "unknown config key .*'eval_episode'; did you mean 'eval_episodes'"),
        (["train", "random", "--env", "CartPole-v1", "--set", "n_envs=two"], "'n_envs': value 'two' is not a int"),
        (["train", "random", "--env", "CartPole-v1", "--set", "n_envs=0"], r"'n_envs': value 0 is out of range"),
        (["train", "random", "--env", "CartPole-v1", "--set", "progress=loud"], "'loud'"),
        (["train", "random", "--env", "CartPole-v1", "--steps", "0"], r"'total_steps': value 0 is out of range"),
        (["train", "random"], "no env given"),
        (["train", "random", "--env", "CartPole-v1", "--set", "env_kwargs={bogus: 1}"],
         "rejected env_kwargs {'bogus': 1}"),
        (["train", "ppo", "--env", "rlplaybook/DeepSea-v0", "--set", "int_value_head=true"],
         "int_value_head=true needs an intrinsic bonus"),
        (["train", "ppo", "--env", "rlplaybook/Hazard-v0", "--set", "cost_critic=true"],
         "cost_critic=true needs a cost limit"),
        (["train", "sac", "--env", "rlplaybook/PointHazard-v0", "--set", "cost_critic=true"],
         "cost_critic=true needs a cost limit"),
        (["train", "q-learning", "--env", "rlplaybook/Chain-v0", "--set", "env_kwargs={n_states: 0}"],
         "rejected env_kwargs {'n_states': 0}: n_states = 0"),
        (["train", "ppo", "--env", "CliffWalking-v1", "--set", "frame_stack=2"],
         "frame_stack=2 on 'CliffWalking-v1'.*Discrete"),
        (["train", "q-learning", "--env", "CartPole-v1"], "Discrete"),
        (["train", "ppo", "--env", "CartPole-v1", "--set", "clip_eps=-1"], r"'clip_eps': value -1.0 is out of range"),
        (["train", "random", "--env", "CartPole-v1", "--set", "torch_threads=2147483647"],
         r"'torch_threads': value 2147483647 is out of range"),
        (["train", "ppo", "--env", "CartPole-v1", "--set", "use_sde=true"],
         r"use_sde=true explores Box actions; this env's are Discrete\(2\)"),
        (["train", "ppo", "--env", "Pendulum-v1", "--set", "use_sde=true", "--set", "squash=true"],
         "use_sde=true needs squash=false"),
        (["train", "a2c", "--env", "Pendulum-v1", "--set", "use_sde=true", "--set", "sde_sample_freq=0"],
         r"sde_sample_freq=0 is not allowed \(allowed: -1"),
        (["train", "reinforce", "--env", "Pendulum-v1", "--set", "use_sde=true"],
         r"use_sde=true is for ppo and a2c, not reinforce"),
        (["list", "algoz"], "unknown list topic 'algoz'; did you mean 'algos'"),
        (["eval", "/nonexistent/run"], "not a run directory"),
        (["train", "random", "--env", "CartPole-v1", "--config", "/nonexistent.yaml"], "does not exist"),
    ],
)
def test_bad_input_is_one_line_exit_2_and_writes_nothing(args, pattern, tmp_path, capsys, monkeypatch):
    import re

    monkeypatch.chdir(tmp_path)
    run_dir = tmp_path / "run"
    code, out, err = run_cli([*args, "--run-dir", str(run_dir)] if args[0] == "train" else args,
                             tmp_path, capsys)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert re.search(pattern, lines[0]), lines[0]
    assert "Traceback" not in err
    assert not run_dir.exists()
    assert not (tmp_path / "runs").exists()


def test_yaml_with_python_tags_is_refused(tmp_path, capsys):
    evil = tmp_path / "evil.yaml"
    evil.write_text("seed: !!python/object/apply:os.system ['echo pwned > %s']\n" % (tmp_path / "pwned"))
    code, _, err = run_cli(["train", "random", "--env", "CartPole-v1", "--config", str(evil),
                            "--run-dir", str(tmp_path / "run")], tmp_path, capsys)
    assert code == 2 and "not safe YAML" in err
    assert not (tmp_path / "pwned").exists()


def test_config_file_with_unknown_key_names_the_file(tmp_path, capsys):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("total_step: 10\n")
    code, _, err = run_cli(["train", "random", "--env", "CartPole-v1", "--config", str(cfg),
                            "--run-dir", str(tmp_path / "run")], tmp_path, capsys)
    assert code == 2 and "c.yaml" in err and "did you mean 'total_steps'" in err


def test_existing_run_directory_is_not_clobbered(tmp_path, capsys):
    run = str(tmp_path / "run")
    assert main(["train", "random", "--env", "CartPole-v1", "--steps", "200", "--run-dir", run,
                 "--set", "tensorboard=false"]) == 0
    before = open(os.path.join(run, "metrics.jsonl")).read()
    capsys.readouterr()
    code, _, err = run_cli(["train", "random", "--env", "CartPole-v1", "--run-dir", run], tmp_path, capsys)
    assert code == 2 and "already holds a run" in err
    assert open(os.path.join(run, "metrics.jsonl")).read() == before


def test_argparse_errors_are_one_line_too():
    proc = subprocess.run([sys.executable, "-m", "rlplaybook.cli", "train", "--steps", "x"],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1 and "invalid int value: 'x'" in proc.stderr


@pytest.mark.parametrize("command", ["train", "eval", "solve", "bandit", "plot", "list", "probe"])
def test_every_command_has_help(command, capsys):
    with pytest.raises(SystemExit) as exc:
        main([command, "--help"])
    assert exc.value.code == 0
    assert "usage: rlplaybook " + command in capsys.readouterr().out


def test_train_help_lists_trainer_fields_with_defaults(capsys):
    with pytest.raises(SystemExit):
        main(["train", "--help"])
    out = capsys.readouterr().out
    for field in ("total_steps", "eval_every", "eval_episodes", "checkpoint_every", "stop_at_return",
                  "seed", "n_envs"):
        assert field in out
    assert "default 10 " in out  # eval_episodes

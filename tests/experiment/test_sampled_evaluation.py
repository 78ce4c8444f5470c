"""eval_deterministic=false: evaluation with actions sampled from the policy, from a generator
seeded by the evaluation seed. Repeatable, recorded in every result, reachable from --set,
YAML and `rlplaybook eval --sampled/--greedy`, and without any effect on training: a run
trains to the same metrics and parameters whichever mode evaluates it."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
import torch
import yaml

from rlplaybook.cli import main
from rlplaybook.core.errors import ConfigError
from rlplaybook.experiment import run
from rlplaybook.experiment.evaluation import eval_seed, evaluate

QUIET = {"tensorboard": False, "progress": "off", "alerts": False}
EVAL_KEYS = ("eval/", "time/wall_clock", "time/fps")
# the acting paths a sampled evaluation can take: the numpy mirror (plain MLP), torch with
# an observation normaliser, and torch with a GRU (its own evaluation memory)
CASES = {
    "ppo-numpy-mirror": ("ppo", {"n_steps": 64, "n_epochs": 2, "batch_size": 64}),
    "a2c-normalize-obs": ("a2c", {"normalize_obs": True, "n_steps": 8}),
    "ppo-recurrent": ("ppo", {"recurrent": True, "n_steps": 32, "n_epochs": 1, "batch_size": 64}),
    "reinforce": ("reinforce", {"episodes_per_update": 4}),
}


def metrics(run_dir):
    with open(os.path.join(run_dir, "metrics.jsonl")) as fh:
        return [json.loads(line) for line in fh]


def training_rows(rows):
    """Every metrics line but the evaluations', without wall-clock fields."""
    out = []
    for row in rows:
        if any(k.startswith("eval/") for k in row):
            continue
        out.append({k: v for k, v in row.items() if not k.startswith(EVAL_KEYS)})
    return out


def final_parameters(run_dir):
    ckpt = torch.load(os.path.join(run_dir, "checkpoints", "final.pt"), weights_only=True)
    return ckpt["agent"]["net"]


@pytest.mark.parametrize("case", sorted(CASES))
def test_the_eval_mode_does_not_change_training(case, tmp_path):
    algo, sets = CASES[case]
    summaries, dirs = {}, {}
    for mode in (True, False):
        spec = run.resolve(algo, "CartPole-v1", sets={**QUIET, **sets, "eval_every": 512, "eval_episodes": 3,
                                                      "n_envs": 2, "eval_deterministic": mode},
                           flags={"seed": 5, "total_steps": 2048})
        summaries[mode], dirs[mode] = run.train(spec, str(tmp_path / f"det{mode}"), console=False)
    greedy_rows, sampled_rows = metrics(dirs[True]), metrics(dirs[False])
    assert training_rows(greedy_rows) == training_rows(sampled_rows) and training_rows(greedy_rows)
    greedy_net, sampled_net = final_parameters(dirs[True]), final_parameters(dirs[False])
    assert greedy_net.keys() == sampled_net.keys()
    for name in greedy_net:
        if isinstance(greedy_net[name], torch.Tensor):
            assert torch.equal(greedy_net[name], sampled_net[name]), name
        else:  # the acting RNG's state (a plain dict), equal too
            assert greedy_net[name] == sampled_net[name], name
    # each evaluation line and the summary say which mode produced them
    evals = {m: [r for r in rows if "eval/return_mean" in r]
             for m, rows in ((True, greedy_rows), (False, sampled_rows))}
    assert len(evals[True]) == len(evals[False]) >= 4
    assert all(r["eval/deterministic"] is True for r in evals[True])
    assert all(r["eval/deterministic"] is False for r in evals[False])
    assert summaries[True]["eval/deterministic"] is True and summaries[False]["eval/deterministic"] is False
    with open(os.path.join(dirs[False], "summary.json")) as fh:
        assert json.load(fh)["eval/deterministic"] is False
    with open(os.path.join(dirs[False], "config.yaml")) as fh:
        assert yaml.safe_load(fh)["eval_deterministic"] is False


def test_a_sampled_evaluation_is_repeatable_and_moves_no_agent_state(tmp_path):
    spec = run.resolve("a2c", "CartPole-v1", sets={**QUIET, "normalize_obs": True, "n_steps": 8,
                                                   "n_envs": 2},
                       flags={"seed": 1, "total_steps": 256})
    _, run_dir = run.train(spec, str(tmp_path / "r"), console=False)
    _, agent, _ = run.load_run(run_dir)
    state_before = agent.state_dict()
    torch_before, numpy_before = torch.get_rng_state(), np.random.get_state()[1].copy()
    seed = eval_seed(spec.trainer.seed)
    first = evaluate(agent, spec.env, 6, seed=seed, deterministic=False)
    second = evaluate(agent, spec.env, 6, seed=seed, deterministic=False)
    other_seed = evaluate(agent, spec.env, 6, seed=seed + 1, deterministic=False)
    assert first == second and first["eval/deterministic"] is False
    assert other_seed != first
    assert torch.equal(torch.get_rng_state(), torch_before)
    assert np.array_equal(np.random.get_state()[1], numpy_before)
    after = agent.state_dict()
    assert after["rng"] == state_before["rng"] and after["steps"] == state_before["steps"]
    np.testing.assert_array_equal(after["obs_rms"]["mean"], state_before["obs_rms"]["mean"])
    assert after["obs_rms"]["count"] == state_before["obs_rms"]["count"]
    assert after["net"]["_extra_state"] == state_before["net"]["_extra_state"]  # acting RNG
    assert agent._pending is None  # no training transition was half-made


def test_rlplaybook_eval_follows_the_run_and_takes_sampled_or_greedy(tmp_path, capsys):
    run_dir = str(tmp_path / "run")
    assert main(["train", "ppo", "--env", "CartPole-v1", "--steps", "256", "--run-dir", run_dir,
                 "--set", "n_steps=64", "--set", "n_envs=2", "--set", "eval_episodes=4",
                 "--set", "eval_deterministic=false", "--set", "tensorboard=false",
                 "--set", "progress=off"]) == 0
    capsys.readouterr()
    with open(os.path.join(run_dir, "summary.json")) as fh:
        summary = json.load(fh)

    def evaluate_cli(*flags):
        assert main(["eval", run_dir, "--json", *flags]) == 0
        return json.loads(capsys.readouterr().out)

    default = evaluate_cli()
    assert default["eval/deterministic"] is False  # the run's mode
    assert default["eval/return_mean"] == summary["eval/return_mean"]  # reproduces the run's final one
    assert evaluate_cli("--sampled") == default
    greedy = evaluate_cli("--greedy")
    assert greedy["eval/deterministic"] is True
    with pytest.raises(SystemExit):
        main(["eval", run_dir, "--sampled", "--greedy"])


def test_eval_deterministic_from_yaml_and_refused_where_no_sampled_policy_exists(tmp_path):
    config = tmp_path / "c.yaml"
    config.write_text("eval_deterministic: false\n")
    assert run.resolve("ppo", "CartPole-v1", config_file=str(config)).trainer.eval_deterministic is False
    assert run.resolve("ppo", "CartPole-v1").trainer.eval_deterministic is True
    for algo in ("dqn", "sac"):
        env = "CartPole-v1" if algo == "dqn" else "Pendulum-v1"
        with pytest.raises(ConfigError) as info:
            run.resolve(algo, env, sets={"eval_deterministic": "false"})
        message = str(info.value)
        assert "\n" not in message and algo in message and "eval_deterministic" in message
        assert "ppo" in message and "a2c" in message and "reinforce" in message


def test_the_doorkey_preset_evaluates_sampled():
    pytest.importorskip("minigrid")
    spec = run.resolve("ppo", "MiniGrid-DoorKey-5x5-v0")
    assert spec.trainer.eval_deterministic is False and spec.trainer.total_steps <= 300_000

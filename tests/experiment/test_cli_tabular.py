"""The tabular commands end to end: solve, bandit, train + eval of a TD learner, plot."""

import json
import os

import numpy as np

from rlplaybook.cli import main


def run_json(args, capsys):
    assert main(args) == 0
    return json.loads(capsys.readouterr().out)


def test_solve_prints_v_policy_iterations_for_the_envs_states(capsys):
    vi = run_json(["solve", "value-iteration", "--env", "FrozenLake-v1", "--set", "gamma=0.99", "--json"], capsys)
    pi = run_json(["solve", "policy-iteration", "--env", "FrozenLake-v1", "--set", "gamma=0.99", "--json"], capsys)
    assert len(vi["V"]) == len(vi["policy"]) == 16 and vi["iterations"] > 0
    assert vi["policy"] == pi["policy"]
    np.testing.assert_allclose(vi["V"], pi["V"], atol=1e-6)
    assert vi["V"][0] > 0.5  # the known optimum of slippery FrozenLake 4x4 at gamma 0.99 is ~0.54


def test_solve_rejects_unknown_method_and_bad_gamma(capsys):
    assert main(["solve", "value-iter", "--env", "FrozenLake-v1"]) == 2
    assert "did you mean 'value-iteration'" in capsys.readouterr().err
    assert main(["solve", "value-iteration", "--env", "FrozenLake-v1", "--set", "gamma=1.5"]) == 2
    assert "'gamma': value 1.5 is out of range [0, 1]" in capsys.readouterr().err
    assert main(["solve", "value-iteration", "--env", "CartPole-v1"]) == 2
    assert "P" in capsys.readouterr().err


def test_bandit_json_has_one_value_per_step(capsys):
    out = run_json(["bandit", "--agent", "ucb", "--runs", "100", "--steps", "300", "--set", "c=2", "--json"],
                   capsys)
    assert len(out["average_reward"]) == len(out["optimal_action"]) == 300
    assert np.mean(out["optimal_action"][-50:]) > np.mean(out["optimal_action"][:10])


def test_bandit_errors_name_the_agent_and_field(capsys):
    assert main(["bandit", "--agent", "ucbb"]) == 2
    assert "did you mean 'ucb'" in capsys.readouterr().err
    assert main(["bandit", "--agent", "ucb", "--set", "epsilon=0.1"]) == 2
    assert "'epsilon'" in capsys.readouterr().err


def test_bandit_writes_a_plot(tmp_path, capsys):
    out = tmp_path / "b.png"
    assert main(["bandit", "--agent", "epsilon-greedy", "--runs", "50", "--steps", "100", "--out", str(out)]) == 0
    assert out.stat().st_size > 1000


def test_q_learning_train_eval_plot(tmp_path, capsys):
    run_dir = str(tmp_path / "ql")
    assert main(["train", "q-learning", "--env", "CliffWalking-v1", "--steps", "15000", "--run-dir", run_dir,
                 "--set", "tensorboard=false", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["eval/return_mean"] == -13.0  # the optimal 13-step path
    rows = [json.loads(line) for line in open(os.path.join(run_dir, "metrics.jsonl"))]
    episodes = [r for r in rows if "episode/return" in r]
    assert len(episodes) == summary["episodes"] and all("episode/len" in r for r in episodes)
    again = run_json(["eval", run_dir, "--json"], capsys)
    assert again["eval/return_mean"] == -13.0
    png = tmp_path / "curve.png"
    assert main(["plot", run_dir, run_dir, "--x", "episodes", "--out", str(png)]) == 0
    assert png.stat().st_size > 1000

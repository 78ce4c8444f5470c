"""Discrete CQL (discrete-cql) on a narrow CartPole-v1 dataset: 10 noise-free episodes of a
hand-written controller (offline_datasets.cartpole_controller, 500 on every episode), so the
data shows one action per state and never the other. Plain DQN trained on it (cql_alpha=0)
trusts Q on the action it never saw; the penalty takes that trust away."""

from __future__ import annotations

import json
import re

import pytest
from learning import assert_does_not_learn, assert_learns
from offline_datasets import (
    CARTPOLE,
    CARTPOLE_EXPERT,
    EXPERT,
    build_cartpole_datasets,
    build_datasets,
    dataset_root,
)

from rlplaybook.cli import main

QUIET = {"eval_every": 0}


@pytest.fixture(scope="module")
def cartpole_data(tmp_path_factory):
    # and Pendulum (Box) datasets, for the error cases
    yield from dataset_root(tmp_path_factory, build_cartpole_datasets, lambda: build_datasets(expert_episodes=4))


@pytest.mark.slow
def test_discrete_cql_clones_the_narrow_expert_where_naive_offline_dqn_falls(cartpole_data):
    """1,500 gradient steps, DQN's defaults (64x64, Adam 1e-4, batch 32), seeds 0-2. Measured:
    CQL (alpha 1) 500 / 500 / 500; cql_alpha=0, plain DQN on the same data, 9.5 / 9.4 / 8.9
    (one action everywhere: the unseen action's Q is never corrected)."""
    sets = {**QUIET, "dataset": CARTPOLE_EXPERT}
    assert_learns("discrete-cql", CARTPOLE, steps=1_500, median=475, floor=400, sets=sets)
    assert_does_not_learn("discrete-cql", CARTPOLE, steps=1_500, median=100, ceiling=200,
                          sets={**sets, "cql_alpha": 0.0})


def test_a_run_logs_the_gap_and_reloads_for_evaluation(cartpole_data, tmp_path, capsys):
    run_dir = tmp_path / "run"
    args = ["train", "discrete-cql", "--dataset", CARTPOLE_EXPERT, "--steps", "200", "--run-dir", str(run_dir),
            "--set", "log_every=100", "--set", "tensorboard=false", "--set", "eval_episodes=2",
            "--set", "normalize_obs=true"]
    assert main(args) == 0, capsys.readouterr().err
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    logged = next(r for r in rows if "cql/conservative_gap" in r)
    assert logged["time/steps"] == 100 and logged["cql/conservative_gap"] > 0
    assert 0.0 <= logged["offline/action_match"] <= 1.0 and "dqn/loss" in logged
    summary = json.loads((run_dir / "summary.json").read_text())
    capsys.readouterr()
    assert main(["eval", str(run_dir), "--json"]) == 0
    again = json.loads(capsys.readouterr().out)
    assert again["eval/return_mean"] == summary["eval/return_mean"]  # normalised states, reloaded


@pytest.mark.parametrize("args,pattern", [
    (["discrete-cql", "--dataset", EXPERT],
     r"discrete-cql needs a Discrete action space, got Box\(-2\.0, 2\.0, \(1,\), float32\) \(for Box actions: cql\)"),
    (["cql", "--dataset", CARTPOLE_EXPERT],
     r"cql needs a 1-D Box action space, got Discrete\(2\) \(for Discrete actions: discrete-cql\)"),
    (["td3bc", "--dataset", CARTPOLE_EXPERT], r"td3bc needs a 1-D Box action space.*discrete-cql"),
    (["discrete-cql", "--dataset", CARTPOLE_EXPERT, "--set", "prioritized=true"],
     r"discrete-cql learns from a dataset's one-step transitions, sampled uniformly: prioritized=true "
     r"does not apply \(allowed: prioritized=false\)"),
    (["discrete-cql", "--dataset", CARTPOLE_EXPERT, "--set", "bootstrap_heads=5"],
     r"bootstrap_heads=5 does not apply \(allowed: bootstrap_heads=1\)"),
    (["iql", "--dataset", EXPERT, "--set", "n_step=3"], r"iql learns from .*: n_step=3 does not apply"),
])
def test_the_wrong_family_or_a_replay_only_setting_is_one_line(args, pattern, cartpole_data, tmp_path, capsys):
    run_dir = tmp_path / "run"
    assert main(["train", *args, "--run-dir", str(run_dir)]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and re.search(pattern, lines[0]), lines
    assert not run_dir.exists()

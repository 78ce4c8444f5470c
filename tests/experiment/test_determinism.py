"""Same seed, same config, CPU: identical metrics.jsonl apart from wall-clock fields."""

import json
import os

import pytest

from rlplaybook.experiment import run

WALL_CLOCK = {"time/wall_clock", "time/fps"}

CASES = {
    "random": ("CartPole-v1", 2_000, {}),
    "q-learning": ("FrozenLake-v1", 3_000, {}),
    "ppo": ("CartPole-v1", 4_096, {"n_steps": 64, "n_epochs": 2}),
    "a2c": ("CartPole-v1", 2_000, {}),
    "reinforce": ("CartPole-v1", 3_000, {}),
}


def metrics_without_wall_clock(run_dir):
    rows = [json.loads(line) for line in open(os.path.join(run_dir, "metrics.jsonl"))]
    return [{k: v for k, v in r.items() if k not in WALL_CLOCK} for r in rows]


@pytest.mark.parametrize("algo", sorted(CASES))
def test_two_runs_with_one_seed_log_identical_metrics(algo, tmp_path):
    env, steps, sets = CASES[algo]
    dirs = []
    for i in range(2):
        spec = run.resolve(algo, env, sets={"tensorboard": False, "eval_every": steps // 2, **sets},
                           flags={"seed": 7, "total_steps": steps})
        _, run_dir = run.train(spec, str(tmp_path / f"run{i}"), console=False)
        dirs.append(run_dir)
    first, second = (metrics_without_wall_clock(d) for d in dirs)
    assert len(first) >= 2
    assert first == second


def test_a_different_seed_gives_different_metrics(tmp_path):
    out = []
    for seed in (1, 2):
        spec = run.resolve("random", "CartPole-v1", sets={"tensorboard": False},
                           flags={"seed": seed, "total_steps": 2_000})
        _, run_dir = run.train(spec, str(tmp_path / f"s{seed}"), console=False)
        out.append(metrics_without_wall_clock(run_dir))
    assert out[0] != out[1]

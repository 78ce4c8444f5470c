"""An offline run is a run: the run directory of an online one, `time/steps` counting
gradient steps, the offline diagnostics in metrics.jsonl, greedy evaluation in the dataset's
env, and a resume that continues exactly (the dataset collector's sampling included)."""

from __future__ import annotations

import json
import os

import pytest
from offline_datasets import EXPERT, MIXED, PENDULUM

from rlplaybook.experiment import run

QUIET = {
    "tensorboard": False,
    "progress": "off",
    "eval_episodes": 1,
    "hidden_sizes": (16,),
    "batch_size": 32,
    "log_every": 20,
}
WALL_CLOCK = {"time/wall_clock", "time/fps"}
WATCHED = {  # what each algorithm's metric lines must carry
    "bc": {"bc/loss", "offline/bc_mse"},
    "td3bc": {"td3bc/bc_loss", "td3bc/lambda", "offline/q_data_mean", "offline/q_policy_mean"},
    "iql": {
        "iql/adv_weight_mean",
        "iql/adv_weight_max",
        "iql/weight_clipped_fraction",
        "offline/q_data_mean",
        "offline/q_policy_mean",
    },
    "cql": {"cql/conservative_gap", "offline/q_data_mean", "offline/q_policy_mean", "offline/bc_mse"},
}


def rows(run_dir):
    with open(os.path.join(run_dir, "metrics.jsonl")) as fh:
        return [json.loads(line) for line in fh]


@pytest.mark.parametrize("algo", sorted(WATCHED))
def test_an_offline_run_has_the_run_directory_and_the_watched_metrics(algo, datasets, tmp_path):
    sets = {**QUIET, "dataset": EXPERT, "eval_every": 50, **({"n_actions": 2} if algo == "cql" else {})}
    spec = run.resolve(algo, None, sets=sets, flags={"seed": 0, "total_steps": 100})
    assert spec.env == PENDULUM  # the dataset's env
    summary, run_dir = run.train(spec, str(tmp_path / algo), console=False)
    assert {"config.yaml", "metrics.jsonl", "summary.json", "checkpoints"} <= set(os.listdir(run_dir))
    assert summary["time/steps"] == 100
    assert summary["offline/dataset"] == EXPERT and summary["eval/episodes"] == 1
    lines = rows(run_dir)
    updates = [r for r in lines if "optim/gradient_steps" in r]
    assert [r["time/steps"] for r in updates] == [20, 40, 60, 80, 100]
    assert all(r["optim/gradient_steps"] == r["time/steps"] for r in updates)  # one step per Trainer step
    assert WATCHED[algo] <= set(updates[-1]), sorted(updates[-1])
    assert not any(k.startswith("replay/") for r in updates for k in r)
    assert [r["time/steps"] for r in lines if "eval/return_mean" in r] == [50, 100]


def test_an_offline_run_resumes_exactly(datasets, tmp_path):
    sets = {**QUIET, "dataset": MIXED, "checkpoint_every": 60}
    whole = run.resolve("td3bc", None, sets=sets, flags={"seed": 3, "total_steps": 120})
    _, whole_dir = run.train(whole, str(tmp_path / "whole"), console=False)
    half = run.resolve("td3bc", None, sets=sets, flags={"seed": 3, "total_steps": 60})
    _, half_dir = run.train(half, str(tmp_path / "half"), console=False)
    run.resume(half_dir, total_steps=120, console=False)

    def strip(lines):
        return [
            {k: v for k, v in r.items() if k not in WALL_CLOCK and not k.startswith("event/")}
            for r in lines
            if not any(k.startswith("event/") for k in r)
        ]

    # the first run's final evaluation at 60 is a line the whole run does not have
    resumed = [r for r in strip(rows(half_dir)) if not (r["time/steps"] == 60 and "eval/return_mean" in r)]
    assert resumed == [
        r for r in strip(rows(whole_dir)) if not (r["time/steps"] == 60 and "eval/return_mean" in r)
    ]


def test_a_trained_offline_run_evaluates_and_exports_without_its_dataset(datasets, tmp_path, monkeypatch):
    import numpy as np

    import rlplaybook
    from rlplaybook.core.errors import ConfigError

    spec = run.resolve("td3bc", None, sets={**QUIET, "dataset": EXPERT}, flags={"seed": 0, "total_steps": 40})
    _, run_dir = run.train(spec, str(tmp_path / "run"), console=False)
    obs = np.array([1.0, 0.0, 0.0], dtype=np.float32)
    before = rlplaybook.load(run_dir).predict(obs)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "elsewhere"))  # the dataset is gone
    assert rlplaybook.load(run_dir).predict(obs) == pytest.approx(before)  # normalisation from the checkpoint
    assert run.evaluate_run(run_dir, episodes=1)["eval/episodes"] == 1
    from rlplaybook.experiment.export import export_run

    model = export_run(run_dir, str(tmp_path / "model.pt"))
    assert rlplaybook.load(model).predict(obs) == pytest.approx(before)
    with pytest.raises(ConfigError, match=r"unknown dataset 'test/pendulum-expert-v0'"):
        run.resume(run_dir, total_steps=80, console=False)  # learning more needs the data

"""Sweeps from the CLI: 5 seeds in a local process pool, a failing trial reported while the
others finish, a re-run that skips finished trials, and bad input refused before anything
is written."""

from __future__ import annotations

import json
import os

import pytest

from rlplaybook import cli
from rlplaybook.core.errors import ConfigError
from rlplaybook.experiment.sweep import parse_grid, split_values, sweep

BASE = ["--env", "CartPole-v1", "--steps", "300", "--set", "eval_episodes=2", "--set", "tensorboard=false"]


def manifest(sweep_dir):
    return json.load(open(os.path.join(sweep_dir, "sweep.json")))


@pytest.mark.slow
def test_local_sweep_five_seeds_failure_and_resume(tmp_path, capsys):
    sweep_dir = str(tmp_path / "sw")
    # env_kwargs={bogus: 1} resolves (a mapping) but CartPole rejects it when the trial builds it
    args = ["sweep", "random", *BASE, "--seeds", "5", "--workers", "2", "--sweep-dir", sweep_dir,
            "--grid", "env_kwargs={},{bogus: 1}"]
    assert cli.main(args) == 1  # a failed trial makes the exit status non-zero
    out = capsys.readouterr()
    m = manifest(sweep_dir)
    by_status = {}
    for t in m["trials"]:
        by_status.setdefault(t["status"], []).append(t)
    assert len(by_status["done"]) == 5 and len(by_status["failed"]) == 5
    assert {t["seed"] for t in by_status["done"]} == {0, 1, 2, 3, 4}
    assert all("bogus" in t["error"] for t in by_status["failed"])
    assert "FAILED" in out.out and "5 done, 5 failed" in out.out
    assert out.err.count("] done ") == 5 and out.err.count("] failed ") == 5  # per-trial status
    for t in by_status["done"]:
        run_dir = os.path.join(sweep_dir, t["run_dir"])
        summary = json.load(open(os.path.join(run_dir, "summary.json")))
        assert summary == t["summary"] and summary["time/steps"] == 300
        assert "memory/peak_rss_mb" in summary
    seeds_returns = {t["seed"]: t["summary"]["eval/return_mean"] for t in by_status["done"]}
    assert len(set(seeds_returns.values())) > 1  # five seeds really differ
    stamps = {t["name"]: os.path.getmtime(os.path.join(sweep_dir, t["run_dir"], "summary.json"))
              for t in by_status["done"]}

    # re-run: finished trials are skipped, untouched; the failed ones are retried
    assert cli.main(args) == 1
    err = capsys.readouterr().err
    assert "5 finished trial(s) skipped, 5 to run" in err
    m2 = manifest(sweep_dir)
    assert sorted(t["status"] for t in m2["trials"]) == ["failed"] * 5 + ["skipped"] * 5
    for t in m2["trials"]:
        if t["status"] == "skipped":
            path = os.path.join(sweep_dir, t["run_dir"], "summary.json")
            assert os.path.getmtime(path) == stamps[t["name"]]


def test_grid_parsing_keeps_bracketed_commas():
    assert split_values("1e-3,3e-4") == ["1e-3", "3e-4"]
    assert split_values("[64,64],[32, 32],{a: 1, b: 2}") == ["[64,64]", "[32, 32]", "{a: 1, b: 2}"]
    assert parse_grid(["lr=1e-3,3e-4", "hidden_sizes=[64,64],[32]"]) == {
        "lr": ["1e-3", "3e-4"], "hidden_sizes": ["[64,64]", "[32]"]}


@pytest.mark.parametrize("kwargs,match", [
    ({"backend": "slurm"}, "sweep backend 'slurm'"),
    ({"seeds": 0}, "--seeds 0"),
    ({"workers": 0}, "--workers 0"),
    ({"address": "ray://x:10001"}, "needs --backend ray"),
    ({"grid": {"lrr": ["1", "2"]}}, "lrr"),
    ({"grid": {"lr": ["fast"]}}, "'fast'"),
    ({"grid": {"lr": ["-1"]}}, "out of range"),
    ({"cpus_per_trial": 0}, "--cpus-per-trial"),
])
def test_bad_sweeps_fail_before_writing(tmp_path, kwargs, match):
    sweep_dir = tmp_path / "sw"
    args = {"algo": "ppo", "env": "CartPole-v1", "seeds": 2, "sweep_dir": str(sweep_dir), **kwargs}
    with pytest.raises(ConfigError, match=match):
        sweep(**args)
    assert not sweep_dir.exists()


@pytest.mark.parametrize("grid,match", [("lr", "key=v1,v2"), ("lr=", "key=v1,v2"),
                                        ("seed=1,2", "--seeds"), ("lr=1,,2", "empty value")])
def test_bad_grid_syntax(grid, match):
    with pytest.raises(ConfigError, match=match):
        parse_grid([grid])


def test_cli_reports_bad_sweep_in_one_line(tmp_path, capsys):
    assert cli.main(["sweep", "ppo", "--env", "CartPole-v1", "--backend", "rayy",
                     "--sweep-dir", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "did you mean 'ray'" in err
    assert not (tmp_path / "x").exists()


def test_sweep_dir_of_another_sweep_is_refused(tmp_path):
    sweep_dir = tmp_path / "sw"
    sweep_dir.mkdir()
    (sweep_dir / "sweep.json").write_text(json.dumps({"algo": "dqn", "env": "CartPole-v1", "trials": []}))
    with pytest.raises(ConfigError, match="holds a sweep of dqn"):
        sweep("ppo", "CartPole-v1", seeds=1, sweep_dir=str(sweep_dir))

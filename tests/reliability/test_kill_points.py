"""SIGKILL at every write point of a run, then `--resume`: metrics.jsonl and summary.json end
identical to an uninterrupted run's (wall-clock and memory aside) and no temp file is left.

The kill comes from inside (`RLPLAYBOOK_FAILPOINT`, core/failpoints.py), so it lands exactly
between the two halves of a write, which a timer-driven kill hits only by luck."""

import json
import os
import signal
import subprocess

import pytest
from helpers import ENV, cli, metric_rows

VOLATILE = {"time/wall_clock", "time/fps", "memory/peak_rss_mb"}
ARGS = ["--steps", "1536", "--seed", "2", "--set", "n_envs=2", "--set", "n_steps=64",
        "--set", "n_epochs=2", "--set", "checkpoint_every=256", "--set", "keep_checkpoints=2",
        "--set", "eval_every=512", "--set", "eval_episodes=2", "--set", "tensorboard=false",
        "--set", "progress=off"]
POINTS = [
    "before_rename@step_*.pt#3",   # a checkpoint's temp file complete, not renamed
    "after_rename@step_*.pt#3",    # renamed, the oldest not yet pruned
    "metrics_line@metrics.jsonl#9",  # half a metrics line on disk
    "before_rename@final.pt",      # the final evaluation logged, final.pt not in place
    "after_rename@final.pt",       # final.pt in place, summary.json not written
    "before_rename@summary.json",  # summary.json's temp file complete, not renamed
]


def train(run_dir, failpoint=None, resume=False):
    env = dict(ENV)
    if failpoint:
        env["RLPLAYBOOK_FAILPOINT"] = failpoint
    args = ["train", "--resume", str(run_dir)] if resume else \
        ["train", "ppo", "--env", "CartPole-v1", "--run-dir", str(run_dir), *ARGS]
    return subprocess.run(cli(*args), env=env, capture_output=True, text=True, timeout=300)


def summary(run_dir):
    with open(os.path.join(run_dir, "summary.json"), encoding="utf-8") as fh:
        data = json.load(fh)
    return {k: v for k, v in data.items() if k not in VOLATILE}


def temp_files(run_dir):
    return [os.path.join(folder, n) for folder, _, names in os.walk(run_dir) for n in names
            if n.startswith(".tmp-")]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("reference") / "run"
    done = train(run_dir)
    assert done.returncode == 0, done.stderr
    return run_dir


@pytest.mark.slow
@pytest.mark.parametrize("point", POINTS)
def test_a_kill_at_any_write_point_then_resume_matches_an_uninterrupted_run(point, reference, tmp_path):
    run_dir = tmp_path / "run"
    killed = train(run_dir, failpoint=point)
    assert killed.returncode == -signal.SIGKILL, f"never reached {point}: {killed.stderr}"
    resumed = train(run_dir, resume=True)
    assert resumed.returncode == 0, resumed.stderr
    assert "approximate resume" not in resumed.stderr
    assert metric_rows(run_dir) == metric_rows(reference)  # no line lost, doubled or different
    assert summary(run_dir) == summary(reference)
    assert not temp_files(run_dir)
    assert sorted(os.listdir(run_dir / "checkpoints")) == sorted(os.listdir(reference / "checkpoints"))
    again = train(run_dir, resume=True)  # and resuming the finished run changes nothing
    assert again.returncode == 0 and "already finished" in again.stderr
    assert metric_rows(run_dir) == metric_rows(reference)

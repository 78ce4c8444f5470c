"""SIGINT / SIGTERM: the current update finishes, a checkpoint is written, the process
exits 0 with the command that resumes it, and that command continues the run."""

import json
import os
import signal
import time

import pytest
import torch
from helpers import metric_rows, run_cli, start


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_stop_signal_checkpoints_and_tells_how_to_resume(sig, tmp_path):
    run_dir = tmp_path / "run"
    proc = start("train", "ppo", "--env", "CartPole-v1", "--steps", "10000000", "--run-dir", str(run_dir),
                 "--set", "n_steps=32", "--set", "n_envs=2", "--set", "tensorboard=false",
                 "--set", "progress=off", "--json")
    metrics = run_dir / "metrics.jsonl"
    deadline = time.monotonic() + 120
    while not (metrics.exists() and metrics.stat().st_size > 0):  # training is under way
        assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read()
        time.sleep(0.01)
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert f"interrupted by {sig.name}" in err
    assert f"resume with: rlplaybook train --resume {run_dir}" in err
    summary = json.loads(out)
    steps = summary["time/steps"]
    assert summary["stop_reason"].startswith(f"interrupted by {sig.name}")
    names = os.listdir(run_dir / "checkpoints")
    assert f"step_{steps:012d}.pt" in names and "final.pt" not in names
    ckpt = torch.load(run_dir / "checkpoints" / f"step_{steps:012d}.pt", weights_only=True)
    # the update in flight was finished: the rollout buffer is between updates or filling
    assert ckpt["agent"]["updates"] >= 1 and metric_rows(run_dir)[-1]["time/steps"] <= steps

    resumed = run_cli("train", "--resume", str(run_dir), "--steps", str(steps + 256), "--json")
    assert resumed.returncode == 0, resumed.stderr
    assert json.loads(resumed.stdout)["time/steps"] == steps + 256
    assert "approximate resume" not in resumed.stderr

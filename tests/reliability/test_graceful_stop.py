"""SIGINT / SIGTERM: the current update finishes, a checkpoint is written, the process
exits 0 with the command that resumes it, and that command continues the run. An env step
that hangs is abandoned step_timeout seconds after the signal (one line, exit 2); a second
signal exits at once (one line, exit 128 + signal)."""

import json
import os
import re
import signal
import subprocess
import sys
import time

import pytest
import torch
from helpers import ENV, metric_rows, run_cli, start


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_stop_signal_checkpoints_and_tells_how_to_resume(sig, tmp_path):
    run_dir = tmp_path / "run"
    proc = start("train", "ppo", "--env", "CartPole-v1", "--steps", "4096", "--run-dir", str(run_dir),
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

    assert steps < 4096
    resumed = run_cli("train", "--resume", str(run_dir), "--json")  # --steps may only extend
    assert resumed.returncode == 0, resumed.stderr
    assert json.loads(resumed.stdout)["time/steps"] == 4096
    assert "approximate resume" not in resumed.stderr


# A CartPole whose env 1 hangs in its step 40 (a sleep or a busy Python loop), in the CLI
# process itself: a sync vector env steps it in the trainer's thread.
HANGING_CLI = '''
import sys, time
import gymnasium as gym
from gymnasium.envs.classic_control import CartPoleEnv

class HangingCartPole(CartPoleEnv):
    def __init__(self, how="sleep", marker=""):
        super().__init__()
        self.how, self.marker, self.t, self.me = how, marker, 0, None

    def reset(self, **kwargs):
        if self.me is None:  # run with --seed 11: env i is reset with seed 11 + i
            self.me = (kwargs.get("seed") or 0) - 11
        return super().reset(**kwargs)

    def step(self, action):
        self.t += 1
        if self.me == 1 and self.t == 40:
            open(self.marker, "w").close()
            if self.how == "sleep":
                time.sleep(10**6)
            while True:
                pass
        return super().step(action)

gym.register("reliability/HangingCartPole-v0", entry_point=HangingCartPole, max_episode_steps=200)
from rlplaybook.cli import main
sys.exit(main(sys.argv[1:]))
'''


def start_hanging_run(tmp_path, how, *sets):
    """A run that checkpoints every 32 steps (2 envs) until env 1 hangs at trainer step 78;
    returns once it hangs."""
    script, marker = tmp_path / "hanging_cli.py", tmp_path / "hung"
    script.write_text(HANGING_CLI)
    proc = subprocess.Popen(
        [sys.executable, str(script), "train", "random", "--env", "reliability/HangingCartPole-v0",
         "--seed", "11", "--steps", "100000", "--run-dir", str(tmp_path / "run"), "--set", "n_envs=2",
         "--set", "checkpoint_every=32", "--set", "tensorboard=false", "--set", "progress=off",
         "--set", f"env_kwargs={{how: {how}, marker: {marker}}}", *sets],
        env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not marker.exists():
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.02)
    return proc


@pytest.mark.slow
@pytest.mark.parametrize("how,sig,vectorization", [("sleep", signal.SIGTERM, "sync"),
                                                   ("busy", signal.SIGINT, "sync"),
                                                   ("sleep", signal.SIGTERM, "async")])
def test_a_stop_signal_ends_a_hung_env_step_within_step_timeout(how, sig, vectorization, tmp_path):
    proc = start_hanging_run(tmp_path, how, "--set", "step_timeout=2", "--set",
                             f"vectorization={vectorization}")
    sent = time.monotonic()
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    took = time.monotonic() - sent
    assert proc.returncode == 2, err
    assert took < 2 + 8, f"stopped {took:.1f}s after {sig.name}"  # step_timeout + exit, loaded CI
    lines = err.strip().splitlines()
    assert len(lines) == 2, err  # "still in step 40; waiting" after 1 s, then the error
    if vectorization == "async":  # the worker's own step_timeout (from the step's start) or the
        # signal's (from the signal, sent right after): whichever comes first; both 2 s
        assert re.search(r"no answer within step_timeout=2.0s|hung in its step at trainer step 78: "
                         r"no result 2.0s after SIGTERM", lines[1]), lines[1]
        return
    assert took >= 2, "the env step was not given step_timeout seconds"
    env = "env 1 (reliability/HangingCartPole-v0)"
    assert lines[0].startswith(f"rlplaybook: {sig.name}: {env} is still in step 40; waiting up to "
                               "step_timeout=2s"), lines[0]
    ckpt = tmp_path / "run" / "checkpoints" / "step_000000000064.pt"
    assert lines[1].startswith(f"rlplaybook: error: {env} hung in step 40: no result "), lines[1]
    assert lines[1].endswith(f"after {sig.name} (step_timeout=2s) (trainer step 78); the run stops "
                             f"without a new checkpoint (the env is mid-step): the last checkpoint, "
                             f"{ckpt}, is intact; resume with: rlplaybook train --resume "
                             f"{tmp_path / 'run'}"), lines[1]
    assert torch.load(ckpt, weights_only=True)["steps"] == 64
    assert sorted(os.listdir(ckpt.parent)) == ["step_000000000032.pt", "step_000000000064.pt"]


@pytest.mark.slow
@pytest.mark.parametrize("vectorization", ["sync", "async"])
def test_a_second_signal_exits_at_once(vectorization, tmp_path):
    proc = start_hanging_run(tmp_path, "sleep", "--set", "step_timeout=600", "--set",
                             f"vectorization={vectorization}")
    proc.send_signal(signal.SIGTERM)
    time.sleep(0.2)
    sent = time.monotonic()
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    took = time.monotonic() - sent
    assert proc.returncode == 128 + signal.SIGINT, err
    assert took < 5, f"exited {took:.1f}s after the second signal"
    last = [line for line in err.splitlines() if "waiting up to" not in line]
    ckpt = tmp_path / "run" / "checkpoints" / "step_000000000064.pt"
    assert last == [f"rlplaybook: second signal (SIGINT): exiting at once at trainer step 78 without "
                    f"a checkpoint; the last checkpoint, {ckpt}, is intact; resume with: rlplaybook "
                    f"train --resume {tmp_path / 'run'}"], err
    if vectorization == "async":  # its workers went with it (the hung one sleeps for 10**6 s)
        time.sleep(0.5)
        assert not [p for p in os.listdir("/proc") if p.isdigit() and _cmdline(p).find(str(tmp_path)) >= 0]


def _cmdline(pid):
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as fh:
            return fh.read().decode(errors="replace")
    except OSError:
        return ""

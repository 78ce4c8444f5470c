"""`--ray-workers` runs through the Trainer's own loop (the collector seam): exact resume after a
SIGKILL, a dead or hung runner replaced without stopping the run, and eval_every /
checkpoint_every / stop_at_return honoured, in a run directory laid out like a local one.

One local Ray (loopback only) serves the module: runs in this process use it directly, CLI
subprocesses join it through RAY_ADDRESS (starting a Ray costs tens of seconds here)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys

import pytest

ray = pytest.importorskip("ray")
sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "reliability"))
from helpers import ENV, assert_same_state, cli, final_checkpoint, metric_rows  # noqa: E402

from rlplaybook.experiment import run  # noqa: E402
from rlplaybook.experiment.callbacks import Callback  # noqa: E402

QUIET = {"tensorboard": False, "progress": "off", "eval_episodes": 2}
# algo, env, --set overrides: 2 runners x 2 envs, a few seconds of training each
CASES = {
    "ppo": ("CartPole-v1", 2048, ["n_envs=4", "n_steps=64", "n_epochs=2", "checkpoint_every=512",
                                  "eval_every=1024"]),
    "sac": ("Pendulum-v1", 1024, ["n_envs=2", "learning_starts=128", "batch_size=64", "buffer_size=4000",
                                  "hidden_sizes=64,64", "log_every=128", "ray_collect_steps=32",
                                  "checkpoint_every=256", "eval_every=512"]),
}


@pytest.fixture(scope="module")
def cluster():
    from rlplaybook.distributed.local_ray import ray_init

    started = not ray.is_initialized()
    ray_init(None, num_cpus=4)
    yield ray.get_runtime_context().gcs_address
    if started:
        ray.shutdown()


def train_args(algo, run_dir):
    env, steps, sets = CASES[algo]
    args = ["train", algo, "--env", env, "--seed", "3", "--steps", str(steps), "--ray-workers", "2",
            "--run-dir", str(run_dir), "--set", "keep_checkpoints=2"]
    for key, value in QUIET.items():
        args += ["--set", f"{key}={str(value).lower()}"]
    for s in sets:
        args += ["--set", s]
    return args


def cli_run(args, address, failpoint=None):
    env = {**ENV, "RAY_ADDRESS": address}
    if failpoint:
        env["RLPLAYBOOK_FAILPOINT"] = failpoint
    return subprocess.run(cli(*args), env=env, capture_output=True, text=True, timeout=300)


@pytest.mark.slow
@pytest.mark.parametrize("algo", sorted(CASES))
def test_a_sigkilled_distributed_run_resumes_to_the_uninterrupted_runs_parameters(algo, tmp_path, cluster):
    reference = cli_run(train_args(algo, tmp_path / "reference"), cluster)
    assert reference.returncode == 0, reference.stderr
    killed_dir = tmp_path / "killed"
    # killed right after its second step checkpoint is in place: the runners die with it
    killed = cli_run(train_args(algo, killed_dir), cluster, failpoint="after_rename@step_*.pt#2")
    assert killed.returncode == -signal.SIGKILL, killed.stderr
    assert not (killed_dir / "checkpoints" / "final.pt").exists()
    resumed = cli_run(["train", "--resume", str(killed_dir)], cluster)
    assert resumed.returncode == 0, resumed.stderr
    assert "approximate resume" not in resumed.stderr

    expected, got = metric_rows(tmp_path / "reference"), metric_rows(killed_dir)
    assert any("eval/return_mean" in r for r in expected[:-1])  # eval_every, not only the final one
    assert got == expected  # no duplicated, lost or different lines
    a, b = final_checkpoint(tmp_path / "reference"), final_checkpoint(killed_dir)
    assert_same_state(a["agent"], b["agent"])  # the learner: networks, optimizers, rngs, replay
    assert_same_state(a["trainer"], b["trainer"])  # every runner's envs, agent and rngs included
    assert len(a["trainer"]["env"]["runners"]) == 2
    again = cli_run(["train", "--resume", str(killed_dir)], cluster)
    assert again.returncode == 0 and "already finished" in again.stderr


class Sabotage(Callback):
    """At step `at`, does `how` to runner 0's process: SIGKILL (dead) or SIGSTOP (hung)."""

    def __init__(self, at: int, how: signal.Signals) -> None:
        self.at, self.how, self.pid = at, how, None

    def next_due(self, trainer):
        return self.at if self.pid is None else None

    def on_steps(self, trainer):
        runner = trainer.collector.runners[0]
        self.pid = ray.get(runner.pid.remote())
        os.kill(self.pid, self.how)


@pytest.mark.slow
@pytest.mark.parametrize("how", [signal.SIGKILL, signal.SIGSTOP], ids=["dead", "hung"])
def test_a_dead_or_hung_runner_is_replaced_and_the_run_goes_on(how, tmp_path, cluster, capsys):
    spec = run.resolve("ppo", "CartPole-v1", sets={**QUIET, "n_envs": 4, "n_steps": 32, "n_epochs": 1,
                                                   "ray_workers": 2, "ray_timeout": 5.0},
                       flags={"seed": 0, "total_steps": 1024})
    sabotage = Sabotage(256, how)
    summary, run_dir = run.train(spec, str(tmp_path / "run"), callbacks=[sabotage], console=False)
    try:
        assert summary["time/steps"] == 1024 and "eval/return_mean" in summary
        assert summary["ray/runner_restarts"] == 1 and summary["ray/dropped_rollouts"] == 1
        rows = [json.loads(line) for line in open(os.path.join(run_dir, "metrics.jsonl"))]
        fault = [r for r in rows if "ray/runner_restarts" in r]
        assert len(fault) == 1 and fault[0]["ray/dropped_rollouts"] == 1
        why = "died (ActorDiedError)" if how == signal.SIGKILL else "took longer than ray_timeout=5s"
        assert (f"Ray runner 0 {why} at step 256; replaced it (1 of ray_restarts=3); its round is "
                "collected again") in capsys.readouterr().err
    finally:
        if how == signal.SIGSTOP:
            _reap(sabotage.pid)


def _reap(pid):
    try:
        os.kill(pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


@pytest.mark.slow
def test_eval_checkpoints_and_early_stop_work_with_ray_workers_as_locally(tmp_path, cluster):
    """stop_at_return=0 stops at the first evaluation (every return is >= 0): that evaluation,
    its step checkpoint and the stop reason are there, and the run directory holds what a
    local run with the same settings holds."""
    sets = {**QUIET, "n_envs": 4, "n_steps": 64, "n_epochs": 1, "eval_every": 512,
            "checkpoint_every": 512, "stop_at_return": 0.0, "keep_checkpoints": 5}
    layouts = {}
    for workers in (2, 0):
        spec = run.resolve("ppo", "CartPole-v1", sets={**sets, "ray_workers": workers},
                           flags={"seed": 1, "total_steps": 4096})
        summary, run_dir = run.train(spec, str(tmp_path / f"w{workers}"), console=False)
        assert summary["time/steps"] == 512
        assert "stop_at_return 0 at step 512" in summary["stop_reason"]
        rows = [json.loads(line) for line in open(os.path.join(run_dir, "metrics.jsonl"))]
        assert [r["time/steps"] for r in rows if "eval/return_mean" in r] == [512]
        layouts[workers] = sorted(os.path.relpath(os.path.join(d, n), run_dir)
                                  for d, _, names in os.walk(run_dir) for n in names)
    assert layouts[2] == layouts[0]
    assert "checkpoints/step_000000000512.pt" in layouts[2] and "checkpoints/final.pt" in layouts[2]
    ckpt = final_checkpoint(tmp_path / "w2")
    assert ckpt["trainer"]["steps"] == 512 and ckpt["summary"]["distributed/workers"] == 2


def test_a_cli_run_with_ray_workers_records_them_for_resume(tmp_path):
    spec = run.resolve("ppo", "CartPole-v1", flags={"ray_workers": 2, "total_steps": 64})
    assert spec.to_dict()["ray_workers"] == 2  # config.yaml carries it, so --resume rebuilds runners
    assert run.resolve("ppo", "CartPole-v1").to_dict()["ray_workers"] == 0


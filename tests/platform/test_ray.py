"""A 5-seed sweep from the CLI and `train --ray-workers` on one local Ray cluster (started once
for this module), which listens on loopback only: `ss -ltnp` (or /proc) is read every 0.5 s
while the module runs, for this process and everything below it (GCS, raylet, workers)."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import threading

import pytest

from rlplaybook import cli
from rlplaybook.distributed.local_ray import descendants, listening_sockets

ray = pytest.importorskip("ray")
LOOPBACK = ("127.", "::1", "::ffff:127.")


def listening(pid: int) -> set[tuple[str, int, str, int]]:
    """{(process, pid, ip, port)} of the TCP sockets listening in `pid` and its descendants."""
    if shutil.which("ss") is None:
        return set(listening_sockets(pid))
    pids, out = set(descendants(pid)), set()
    for line in subprocess.run(["ss", "-Hltnp"], capture_output=True, text=True, check=True).stdout.splitlines():
        ip, _, port = line.split()[3].rpartition(":")
        for name, p in re.findall(r'\("([^"]*)",pid=(\d+)', line):
            if int(p) in pids:
                out.add((name, int(p), ip.strip("[]").split("%")[0], int(port)))
    return out


class Watch(threading.Thread):
    def __init__(self) -> None:
        super().__init__(daemon=True)
        self.seen: set = set()
        self.done = threading.Event()

    def run(self) -> None:
        while not self.done.is_set():
            self.seen |= listening(os.getpid())
            self.done.wait(0.5)

    def assert_loopback_only(self, *processes: str) -> None:
        """Every socket seen so far is on loopback, among them ones of `processes` (so Ray's
        processes were there to be looked at)."""
        seen = set(self.seen)
        assert {s for s in seen if not s[2].startswith(LOOPBACK)} == set(), seen
        names = {name for name, *_ in seen}  # comm: 15 characters ("ray::EnvRunner.", a method)
        assert all(any(n.startswith(p) for n in names) for p in ("gcs_server", "raylet", *processes)), seen


@pytest.fixture(scope="module")
def local_ray():
    from rlplaybook.experiment.sweep import ray_init

    ray_init(None, num_cpus=2)
    watch = Watch()
    watch.start()
    yield watch
    watch.done.set()
    watch.join()
    ray.shutdown()


@pytest.mark.slow
def test_ray_sweep_five_seeds_then_skip(tmp_path, capsys, local_ray):
    sweep_dir = str(tmp_path / "sw")
    args = ["sweep", "random", "--env", "CartPole-v1", "--steps", "300", "--seeds", "5",
            "--backend", "ray", "--set", "eval_episodes=2", "--set", "tensorboard=false",
            "--sweep-dir", sweep_dir, "--grid", "env_kwargs={},{bogus: 1}"]
    assert cli.main(args) == 1
    out = capsys.readouterr().out
    m = json.load(open(os.path.join(sweep_dir, "sweep.json")))
    assert m["backend"] == "ray"
    done = [t for t in m["trials"] if t["status"] == "done"]
    failed = [t for t in m["trials"] if t["status"] == "failed"]
    assert sorted(t["seed"] for t in done) == [0, 1, 2, 3, 4] and len(failed) == 5
    assert all("bogus" in t["error"] for t in failed) and "5 done, 5 failed" in out
    for t in done:
        summary = json.load(open(os.path.join(sweep_dir, t["run_dir"], "summary.json")))
        assert summary["time/steps"] == 300 and summary["eval/episodes"] == 2
    assert ray.is_initialized()  # the CLI reused the module's cluster rather than starting one
    local_ray.assert_loopback_only("ray::_ray_trial")
    assert cli.main(args) == 1
    m2 = json.load(open(os.path.join(sweep_dir, "sweep.json")))
    assert sorted(t["status"] for t in m2["trials"]) == ["failed"] * 5 + ["skipped"] * 5


@pytest.mark.slow
def test_distributed_ppo_learns_cartpole(tmp_path, capsys, local_ray):
    """`train --ray-workers 2`: 2 Ray runners x 4 envs (the preset's n_envs=8) feed one PPO
    learner: greedy return >= 195 after 20k env steps (the CartPole preset; single-process
    PPO reaches ~500 by 30k)."""
    run_dir = str(tmp_path / "d")
    assert cli.main(["train", "ppo", "--env", "CartPole-v1", "--steps", "20000", "--ray-workers", "2",
                     "--set", "tensorboard=false", "--set", "eval_episodes=5", "--run-dir", run_dir,
                     "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["time/steps"] >= 20_000 and summary["distributed/workers"] == 2
    assert summary["distributed/envs_per_worker"] == 4
    assert summary["eval/return_mean"] >= 195
    assert "alerts/count" in summary and summary["memory/peak_rss_mb"] > 0
    rows = [json.loads(x) for x in open(os.path.join(run_dir, "metrics.jsonl"))]
    assert any("ppo/approx_kl" in r for r in rows)
    # an ordinary run directory: eval reloads the learner's weights and reproduces the score
    from rlplaybook.experiment.run import evaluate_run

    again = evaluate_run(run_dir, episodes=5)
    assert again["eval/return_mean"] == pytest.approx(summary["eval/return_mean"])
    local_ray.assert_loopback_only("ray::EnvRunner")  # the runner actors' gRPC servers included


@pytest.mark.slow
def test_distributed_dqn_collection(tmp_path, capsys, local_ray):
    """Off-policy collection: 2 Ray runners x 2 envs feed one DQN learner's replay (the
    CartPole preset with its 1-step, constant-lr settings of before issue 19, which suit a
    short run; 10k steps): every collected step reaches the replay, the learner trains,
    and the greedy return is well above a random policy's ~22. The same settings in one
    process, seeds 0-5: 104.8 / 122.7 / 162.4 / 252.4 / 105.6 / 161.6 at 10k steps, but
    72.9 / 172.0 / 33.5 / 93.2 / 217.9 / 127.8 at the 6k this test had (where its >= 100 was
    a coin flip: 150.1, then 91.6 after a float-rounding change)."""
    run_dir = str(tmp_path / "q")
    assert cli.main(["train", "dqn", "--env", "CartPole-v1", "--steps", "10000", "--set", "n_envs=4",
                     "--set", "n_step=1", "--set", "lr_schedule=constant",
                     "--set", "target_update_interval=128",
                     "--ray-workers", "2", "--set", "tensorboard=false", "--run-dir", run_dir,
                     "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    rows = [json.loads(x) for x in open(os.path.join(run_dir, "metrics.jsonl"))]
    last = [r for r in rows if "replay/size" in r][-1]
    assert last["replay/size"] == summary["time/steps"] == 10_240  # whole rounds: 2 runners x 2 envs x 64 vector steps
    assert last["optim/gradient_steps"] > 500
    assert summary["eval/return_mean"] >= 60


def test_ray_workers_must_split_n_envs(tmp_path, capsys):
    assert cli.main(["train", "ppo", "--env", "CartPole-v1", "--ray-workers", "3",
                     "--run-dir", str(tmp_path / "x")]) == 2
    assert "n_envs=8 does not split over --ray-workers 3" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize("algo,sets,match", [("random", {}, "not 'random'"), ("reinforce", {}, "not 'reinforce'"),
                                             ("dqn", {"her": True, "n_step": 1}, "her=true"),
                                             ("ppo", {"normalize_obs": True}, "normalize_obs"),
                                             ("ppo", {"recurrent": True}, "recurrent")])
def test_distributed_refuses_what_it_cannot_split(algo, sets, match):
    from rlplaybook.core.errors import ConfigError
    from rlplaybook.experiment import run

    with pytest.raises(ConfigError, match=match):  # in resolve: before Ray or a run dir exists
        run.resolve(algo, "CartPole-v1", sets={**sets, "n_envs": 4, "ray_workers": 2})

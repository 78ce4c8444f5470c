"""Nothing the library starts listens on a non-loopback address: a training run with
TensorBoard on opens no listening socket at all, and the code holds no server that binds
a public address (Ray, when installed, is started with its dashboard off / on 127.0.0.1)."""

import os
import re
import signal
import time
from pathlib import Path

import psutil
import pytest
from helpers import start

SRC = Path(__file__).resolve().parents[2] / "src" / "rlplaybook"
LOOPBACK = ("127.", "::1", "::ffff:127.")


def listening(pid):
    """(address, port) of every listening inet socket of `pid` and its children."""
    out = set()
    proc = psutil.Process(pid)
    for p in [proc, *proc.children(recursive=True)]:
        try:
            for c in p.net_connections(kind="inet"):
                if c.status == psutil.CONN_LISTEN or (c.type == 2 and c.laddr and not c.raddr):
                    out.add((c.laddr.ip, c.laddr.port))
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            continue
    return out


@pytest.mark.slow
def test_a_training_run_with_tensorboard_listens_on_nothing(tmp_path):
    run_dir = tmp_path / "run"
    proc = start("train", "ppo", "--env", "CartPole-v1", "--steps", "100000000", "--run-dir", str(run_dir),
                 "--set", "tensorboard=true", "--set", "n_envs=2", "--set", "vectorization=async",
                 "--set", "progress=off")
    try:
        deadline = time.monotonic() + 120
        while not (run_dir / "tb").is_dir() or not (run_dir / "metrics.jsonl").exists() \
                or (run_dir / "metrics.jsonl").stat().st_size == 0:
            assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read()
            time.sleep(0.05)
        sockets = listening(proc.pid)
        public = {s for s in sockets if not s[0].startswith(LOOPBACK)}
        assert not public, f"listening on non-loopback addresses: {public}"
        assert not sockets, f"a training run should listen on nothing, found {sockets}"
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.communicate(timeout=60)


SERVER_PATTERNS = re.compile(
    r"\.bind\(|\.listen\(|HTTPServer|serve_forever|socketserver|start_http_server|launch_tensorboard"
    r"|program\.TensorBoard|0\.0\.0\.0|host\s*=\s*['\"](?!127\.0\.0\.1|localhost)|ray\.init\(")


def test_the_code_starts_no_public_server():
    hits = []
    for path in SRC.rglob("*.py"):
        for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            if SERVER_PATTERNS.search(line) and not line.lstrip().startswith("#"):
                hits.append(f"{path.relative_to(SRC)}:{n}: {line.strip()}")
    # the only server-ish call: Ray, local and without a dashboard unless an address is given
    allowed = [h for h in hits if h.startswith("experiment/sweep.py") and "ray.init(" in h]
    assert sorted(set(hits) - set(allowed)) == [], hits
    sweep = (SRC / "experiment" / "sweep.py").read_text(encoding="utf-8")
    local = [line for line in sweep.splitlines() if line.strip().startswith("ray.init(")
             and "address=address" not in line]
    assert local, "expected the local ray.init call in experiment/sweep.py"
    for line in local:
        assert "include_dashboard=False" in line and 'dashboard_host="127.0.0.1"' in line, line


@pytest.mark.slow
def test_a_local_ray_listens_only_on_loopback_dashboards():
    ray = pytest.importorskip("ray")
    from rlplaybook.experiment.sweep import ray_init

    ray_init(num_cpus=1)
    try:
        sockets = listening(os.getpid())
        for child in psutil.Process(os.getpid()).children(recursive=True):
            sockets |= listening(child.pid)
        # the dashboard's web UI / job API (8265) must not face the network. Ray's gRPC
        # services and its dashboard *agent* (52365) still bind the node address whatever
        # ray.init is told (token-authenticated since Ray 2.5x): see docs/reliability.md
        assert not {s for s in sockets if s[1] == 8265 and not s[0].startswith(LOOPBACK)}
    finally:
        ray.shutdown()

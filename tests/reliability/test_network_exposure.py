"""Nothing the library starts listens beyond loopback: a training run with TensorBoard on
opens no listening socket at all, the code holds no server of its own, and a local Ray (a
`sweep --backend ray`, `train --ray-workers`) binds every one of its services to 127.0.0.1.
Sockets are read with `ss -ltnp` (iproute2), or from /proc where it is missing."""

import ast
import os
import re
import shutil
import signal
import socket
import subprocess
import threading
import time
from pathlib import Path

import pytest
from helpers import cli, start

from rlplaybook.distributed.local_ray import descendants, listening_sockets, public_listeners

SRC = Path(__file__).resolve().parents[2] / "src" / "rlplaybook"
LOOPBACK = ("127.", "::1", "::ffff:127.")


def listening(pid):
    """{(process, pid, ip, port)} of the TCP sockets listening in `pid` and its descendants."""
    if shutil.which("ss") is None:
        return set(listening_sockets(pid))
    pids = set(descendants(pid))
    out = set()
    for line in subprocess.run(["ss", "-Hltnp"], capture_output=True, text=True, check=True).stdout.splitlines():
        cols = line.split()
        ip, _, port = cols[3].rpartition(":")
        for name, p in re.findall(r'\("([^"]*)",pid=(\d+)', line):
            if int(p) in pids:
                out.add((name, int(p), ip.strip("[]").split("%")[0], int(port)))
    return out


class Watch:
    """`listening(pid)` every 0.5 s in a thread, everything seen kept (Ray workers come and go)."""

    def __init__(self, pid):
        self.pid, self.seen, self.done = pid, set(), threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        while not self.done.is_set():
            self.seen |= listening(self.pid)
            self.done.wait(0.5)

    def stop(self):
        self.done.set()
        self.thread.join()
        return self.seen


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
        assert len(descendants(proc.pid)) >= 3  # the run and its two env workers, all looked at
        assert listening(proc.pid) == set()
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
    # the only server-ish calls: Ray's init, in one place
    assert [h for h in hits if not h.startswith("distributed/local_ray.py")] == [], hits
    tree = ast.parse((SRC / "distributed" / "local_ray.py").read_text(encoding="utf-8"))
    inits = [node for node in ast.walk(tree) if isinstance(node, ast.Call)
             and ast.unparse(node.func) == "ray.init"]
    local = [{k.arg: ast.unparse(k.value) for k in node.keywords} for node in inits]
    local = [kw for kw in local if kw.get("address") != "address"]
    assert local == [{"address": "'local'", "num_cpus": "num_cpus", "include_dashboard": "False",
                      "_node_ip_address": "LOOPBACK", "dashboard_host": "LOOPBACK",
                      "log_to_driver": "False", "logging_level": "logging.WARNING"}]


def test_the_exposure_check_names_what_listens_beyond_loopback():
    """ray_init's check: a socket on all interfaces is named, one on loopback is not."""
    public, private = socket.socket(), socket.socket()
    try:
        public.bind(("0.0.0.0", 0))
        private.bind(("127.0.0.1", 0))
        public.listen()
        private.listen()
        ports = {s[3] for s in listening_sockets()}
        assert {public.getsockname()[1], private.getsockname()[1]} <= ports
        assert [x for x in public_listeners() if x.endswith(f":{public.getsockname()[1]}")] == \
            [f"{Path('/proc/self/comm').read_text().strip()} pid={os.getpid()} 0.0.0.0:{public.getsockname()[1]}"]
        assert not [x for x in public_listeners() if x.endswith(f":{private.getsockname()[1]}")]
    finally:
        public.close()
        private.close()


def test_a_local_ray_is_started_on_loopback_and_says_what_is_exposed(monkeypatch, capsys):
    """Without starting Ray: ray.init is called for a fresh local node on 127.0.0.1 with Ray's
    cluster switch off during the call only, and anything found listening beyond loopback is
    printed as one line."""
    ray = pytest.importorskip("ray")
    from ray._private import ray_constants

    from rlplaybook.distributed import local_ray

    seen = {}

    def fake_init(**kwargs):
        seen.update(kwargs, switch=(os.environ.get(local_ray.CLUSTER_SWITCH),
                                    ray_constants.ENABLE_RAY_CLUSTER))

    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    monkeypatch.delenv(local_ray.CLUSTER_SWITCH, raising=False)
    monkeypatch.setattr(ray, "is_initialized", lambda: False)
    monkeypatch.setattr(ray, "init", fake_init)
    monkeypatch.setattr(local_ray, "public_listeners", lambda: ["raylet pid=7 0.0.0.0:6379"])
    assert local_ray.ray_init(num_cpus=2) is ray
    assert seen["address"] == "local" and seen["_node_ip_address"] == "127.0.0.1"
    assert seen["include_dashboard"] is False and seen["num_cpus"] == 2
    assert seen["switch"] == ("0", False)
    assert local_ray.CLUSTER_SWITCH not in os.environ and ray_constants.ENABLE_RAY_CLUSTER is True
    assert capsys.readouterr().err == (f"rlplaybook: warning: the local Ray {ray.__version__} listens "
                                       "beyond loopback: raylet pid=7 0.0.0.0:6379 (see "
                                       "docs/reliability.md, network exposure)\n")


@pytest.mark.slow
def test_a_local_ray_sweep_listens_only_on_loopback(tmp_path):
    """`rlplaybook sweep --backend ray` from the CLI, its own local cluster: every socket of
    the CLI process and everything below it (GCS, raylet, workers, agents) is on loopback."""
    pytest.importorskip("ray")
    proc = subprocess.Popen(
        cli("sweep", "random", "--env", "CartPole-v1", "--steps", "3000", "--seeds", "3", "--backend", "ray",
            "--workers", "2", "--set", "eval_episodes=2", "--set", "tensorboard=false",
            "--sweep-dir", str(tmp_path / "sw")),
        env={**os.environ, "OMP_NUM_THREADS": "1"}, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True)
    watch = Watch(proc.pid)
    try:
        out, err = proc.communicate(timeout=300)
    finally:
        seen = watch.stop()
        proc.kill()
    assert proc.returncode == 0, err
    assert "3 done" in out and "beyond loopback" not in err
    names = {name for name, *_ in seen}
    assert {"gcs_server", "raylet", "ray::_ray_trial"} <= names or \
        {"gcs_server", "raylet", "ray::IDLE"} <= names, seen  # Ray was up and was looked at
    assert {s for s in seen if not s[2].startswith(LOOPBACK)} == set(), seen

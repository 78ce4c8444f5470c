"""A real two-node Ray cluster on this machine, loopback only, started and stopped here:
`ray start --head --node-ip-address 127.0.0.1` plus a second node joining it with
`ray start --address`. `train --ray-workers 2 --ray-address` puts its two env runners on the
two nodes and `sweep --backend ray --address` its two trials (each node has 1 CPU, each runner
and trial asks for 1), and every socket the cluster's processes listen on is on 127.0.0.1.

How the second node joins on loopback (Ray 2.61; docs/platform.md, "A cluster on one
machine"). Ray binds its services to loopback only when the node's IP is 127.0.0.1 (or
localhost, ::1), and it keeps that IP only while "Ray clusters" are off
(RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0, what `distributed/local_ray.py` uses). The head runs so.
The second node cannot: with clusters off `ray start --address` refuses ("Multi-node Ray
clusters are not supported on Windows and OSX"); with them on, Ray rewrites a literal
127.0.0.1 / localhost / ::1 in `--address` and `--node-ip-address` to the machine's reachable
IP (`resolve_ip_for_localhost`), where the head does not listen, and a node IP of another
loopback address (127.0.0.2) makes its raylet and agents listen on all interfaces. So the
second node names the head by a host name that resolves to 127.0.0.1 only (this machine's
name, from /etc/hosts) and passes no `--node-ip-address`: Ray takes the address it reaches the
head from, 127.0.0.1. Without such a name the test is skipped, saying so.

Each `ray start` runs in a session of its own, so the daemons of a node share its process
group; teardown SIGTERMs, then SIGKILLs, those two groups and every process below them, and
checks none is left. `ray stop` is never called: it stops every Ray on the machine.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import pytest

from rlplaybook.distributed.local_ray import _hex_ip

ray = pytest.importorskip("ray")
pytestmark = pytest.mark.slow

RAY = Path(sys.executable).with_name("ray")
SWITCH = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"
QUIET = ["--set", "tensorboard=false", "--set", "progress=off", "--set", "eval_episodes=2",
         "--set", "n_envs=2", "--set", "n_steps=64", "--set", "n_epochs=1", "--set", "batch_size=64"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def loopback_name() -> str | None:
    """A host name that resolves to 127.0.0.1 only and that Ray does not rewrite."""
    from ray._raylet import is_localhost

    for name in (socket.gethostname(), "localhost4", "localhost.localdomain"):
        try:
            ips = {a[4][0] for a in socket.getaddrinfo(name, None, proto=socket.IPPROTO_TCP)}
        except OSError:
            continue
        if ips == {"127.0.0.1"} and not is_localhost(name):
            return name
    return None


def group(pgid: int) -> list[int]:
    """Live (not zombie) processes of process group `pgid`, and every process below them."""
    children: dict[int, list[int]] = {}
    todo = []
    for name in os.listdir("/proc"):
        if name.isdigit():
            try:
                state, ppid, pg = Path(f"/proc/{name}/stat").read_text().rsplit(")", 1)[1].split()[:3]
            except (OSError, ValueError):
                continue
            if state != "Z":
                children.setdefault(int(ppid), []).append(int(name))
                if int(pg) == pgid:
                    todo.append(int(name))
    out: set[int] = set()
    while todo:
        p = todo.pop()
        if p not in out:
            out.add(p)
            todo.extend(children.get(p, []))
    return sorted(out)


def listening(pids: list[int]) -> set[tuple[str, int, str, int]]:
    """(process name, pid, ip, port) of the TCP sockets in LISTEN state held by `pids`."""
    table: dict[str, tuple[str, int]] = {}
    for path in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            rows = Path(path).read_text().splitlines()[1:]
        except OSError:
            continue
        for cols in (row.split() for row in rows):
            if len(cols) > 9 and cols[3] == "0A":
                ip, port = cols[1].split(":")
                table[cols[9]] = (_hex_ip(ip), int(port, 16))
    out = set()
    for p in pids:
        try:
            name = Path(f"/proc/{p}/comm").read_text().strip()
            links = [os.readlink(f"/proc/{p}/fd/{fd}") for fd in os.listdir(f"/proc/{p}/fd")]
        except OSError:
            continue
        out |= {(name, p, *table[x[8:-1]]) for x in links if x.startswith("socket:[") and x[8:-1] in table}
    return out


class Node:
    """One `ray start` (its own session: its daemons share the process group `pgid`)."""

    def __init__(self, args: list[str], env: dict[str, str], log: Path) -> None:
        self.log_path = log
        with open(log, "w") as fh:
            self.proc = subprocess.Popen([str(RAY), "start", *args, "--num-cpus", "1", "--num-gpus", "0",
                                          "--object-store-memory", "100000000", "--disable-usage-stats",
                                          "--include-log-monitor=false",
                                          "--dashboard-agent-listen-port", str(free_port())],
                                         env=env, stdout=fh, stderr=subprocess.STDOUT,
                                         start_new_session=True)
        self.pgid = self.proc.pid

    def wait(self) -> tuple[int | None, str]:
        """`ray start`'s exit status (None: still running after 120 s) and its output."""
        try:
            rc = self.proc.wait(timeout=120)
        except subprocess.TimeoutExpired:
            rc = None
        return rc, re.sub(r"\x1b\[[0-9;]*m", "", self.log_path.read_text(errors="replace"))

    def stop(self) -> None:
        for sig, wait in ((signal.SIGTERM, 2.0), (signal.SIGKILL, 5.0)):
            for p in group(self.pgid):
                try:
                    os.kill(p, sig)
                except ProcessLookupError:
                    pass
            deadline = time.monotonic() + wait
            while group(self.pgid) and time.monotonic() < deadline:
                time.sleep(0.2)
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait()


def accepting(port: int, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1).close()
            return True
        except OSError:
            time.sleep(0.2)
    return False


class Watch(threading.Thread):
    """Every socket the cluster's processes listen on, read once a second."""

    def __init__(self, nodes: list[Node]) -> None:
        super().__init__(daemon=True)
        self.nodes, self.seen, self.done = nodes, set(), threading.Event()

    def run(self) -> None:
        while not self.done.is_set():
            for node in self.nodes:
                self.seen |= listening(group(node.pgid))
            self.done.wait(1.0)


@pytest.fixture
def two_nodes(tmp_path):
    name = loopback_name()
    if name is None:
        pytest.skip("no host name here resolves to 127.0.0.1 only: a second Ray node cannot join a "
                    "loopback head (see this module's docstring)")
    if not RAY.exists():
        pytest.skip(f"no ray CLI beside {sys.executable}")
    port = free_port()
    temp_dir = tempfile.mkdtemp(prefix="rlpb-ray-", dir="/tmp")  # unix socket paths stay short
    base = {k: v for k, v in os.environ.items() if k not in ("RAY_ADDRESS", SWITCH)}
    base["RAY_USAGE_STATS_ENABLED"] = "0"
    nodes: list[Node] = []
    watch = Watch(nodes)
    try:
        nodes.append(Node(["--head", "--node-ip-address", "127.0.0.1", "--port", str(port),
                           "--include-dashboard=false", "--ray-client-server-port", str(free_port()),
                           "--temp-dir", temp_dir], {**base, SWITCH: "0"}, tmp_path / "head.log"))
        # the second node starts once the head's GCS listens (it waits for the rest itself)
        assert accepting(port, 90), nodes[0].wait()[1]
        nodes.append(Node(["--address", f"{name}:{port}", "--temp-dir", temp_dir], base,
                          tmp_path / "second.log"))
        for node in nodes:
            rc, log = node.wait()
            assert rc == 0 and "Local node IP: 127.0.0.1" in log, log  # each node's IP: loopback
        watch.start()
        yield f"127.0.0.1:{port}", watch
    finally:
        watch.done.set()
        if watch.is_alive():
            watch.join()
        for node in reversed(nodes):
            node.stop()
        left = {p: Path(f"/proc/{p}/comm").read_text().strip() for n in nodes for p in group(n.pgid)
                if Path(f"/proc/{p}/comm").exists()}
        shutil.rmtree(temp_dir, ignore_errors=True)
        assert left == {}, f"Ray processes outlived the test: {left}"


def cli(*args: str, timeout: float = 180) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("RAY_ADDRESS", SWITCH)}
    env["OMP_NUM_THREADS"] = "1"
    return subprocess.run([sys.executable, "-m", "rlplaybook.cli", *args], env=env, capture_output=True,
                          text=True, timeout=timeout)


def test_train_and_sweep_run_across_two_loopback_nodes(two_nodes, tmp_path):
    address, watch = two_nodes

    # train: 2 runners x 1 env, one runner per node (a runner takes 1 CPU, a node has 1)
    run_dir = tmp_path / "run"
    out = cli("train", "ppo", "--env", "CartPole-v1", "--steps", "256", "--ray-workers", "2",
              "--ray-address", address, "--run-dir", str(run_dir), *QUIET)
    assert out.returncode == 0, out.stderr
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["time/steps"] >= 256 and summary["distributed/workers"] == 2
    runner_nodes = summary["distributed/runner_nodes"]
    assert summary["distributed/nodes"] == 2 and len(set(runner_nodes)) == 2, runner_nodes

    # sweep: 2 trials, each a Ray task of 1 CPU, one per node
    sweep_dir = tmp_path / "sweep"
    out = cli("sweep", "ppo", "--env", "CartPole-v1", "--seeds", "2", "--steps", "256",
              "--backend", "ray", "--address", address, "--sweep-dir", str(sweep_dir), *QUIET)
    assert out.returncode == 0, out.stderr
    trials = json.loads((sweep_dir / "sweep.json").read_text())["trials"]
    assert [t["status"] for t in trials] == ["done", "done"], trials
    assert sorted(t["node"] for t in trials) == sorted(runner_nodes)  # the same two nodes

    time.sleep(1.0)  # one more look at the sockets, workers included
    seen = set(watch.seen)
    assert {s for s in seen if not s[2].startswith(("127.", "::ffff:127."))} == set(), seen
    names = {s[0] for s in seen}  # comm: 15 characters ("ray::EnvRunner.", a method)
    assert all(any(n.startswith(p) for n in names)
               for p in ("gcs_server", "ray::EnvRunner", "ray::_ray_trial")), seen  # looked at
    assert len({s[1] for s in seen if s[0] == "raylet"}) == 2, seen  # both nodes' raylets looked at

"""Starting Ray: a local cluster that listens on loopback only, or an existing cluster.

Every Ray service binds the node's IP address: the GCS, the raylet, each worker's and the
driver's gRPC server, the dashboard agent (52365 and its gRPC port), the runtime-env agent
and the metrics exporters (44217, 44227, the agent's Prometheus port). Asked for
`_node_ip_address="127.0.0.1"`, `ray.init` swaps loopback for the machine's reachable IP
(`services.resolve_ip_for_localhost`) unless "Ray clusters" are switched off, which is what
Ray does by itself on macOS and Windows: `RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0`. With it the
node IP is 127.0.0.1 and every one of those services binds 127.0.0.1 (the gRPC ones as
`[::ffff:127.0.0.1]`). We switch it off only while `ray.init` starts the local cluster (its
processes inherit the setting), so a later connection to a real cluster is unaffected.

After starting, `ray_init` lists what the cluster's processes listen on (Linux, /proc) and
prints one line naming anything beyond loopback, so a Ray version that binds something else
says so instead of exposing it silently.
"""

from __future__ import annotations

import logging
import os
import sys
from contextlib import contextmanager
from typing import Any

CLUSTER_SWITCH = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"
LOOPBACK = "127.0.0.1"


def ray_init(address: str | None = None, num_cpus: int | None = None) -> Any:
    """Connect to the Ray cluster at `address` (or `RAY_ADDRESS`; one on 127.0.0.1 as a
    loopback node), or start a local one bound to 127.0.0.1 with no dashboard. Returns the
    `ray` module; reuses a running session."""
    import ray

    if ray.is_initialized():
        return ray
    address = address or os.environ.get("RAY_ADDRESS") or None
    if address and _is_loopback(address.rpartition("://")[2].rpartition(":")[0].strip("[]")):
        # a cluster on loopback (another process's local Ray, or `ray start --head
        # --node-ip-address 127.0.0.1`): this driver must be a loopback node too, else Ray
        # gives it the machine's IP and it reaches for services that do not listen there
        with _loopback_node():
            ray.init(address=address, _node_ip_address=LOOPBACK, log_to_driver=False,
                     logging_level=logging.WARNING)
        return ray
    if address:
        ray.init(address=address, log_to_driver=False)  # the cluster's own settings apply
        return ray
    with _loopback_node():
        # address="local": never attach to some other cluster found on this machine
        ray.init(address="local", num_cpus=num_cpus, include_dashboard=False,
                 _node_ip_address=LOOPBACK, dashboard_host=LOOPBACK, log_to_driver=False,
                 logging_level=logging.WARNING)
    exposed = public_listeners()
    if exposed:
        print(f"rlplaybook: warning: the local Ray {ray.__version__} listens beyond loopback: "
              f"{', '.join(exposed)} (see docs/reliability.md, network exposure)",
              file=sys.stderr, flush=True)
    return ray


def ray_node_id() -> str | None:
    """The id of the Ray node this process runs on (a Ray task or actor, or a driver), or None
    outside Ray: where a sweep trial or an env runner was placed."""
    ray = sys.modules.get("ray")
    if ray is None or not ray.is_initialized():
        return None
    return ray.get_runtime_context().get_node_id()


@contextmanager
def _loopback_node():
    """Ray's own "no cluster" switch, for this process (already imported constants included)
    and the processes `ray.init` starts."""
    old_env = os.environ.get(CLUSTER_SWITCH)
    os.environ[CLUSTER_SWITCH] = "0"
    constants = sys.modules.get("ray._private.ray_constants")
    old_const = getattr(constants, "ENABLE_RAY_CLUSTER", None)
    if constants is not None:
        constants.ENABLE_RAY_CLUSTER = False
    try:
        yield
    finally:
        if old_env is None:
            os.environ.pop(CLUSTER_SWITCH, None)
        else:
            os.environ[CLUSTER_SWITCH] = old_env
        if constants is not None:
            constants.ENABLE_RAY_CLUSTER = old_const


# ---- what listens (Linux /proc; elsewhere nothing is reported) ---------------------------

def _is_loopback(ip: str) -> bool:
    return ip.startswith("127.") or ip in ("::1", "localhost") or ip.startswith("::ffff:127.")


def descendants(pid: int) -> list[int]:
    """`pid` and every process below it."""
    children: dict[int, list[int]] = {}
    for name in os.listdir("/proc") if os.path.isdir("/proc") else []:
        if not name.isdigit():
            continue
        try:
            with open(f"/proc/{name}/stat", encoding="utf-8", errors="replace") as fh:
                stat = fh.read()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        children.setdefault(ppid, []).append(int(name))
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        todo.extend(children.get(p, []))
    return out


def _hex_ip(text: str) -> str:
    import ipaddress

    raw = bytes.fromhex(text)
    if len(raw) == 4:
        return str(ipaddress.IPv4Address(raw[::-1]))
    # /proc/net/tcp6: four 32-bit words, each in host (little-endian) order
    words = b"".join(raw[i:i + 4][::-1] for i in range(0, 16, 4))
    v6 = ipaddress.IPv6Address(words)
    return f"::ffff:{v6.ipv4_mapped}" if v6.ipv4_mapped else str(v6)


def listening_sockets(pid: int | None = None) -> list[tuple[str, int, str, int]]:
    """(process name, pid, ip, port) of every TCP socket in LISTEN state held by `pid` (default:
    this process) or a process below it."""
    listening: dict[str, tuple[str, int]] = {}  # socket inode -> (ip, port)
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            with open(table, encoding="ascii") as fh:
                rows = fh.read().splitlines()[1:]
        except OSError:
            continue
        for row in rows:
            cols = row.split()
            if len(cols) > 9 and cols[3] == "0A":  # TCP_LISTEN
                ip, port = cols[1].split(":")
                listening[cols[9]] = (_hex_ip(ip), int(port, 16))
    out = []
    for p in descendants(os.getpid() if pid is None else pid):
        try:
            fds = os.listdir(f"/proc/{p}/fd")
            with open(f"/proc/{p}/comm", encoding="utf-8", errors="replace") as fh:
                name = fh.read().strip()
        except OSError:
            continue
        for fd in fds:
            try:
                link = os.readlink(f"/proc/{p}/fd/{fd}")
            except OSError:
                continue
            if link.startswith("socket:[") and link[8:-1] in listening:
                out.append((name, p, *listening[link[8:-1]]))
    return sorted(set(out))


def public_listeners(pid: int | None = None) -> list[str]:
    """'name pid=N ip:port' for each listening socket below `pid` that is not on loopback."""
    return [f"{name} pid={p} {ip}:{port}" for name, p, ip, port in listening_sockets(pid)
            if not _is_loopback(ip)]

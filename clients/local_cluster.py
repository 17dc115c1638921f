"""A local Redis Cluster on loopback: ``primaries`` redis-server processes with one replica each,
``--cluster-enabled yes``, append-only files fsynced every second, joined by
``redis-cli --cluster create``. The cluster test (tests/test_redis_cluster.py) and the store-cost
bench (bench/store_cost.py) start it this one way. Standard library only.

    with LocalCluster(tmp_dir) as cluster:
        print(cluster.url)          # rediscluster://127.0.0.1:P1,127.0.0.1:P2,...
        cluster.kill(cluster.primary_of_slot(slot))   # SIGKILL, as in a crash
        cluster.wait_promoted(slot)                   # its replica now serves the slot
"""

from __future__ import annotations

import shutil
import socket
import subprocess
import time
from pathlib import Path

from scenepolicy.clients.local_server import _end, redis_binary


def redis_cli_binary() -> str | None:
    return shutil.which("redis-cli")


def _port_is_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def free_cluster_ports(n: int) -> list[int]:
    """``n`` ports that are free together with their cluster bus ports (port + 10000, so below 55536)."""
    ports: list[int] = []
    for _ in range(10_000):
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        port = 20_000 + port % 30_000
        if port not in ports and _port_is_free(port) and _port_is_free(port + 10_000):
            ports.append(port)
            if len(ports) == n:
                return ports
    raise RuntimeError("no free loopback ports for a local cluster")


class LocalCluster:
    def __init__(self, workdir: str | Path, primaries: int = 3, node_timeout_ms: int = 1500,
                 appendfsync: str = "everysec") -> None:
        self.workdir = Path(workdir)
        self.n = primaries * 2
        self.primaries = primaries
        self.node_timeout_ms = node_timeout_ms
        self.appendfsync = appendfsync
        self.ports = free_cluster_ports(self.n)
        self.procs: dict[int, subprocess.Popen] = {}

    @property
    def url(self) -> str:
        return "rediscluster://" + ",".join(f"127.0.0.1:{p}" for p in self.ports)

    def _start_node(self, port: int) -> None:
        d = self.workdir / str(port)
        d.mkdir(parents=True, exist_ok=True)
        args = [redis_binary(), "--port", str(port), "--bind", "127.0.0.1", "--dir", str(d), "--save", "",
                "--cluster-enabled", "yes", "--cluster-config-file", "nodes.conf",
                "--cluster-node-timeout", str(self.node_timeout_ms), "--appendonly", "yes",
                "--appendfsync", self.appendfsync, "--daemonize", "no"]
        self.procs[port] = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

    def command(self, port: int, *words: str, timeout: float = 2.0) -> str:
        """One command to one node through redis-cli (its text reply)."""
        out = subprocess.run([redis_cli_binary(), "-h", "127.0.0.1", "-p", str(port), *words], capture_output=True,
                             text=True, timeout=timeout)
        return out.stdout

    def start(self, timeout: float = 30.0) -> "LocalCluster":
        """Every node started and joined, or every node stopped again and RuntimeError."""
        if redis_binary() is None or redis_cli_binary() is None:
            raise RuntimeError("redis-server and redis-cli are not installed (apt-get install redis-server)")
        try:
            return self._start(timeout)
        except BaseException:
            self.stop()
            raise

    def _start(self, timeout: float) -> "LocalCluster":
        for port in self.ports:
            self._start_node(port)
        for port in self.ports:
            self._wait_ping(port, timeout)
        created = subprocess.run([redis_cli_binary(), "--cluster", "create", *(f"127.0.0.1:{p}" for p in self.ports),
                                  "--cluster-replicas", "1", "--cluster-yes"], capture_output=True, text=True,
                                 timeout=timeout)
        if created.returncode != 0:
            raise RuntimeError(f"redis-cli --cluster create failed: {created.stdout[-400:]} {created.stderr[-400:]}")
        deadline = time.monotonic() + timeout
        while not all("cluster_state:ok" in self.command(p, "cluster", "info") for p in self.ports):
            if time.monotonic() > deadline:
                raise RuntimeError("the local cluster did not reach cluster_state:ok")
            time.sleep(0.1)
        self._wait_replicas_in_sync(deadline)
        return self

    def _wait_replicas_in_sync(self, deadline: float) -> None:
        while True:
            links = [self.command(p, "info", "replication") for p in self.ports]
            replicas_up = sum("master_link_status:up" in info for info in links)
            if replicas_up == self.n - self.primaries:
                return
            if time.monotonic() > deadline:
                raise RuntimeError("the local cluster's replicas did not connect to their primaries")
            time.sleep(0.1)

    def _wait_ping(self, port: int, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                with socket.create_connection(("127.0.0.1", port), timeout=0.2) as s:
                    s.sendall(b"PING\r\n")
                    if s.recv(16).startswith(b"+PONG"):
                        return
            except OSError:
                time.sleep(0.05)
        raise RuntimeError(f"redis-server on port {port} did not start")

    def nodes(self) -> list[dict]:
        """CLUSTER NODES as seen by a live node: port, role, slot ranges, whether it is failed."""
        text = ""
        for port in self.ports:
            if self.procs.get(port) is None or self.procs[port].poll() is not None:
                continue
            text = self.command(port, "cluster", "nodes")
            if text.strip():
                break
        if not text.strip():
            raise LookupError("no node of the local cluster answers CLUSTER NODES")
        rows = []
        for line in text.strip().splitlines():
            f = line.split()
            ranges = []
            for s in f[8:]:
                if s.startswith("["):
                    continue
                a, _, b = s.partition("-")
                ranges.append((int(a), int(b or a)))
            rows.append({"port": int(f[1].split(":")[1].split("@")[0]), "role": "primary" if "master" in f[2] else "replica",
                         "failed": "fail" in f[2], "slots": ranges})
        return rows

    def primary_of_slot(self, slot: int) -> int:
        for row in self.nodes():
            if row["role"] == "primary" and not row["failed"] and any(a <= slot <= b for a, b in row["slots"]):
                return row["port"]
        raise LookupError(f"no live primary serves slot {slot}")

    def primary_ports(self) -> list[int]:
        return [row["port"] for row in self.nodes() if row["role"] == "primary" and not row["failed"] and row["slots"]]

    def kill(self, port: int) -> None:
        """SIGKILL one node: gone without saving, as in a crash."""
        _end(self.procs.get(port), kill=True, wait=5.0)

    def wait_promoted(self, slot: int, old_port: int, timeout: float = 30.0) -> int:
        """The port of the node that serves ``slot`` once it is no longer ``old_port``."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                port = self.primary_of_slot(slot)
                if port != old_port and "cluster_state:ok" in self.command(port, "cluster", "info"):
                    return port
            except (LookupError, subprocess.TimeoutExpired):
                pass
            time.sleep(0.1)
        raise RuntimeError(f"no replica took over slot {slot} within {timeout:.0f} s")

    def stop(self) -> None:
        for port, proc in self.procs.items():
            _end(proc, kill=True, wait=5.0)
        self.procs.clear()

    def __enter__(self) -> "LocalCluster":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

"""A swarm across hosts: router on one, the sim on another, the agents on a third.

The hosts are Linux network namespaces joined to this one by veth pairs: the sim's and
the agents' traffic crosses real (virtual) links to the router, as on three machines.
The same commands docker compose runs (deploy/docker-compose.yml).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from harness import SWARM, new_swarm_id, processes_with, wait_until

from protocol.zenoh_bus import free_endpoint

pytestmark = pytest.mark.netns


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True)


@pytest.fixture
def hosts() -> Iterator[dict[str, str]]:
    """Two namespaces ``a`` and ``b``; returns {name: address of this host as they see it}."""
    if os.geteuid() != 0 or shutil.which("ip") is None:
        pytest.skip("needs root and iproute2 for network namespaces")
    tag = os.urandom(2).hex()
    made: list[str] = []
    seen: dict[str, str] = {}
    try:
        for k, name in enumerate(("a", "b"), start=1):
            ns, here, there = f"sw{tag}{name}", f"swh{tag}{name}", f"swn{tag}{name}"
            _ip("netns", "add", ns)
            made.append(ns)
            _ip("link", "add", here, "type", "veth", "peer", "name", there)
            _ip("link", "set", there, "netns", ns)
            _ip("addr", "add", f"10.213.{k}.1/24", "dev", here)
            _ip("link", "set", here, "up")
            _ip("-n", ns, "addr", "add", f"10.213.{k}.2/24", "dev", there)
            _ip("-n", ns, "link", "set", there, "up")
            _ip("-n", ns, "link", "set", "lo", "up")
            seen[ns] = f"10.213.{k}.1"
        yield seen
    finally:
        for ns in made:
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
        for name in ("a", "b"):
            subprocess.run(["ip", "link", "del", f"swh{tag}{name}"], capture_output=True)


def test_swarm_across_three_hosts(tmp_path: Path, hosts: dict[str, str]) -> None:
    port = free_endpoint().rsplit(":", 1)[1]
    sid = new_swarm_id()
    (ns_a, addr_a), (ns_b, addr_b) = hosts.items()
    procs: list[subprocess.Popen[str]] = []

    def start(*argv: str) -> subprocess.Popen[str]:
        p = subprocess.Popen(
            list(argv),
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        procs.append(p)
        return p

    try:
        start(*SWARM, "router", "--listen", f"tcp/0.0.0.0:{port}")
        tap = start(
            *SWARM,
            "run",
            "circle",
            "--duration",
            "20",
            "--external",
            "--connect",
            f"tcp/127.0.0.1:{port}",
            "--swarm-id",
            sid,
            "--quiet",
            "--out",
            str(tmp_path),
        )
        scenario = tmp_path / "scenario.json"
        wait_until(scenario.exists, 20, "the tap to write the resolved scenario")
        common = ["--scenario", str(scenario), "--swarm-id", sid]
        start(
            "ip",
            "netns",
            "exec",
            ns_a,
            sys.executable,
            "-m",
            "sim",
            *common,
            "--connect",
            f"tcp/{addr_a}:{port}",
        )
        for i in range(4):
            start(
                "ip",
                "netns",
                "exec",
                ns_b,
                sys.executable,
                "-m",
                "agents",
                "--id",
                str(i),
                *common,
                "--connect",
                f"tcp/{addr_b}:{port}",
            )
        _, err = tap.communicate(timeout=120)
        assert tap.returncode == 0, err
        s = json.loads((tmp_path / "summary.json").read_text())
        assert s["totals"]["frames_recorded"] == s["totals"]["frames"] == 200
        for r in s["robots"]:
            assert r["final_status"] and r["state_messages"] == r["triggers"] > 0, r
            assert r["deadline_misses"] == 0
        assert all(r["rmse_m"] < 0.5 for r in s["robots"][1:])
        assert 0 < s["totals"]["message_ratio"] < 1
        for p in procs[2:]:
            assert p.wait(timeout=20) == 0, p.communicate()[1]
    finally:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in procs:
            try:
                p.communicate(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.communicate()
        wait_until(lambda: processes_with(sid) == [], 10, "every process to end")

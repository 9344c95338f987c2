"""The compose swarm across hosts: every service of deploy/docker-compose.yml in its own
network namespace, with that service's exact command and environment.

The hosts are Linux network namespaces on one bridge: every message crosses real (virtual)
links to the router, as between machines. Each namespace resolves ``router`` to the
router's address (``/etc/netns/<ns>/hosts``, which ``ip netns exec`` mounts as
/etc/hosts), so the commands run unchanged; volumes and secrets map to this test's
directory (tests/integration/deployment.py). The router is ``swarm router --config`` with
the json5 the compose router is given (deploy/router.json5, or deploy/router-tls.json5 for
the TLS overlay), with passwords and certificates this test makes.

The router, the sim and the robots are started by a shell that exits at once, as nohup,
ssh or a script would: they must live on their own.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from deployment import DEPLOY, PROGRAMS, TLS_OVERLAY, load_compose, service
from harness import running, wait_until

from swarm.secure import write_credentials
from swarm.summary import read_summary

pytestmark = pytest.mark.netns
SUBNET = "10.213.0"


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True)


@pytest.fixture
def hosts() -> Iterator[dict[str, str]]:
    """One namespace per compose service; returns {service: namespace}."""
    if os.geteuid() != 0 or shutil.which("ip") is None:
        pytest.skip("needs root and iproute2 (ip netns) for network namespaces")
    names = list(load_compose()["services"])
    tag = os.urandom(2).hex()
    bridge = f"swbr{tag}"
    made: list[str] = []
    hosts_dirs: list[Path] = []
    try:
        _ip("link", "add", bridge, "type", "bridge")
        _ip("link", "set", bridge, "up")
        address = {name: f"{SUBNET}.{k}" for k, name in enumerate(names, start=2)}
        for k, name in enumerate(names):
            ns, here, there = f"sw{tag}{k}", f"swh{tag}{k}", f"swn{tag}{k}"
            _ip("netns", "add", ns)
            made.append(ns)
            _ip("link", "add", here, "type", "veth", "peer", "name", there)
            _ip("link", "set", there, "netns", ns)
            _ip("link", "set", here, "master", bridge)
            _ip("link", "set", here, "up")
            _ip("-n", ns, "addr", "add", f"{address[name]}/24", "dev", there)
            _ip("-n", ns, "link", "set", there, "up")
            _ip("-n", ns, "link", "set", "lo", "up")
            etc = Path("/etc/netns") / ns
            etc.mkdir(parents=True)
            hosts_dirs.append(etc)
            (etc / "hosts").write_text(f"127.0.0.1 localhost\n{address['router']} router\n")
        yield {name: ns for name, ns in zip(names, made, strict=True)}
    finally:
        for ns in made:
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
        subprocess.run(["ip", "link", "del", bridge], capture_output=True)
        for etc in hosts_dirs:
            shutil.rmtree(etc, ignore_errors=True)


class _Starter:
    """A shell that starts ``argv`` in namespace ``ns`` in the background and lives until
    :meth:`exit`, like a script that starts a service and ends (nohup, ssh, systemd)."""

    def __init__(self, ns: str, argv: list[str], env: dict[str, str], log: Path) -> None:
        self.ns = ns
        cmd = " ".join(f"'{a}'" for a in ["ip", "netns", "exec", ns, *argv])
        self.shell = subprocess.Popen(
            ["sh", "-c", f"{cmd} </dev/null >'{log}' 2>&1 & echo $!; read _"],
            env=env,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        assert self.shell.stdout is not None
        self.pid = int(self.shell.stdout.readline())

    def connected(self) -> bool:
        """Whether the service has its session to the router (its parent watch, if it had
        one, would now be watching this shell)."""
        out = subprocess.run(
            ["ip", "netns", "exec", self.ns, "ss", "-Htn", "state", "established"],
            capture_output=True,
            text=True,
        ).stdout
        return ":7447" in out

    def exit(self) -> None:
        self.shell.communicate("", timeout=10)


@pytest.mark.parametrize("variant", ["passwords", "tls"])
def test_the_compose_swarm_one_host_per_service(
    tmp_path: Path, hosts: dict[str, str], variant: str
) -> None:
    """``passwords``: deploy/docker-compose.yml; ``tls``: with docker-compose.tls.yml over it."""
    tls = variant == "tls"
    if tls and shutil.which("openssl") is None:
        pytest.skip("deploy/certs.sh needs openssl")
    doc = load_compose(*([TLS_OVERLAY] if tls else []))
    robots = sorted(n for n in doc["services"] if n.startswith("robot"))
    certs = tmp_path / "certs"
    if tls:
        subprocess.run(
            ["bash", str(DEPLOY / "certs.sh"), str(certs), str(len(robots))],
            check=True,
            capture_output=True,
        )
    write_credentials(tmp_path / "secrets", len(robots), tls_dir=str(certs) if tls else None)
    (tmp_path / "runs").mkdir()
    pids: dict[str, int] = {}
    starters: list[_Starter] = []
    tap: subprocess.Popen[str] | None = None

    def start(name: str, argv: list[str], env: dict[str, str]) -> _Starter:
        starter = _Starter(hosts[name], argv, env, tmp_path / f"{name}.log")
        starters.append(starter)
        pids[name] = starter.pid
        return starter

    try:
        # The json5 the compose router (zenohd) is given, read by `swarm router` instead.
        r = doc["services"]["router"]
        mounted = {v.split(":")[1]: v.split(":")[0] for v in r["volumes"]}
        config = DEPLOY / mounted[r["command"][r["command"].index("--config") + 1]]
        router_argv = [*PROGRAMS["swarm"], "router", "--config", str(config)]
        router_argv += ["--root", str(tmp_path)]
        env = {k: v for k, v in os.environ.items() if not k.startswith("SWARM_")}
        start("router", router_argv, env)
        router_log = tmp_path / "router.log"  # made by the starter shell, not at once
        wait_until(
            lambda: router_log.exists() and "listening" in router_log.read_text(), 20, "the router"
        )
        t = service(doc, "tap", tmp_path)
        tap = subprocess.Popen(
            ["ip", "netns", "exec", hosts["tap"], *t.argv],
            env=t.env,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        # The compose healthcheck's file: the sim starts once the tap listens.
        ready = tmp_path / "runs" / "circle" / "tap.ready"
        wait_until(lambda: ready.exists() or tap.poll() is not None, 30, "the tap")
        for name in ["sim", *robots]:
            s = service(doc, name, tmp_path)
            start(name, s.argv, s.env)
        wait_until(lambda: all(st.connected() for st in starters[1:]), 60, "every session")
        for starter in starters:
            starter.exit()  # the services are orphans from here on
        _, err = tap.communicate(timeout=240)
        assert tap.returncode == 0, err
        s = read_summary(tmp_path / "runs" / "circle" / "summary.json")
        assert s.swarm_id == "compose"
        assert s.totals.frames_recorded == s.totals.frames == 600
        for r in s.robots:
            assert r.final_status and r.state_messages == r.triggers > 0, r
            assert r.deadline_misses == 0
        assert all(r.rmse_m < 0.5 for r in s.robots[1:])
        assert 0 < s.totals.message_ratio < 1
        # The run ended, and with it the sim and the robots, by themselves; the router
        # serves on although the shell that started it exited long ago.
        wait_until(lambda: not any(running(pids[n]) for n in ["sim", *robots]), 30, "the end")
        assert running(pids["router"])
        for name in ["router", "sim", *robots]:
            log = (tmp_path / f"{name}.log").read_text()
            assert "parent process is gone" not in log and "error" not in log, (name, log)
    finally:
        for pid in pids.values():
            if running(pid):
                os.kill(pid, signal.SIGINT)
        deadline = time.monotonic() + 10
        while any(running(p) for p in pids.values()) and time.monotonic() < deadline:
            time.sleep(0.1)
        for pid in pids.values():
            if running(pid):
                os.kill(pid, signal.SIGKILL)
        for starter in starters:
            if starter.shell.poll() is None:
                starter.exit()
        if tap is not None and tap.poll() is None:
            tap.kill()
            tap.communicate()

"""Issue 11, item 4: a partition. Robot 2 on its own host loses its link for at least 2 s.

Realtime over a `swarm router` on a bridge: the sim, the tap and robots 0, 1, 3 on this
host, robot 2's agent in its own network namespace (a second host on the bridge). Robot
2's agent from `swarm run` is replaced at 20 % of the run by one started in the namespace
(the rejoin path), then the namespace's link is cut until the lease has dropped robot 2
(and for at least 2 s), then restored. Without
commands the sim brakes robot 2 to rest (``clock.command_hold_s``) rather than let it
coast on its last one, the lease drops it, the others go on, and when the link returns its
session reconnects and the sim takes it back. Every one of those is counted in
summary.json.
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
from faults_harness import Observer, agent, end, pid_of, popen, realtime_run, router, signal_pid
from harness import new_swarm_id, wait_progress, wait_until

from swarm.summary import read_summary

pytestmark = pytest.mark.netns
SUBNET = "10.214.0"
#: [s] the link stays down at least this long, and until the lease has dropped robot 2
CUT_S = 2.0
#: [s] a generous guard for the lease (1.5 s) to drop robot 2: a hang, not a benchmark
LEASE_GUARD_S = 30.0


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True)


@pytest.fixture
def host() -> Iterator[tuple[str, str, str]]:
    """A bridge at SUBNET.1 on this host and one namespace at SUBNET.2 on it.

    Returns (namespace, the bridge's address, the host-side link to cut).
    """
    if os.geteuid() != 0 or shutil.which("ip") is None:
        pytest.skip("needs root and iproute2 (ip netns) for network namespaces")
    tag = os.urandom(2).hex()
    bridge, ns, here, there = f"swpb{tag}", f"swp{tag}", f"swph{tag}", f"swpn{tag}"
    try:
        _ip("link", "add", bridge, "type", "bridge")
        _ip("addr", "add", f"{SUBNET}.1/24", "dev", bridge)
        _ip("link", "set", bridge, "up")
        _ip("netns", "add", ns)
        _ip("link", "add", here, "type", "veth", "peer", "name", there)
        _ip("link", "set", there, "netns", ns)
        _ip("link", "set", here, "master", bridge)
        _ip("link", "set", here, "up")
        _ip("-n", ns, "addr", "add", f"{SUBNET}.2/24", "dev", there)
        _ip("-n", ns, "link", "set", there, "up")
        _ip("-n", ns, "link", "set", "lo", "up")
        yield ns, f"{SUBNET}.1", here
    finally:
        subprocess.run(["ip", "netns", "del", ns], capture_output=True)
        subprocess.run(["ip", "link", "del", here], capture_output=True)
        subprocess.run(["ip", "link", "del", bridge], capture_output=True)


def test_a_cut_link_brakes_the_robot_and_it_comes_back(
    tmp_path: Path, host: tuple[str, str, str]
) -> None:
    ns, address, link = host
    sid = new_swarm_id()
    moved = None
    with router(f"tcp/{address}:{7700 + os.getpid() % 200}") as ep, Observer(ep, sid) as seen:
        run = popen(*realtime_run(ep, sid, tmp_path, 30))
        try:
            wait_progress(run, 20)
            signal_pid(pid_of(sid, " --id 2 "), signal.SIGKILL)
            wait_until(lambda: not seen.alive(2), 30, "robot 2's token to go")
            moved = popen("ip", "netns", "exec", ns, *agent(ep, sid, 2, tmp_path / "scenario.json"))
            wait_until(lambda: seen.alive(2), 60, "robot 2 back from its own host")
            time.sleep(2.0)
            _ip("link", "set", link, "down")
            t_cut = time.monotonic()
            # Down until the lease drops robot 2, however long a loaded machine takes.
            wait_until(
                lambda: seen.lost_after(2, t_cut) is not None,
                LEASE_GUARD_S,
                "the lease to drop robot 2 while its link is down",
            )
            time.sleep(max(0.0, t_cut + CUT_S - time.monotonic()))
            _ip("link", "set", link, "up")
            cut_s = time.monotonic() - t_cut
            lost_after = seen.lost_after(2, t_cut)
            wait_until(lambda: seen.alive(2), 60, "robot 2 back after the cut")
            _, err = run.communicate(timeout=180)
            assert run.returncode == 0, err
            _, agent_err = moved.communicate(timeout=60)
            assert moved.returncode == 0, agent_err
        finally:
            end(run, signal.SIGKILL)
            if moved is not None:
                end(moved, signal.SIGKILL)
            subprocess.run(["ip", "link", "set", link, "up"], capture_output=True)
    s = read_summary(tmp_path / "summary.json")
    r2 = s.robots[2]
    # Braked to rest between the last command and the loss (lease 1.5 s, hold 0.3 s).
    assert r2.braked_frames is not None and r2.braked_frames > 0, r2
    assert r2.lost_at_s is not None and r2.rejoined_at_s is not None, r2
    assert r2.rejoined_at_s > r2.lost_at_s and r2.final_status, r2
    for r in (s.robots[0], s.robots[1], s.robots[3]):
        assert r.lost_at_s is None and r.final_status, r
    print(
        f"\nrobot 2: token gone {lost_after:.2f} s after the cut (link down {cut_s:.2f} s); "
        f"braked {r2.braked_frames} "
        f"frames; lost at {r2.lost_at_s} s, back at {r2.rejoined_at_s} s; RMSE after the "
        f"rejoin {r2.rmse_after_rejoin_m} m"
    )

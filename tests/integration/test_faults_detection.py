"""Issue 11, item 1: how fast a dead or a frozen robot is noticed, and the run goes on.

``kill -9`` closes the agent's TCP connection: its liveliness token goes at once. SIGSTOP
leaves the connection open: only the transport lease (protocol.zenoh_bus.LEASE_MS) ends
it. The observer is one more client of the router, so it sees what every neighbour's
liveliness watch sees. The lockstep sim must stop waiting for the frozen robot: the run
completes. Times are printed (``pytest -s``; the README's numbers come from here), not
asserted: a benchmark's numbers, not a unit test's. The waits are only generous guards.
"""

from __future__ import annotations

import json
import signal
import time
from pathlib import Path

from faults_harness import Observer, end, pid_of, popen, router, signal_pid
from harness import SWARM, new_swarm_id, processes_with, wait_progress, wait_until


def test_a_killed_and_a_frozen_robot_are_detected_and_lockstep_goes_on(tmp_path: Path) -> None:
    sid = new_swarm_id()
    with router() as ep, Observer(ep, sid) as seen:
        run = popen(
            *SWARM, "run", "circle", "--duration", "60", "--connect", ep, "--swarm-id", sid,
            "--out", str(tmp_path),
        )  # fmt: skip
        frozen = None
        try:
            wait_progress(run, 20)
            wait_until(lambda: all(seen.alive(i) for i in range(4)), 30, "4 live tokens")
            killed = pid_of(sid, " --id 3 ")
            t_kill = time.monotonic()
            signal_pid(killed, signal.SIGKILL)
            wait_until(lambda: seen.lost_after(3, t_kill) is not None, 30, "robot 3 to go")
            frozen = pid_of(sid, " --id 2 ")
            t_stop = time.monotonic()
            signal_pid(frozen, signal.SIGSTOP)
            wait_until(lambda: seen.lost_after(2, t_stop) is not None, 30, "robot 2 to go")
            kill_s, stop_s = seen.lost_after(3, t_kill), seen.lost_after(2, t_stop)
            assert kill_s is not None and stop_s is not None
            print(f"\ndetected: kill -9 after {kill_s:.3f} s, SIGSTOP after {stop_s:.3f} s")
            # A frozen process ignores SIGTERM: end it here, as an operator would.
            signal_pid(frozen, signal.SIGKILL)
            signal_pid(frozen, signal.SIGCONT)
            _, err = run.communicate(timeout=180)
            assert run.returncode == 0, err
            s = json.loads((tmp_path / "summary.json").read_text())
            robots = s["robots"]
            assert robots[3]["lost_at_s"] is not None and robots[2]["lost_at_s"] is not None
            assert robots[2]["lost_at_s"] >= robots[3]["lost_at_s"]
            for r in robots[:2]:
                assert r["lost_at_s"] is None and r["final_status"], r
            wait_until(lambda: processes_with(sid) == [], 15, "every process to end")
        finally:
            if frozen is not None:
                signal_pid(frozen, signal.SIGKILL)
                signal_pid(frozen, signal.SIGCONT)
            end(run, signal.SIGKILL)

"""Issue 11, item 3: a router killed and restarted mid-run does not end the swarm.

Realtime, every process a client of a `swarm router`: SIGKILL the router at 30% of the
run, start it again on the same endpoint a second later. Every session reconnects by
itself (zenoh retries), the sim takes the robots back when their tokens return, the
agents wait out the sim's absence (agents.shell.SIM_GONE_GRACE_S), and the run
completes. What the gap cost is counted: each robot's lost_at_s / rejoined_at_s, the
frames whose ground truth the tap never saw, the commands that missed their frame.
"""

from __future__ import annotations

import signal
import time
from pathlib import Path

from faults_harness import end, listening, popen, realtime_run, router
from harness import SWARM, new_swarm_id, wait_progress, wait_until

from protocol.zenoh_bus import free_endpoint
from swarm.summary import read_summary


def test_a_router_restart_mid_run_is_survived_and_counted(tmp_path: Path) -> None:
    ep, sid = free_endpoint(), new_swarm_id()
    first = popen(*SWARM, "router", "--listen", ep)
    wait_until(lambda: listening(ep), 30, "the router")
    run = popen(*realtime_run(ep, sid, tmp_path, 15))
    try:
        wait_progress(run, 30)
        t0 = time.monotonic()
        end(first, signal.SIGKILL)
        time.sleep(1.0)
        with router(ep):
            print(f"\nrouter down for {time.monotonic() - t0:.2f} s")
            _, err = run.communicate(timeout=180)
            assert run.returncode == 0, err
    finally:
        end(run, signal.SIGKILL)
        end(first, signal.SIGKILL)
    s = read_summary(tmp_path / "summary.json")
    assert all(code == 0 for code in (s.process_exit_codes or {}).values()), s.process_exit_codes
    for r in s.robots:
        assert r.final_status, r
        assert r.lost_at_s is not None and r.rejoined_at_s is not None, r
        assert r.rejoined_at_s > r.lost_at_s, r
    tot = s.totals
    assert tot.frames_recorded < tot.frames  # the gap is visible, not silent
    print(
        f"lost at {[r.lost_at_s for r in s.robots]} s, back at "
        f"{[r.rejoined_at_s for r in s.robots]} s; truth frames seen {tot.frames_recorded} "
        f"of {tot.frames}; deadline misses {tot.deadline_misses}; RMSE after the rejoin "
        f"{[r.rmse_after_rejoin_m for r in s.robots]} m"
    )

"""Issue 11, item 2: an agent restarted with the same id mid-run is taken back.

Realtime over a `swarm router`: SIGKILL robot 2's agent at 30% of the run, start a new
agent with the same id and the run's scenario (DIR/scenario.json) two seconds later. Its
token announces it; the sim takes it back (frames again, SimEvent "rejoined"); its brain
starts as a late joiner (a first broadcast of its own, its neighbours' states as they
come). The others are not restarted. summary.json records the loss and the rejoin, and
the robot's RMSE after the rejoin apart from its RMSE before the loss.
"""

from __future__ import annotations

import signal
import time
from pathlib import Path

from faults_harness import agent, end, pid_of, popen, realtime_run, router, signal_pid
from harness import new_swarm_id, wait_progress

from swarm.summary import read_summary

#: [m] a loose bound: the rejoined robot was held still while the formation moved on
REJOIN_RMSE_BOUND_M = 1.0


def test_a_restarted_agent_rejoins_the_formation(tmp_path: Path) -> None:
    sid = new_swarm_id()
    again = None
    with router() as ep:
        run = popen(*realtime_run(ep, sid, tmp_path, 15))
        try:
            wait_progress(run, 30)
            signal_pid(pid_of(sid, " --id 2 "), signal.SIGKILL)
            time.sleep(2.0)
            again = popen(*agent(ep, sid, 2, tmp_path / "scenario.json"))
            _, err = run.communicate(timeout=180)
            assert run.returncode == 0, err
            _, agent_err = again.communicate(timeout=60)
            assert again.returncode == 0, agent_err
        finally:
            end(run, signal.SIGKILL)
            if again is not None:
                end(again, signal.SIGKILL)
    s = read_summary(tmp_path / "summary.json")
    r2 = s.robots[2]
    assert r2.lost_at_s is not None and r2.rejoined_at_s is not None, r2
    assert r2.rejoined_at_s > r2.lost_at_s and r2.final_status, r2
    assert r2.rmse_after_rejoin_m is not None and r2.rmse_after_rejoin_m < REJOIN_RMSE_BOUND_M
    for r in (s.robots[0], s.robots[1], s.robots[3]):
        assert r.lost_at_s is None and r.rejoined_at_s is None and r.final_status, r
    print(
        f"\nrobot 2 lost at {r2.lost_at_s} s, back at {r2.rejoined_at_s} s; RMSE before the "
        f"loss {r2.rmse_m} m, after the rejoin {r2.rmse_after_rejoin_m} m"
    )

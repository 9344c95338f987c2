"""`swarm run` end to end: the sim and one agent per robot as processes over zenoh."""

from __future__ import annotations

import signal
import subprocess
from pathlib import Path

import pytest
from harness import (
    kill_robot_mid_run,
    new_swarm_id,
    processes_with,
    run_swarm,
    start_run,
    stop,
    wait_progress,
    wait_until,
)

from swarm import INTERRUPTED_LINE


def test_tap_counts_equal_agents_trigger_counts_over_real_zenoh(tmp_path: Path) -> None:
    sid = new_swarm_id()
    s = run_swarm(tmp_path, "circle", "--duration", "30", "--swarm-id", sid)
    assert s.transport == "zenoh" and s.clock == "lockstep" and len(s.robots) == 4
    for r in s.robots:
        # Nothing lost on loopback: what the tap saw is what each agent says it sent.
        assert r.final_status, r
        assert r.state_messages == r.triggers > 0, r
        assert r.dropped_messages == 0 and r.deadline_misses == 0, r
    assert all(r.rmse_m < 0.5 for r in s.robots if r.role == "follower")
    assert 0 < s.totals.message_ratio < 1
    assert s.process_exit_codes == {"sim": 0, **{f"agent {i}": 0 for i in range(4)}}
    assert processes_with(sid) == []


def test_periodic_baseline_sends_every_frame(tmp_path: Path) -> None:
    s = run_swarm(tmp_path, "circle", "--duration", "10", "--trigger", "periodic")
    assert s.trigger == "periodic"
    assert s.totals.message_ratio == 1.0
    assert all(r.state_messages == 100 for r in s.robots)


@pytest.mark.parametrize("localisation", ["relative", "anchors"])
def test_memory_and_zenoh_transports_agree_exactly(tmp_path: Path, localisation: str) -> None:
    args = ("circle", "--duration", "20", "--seed", "3", "--localisation", localisation)
    z = run_swarm(tmp_path / "z", *args, "--transport", "zenoh")
    m = run_swarm(tmp_path / "m", *args, "--transport", "memory")
    for rz, rm in zip(z.robots, m.robots, strict=True):
        assert rz.triggers == rm.triggers
        assert rz.mode_switches == rm.mode_switches
        assert rz.rmse_m == rm.rmse_m
        assert rz.formation_rmse_m == rm.formation_rmse_m
        assert rz.state_messages == rm.state_messages
        assert rz.sources == rm.sources
    followers = [r for r in z.robots if r.role == "follower"]
    if localisation == "relative":
        assert all(r.sources == ["robots", "odometry"] for r in followers)
    else:
        assert all("anchors" in r.sources for r in followers)
    assert z.robots[0].sources == ["anchors", "odometry", "lidar"]  # the leader


def _start(tmp_path: Path, sid: str) -> subprocess.Popen[str]:
    return start_run(tmp_path, sid, "circle", "--duration", "3000", "--quiet")


def _all_up(sid: str) -> bool:
    # the sim and four agents carry the swarm id in their argv (swarm run too)
    return len(processes_with(sid)) == 6


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_to_the_launcher_leaves_no_process_behind(
    tmp_path: Path, sig: signal.Signals
) -> None:
    # Only the launcher is signalled (Ctrl-C in a terminal reaches the whole group:
    # test_faults_mistakes); SIGTERM, as `kill` or a service manager sends, ends the run as
    # Ctrl-C does.
    sid = new_swarm_id()
    proc = _start(tmp_path, sid)
    try:
        wait_until(lambda: _all_up(sid), 30, "the sim and 4 agents")
        proc.send_signal(sig)
        # A hang guard, not a timing assertion (over 30 s at load 30 on 2 cores).
        _, err = proc.communicate(timeout=120)
        assert proc.returncode == 130, err
        assert err.splitlines()[-1] == INTERRUPTED_LINE, err
        wait_until(lambda: processes_with(sid) == [], 30, "every child to end")
    finally:
        stop(proc)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_the_first_signal_ends_a_memory_run(tmp_path: Path, sig: signal.Signals) -> None:
    # The sim's and agents' waits once ignored a cancel that came in the loop turn their
    # batch arrived (asyncio.wait_for on Python 3.11), which on the memory bus is every
    # turn: the run went on to its end.
    proc = start_run(tmp_path, "unused", "circle", "--duration", "300", "--transport", "memory")
    try:
        wait_progress(proc, 10)  # lockstep frames are stepping
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=120)  # a hang guard
        assert proc.returncode == 130, err
        assert err.splitlines()[-1] == INTERRUPTED_LINE, err
        assert "lost at" not in err, err
    finally:
        stop(proc)


def test_killing_the_launcher_orphans_nothing(tmp_path: Path) -> None:
    sid = new_swarm_id()
    proc = _start(tmp_path, sid)
    try:
        wait_until(lambda: _all_up(sid), 30, "the sim and 4 agents")
        proc.kill()  # SIGKILL: no cleanup code of the launcher runs
        proc.communicate()
        # Children notice that their parent is gone and end themselves.
        wait_until(lambda: processes_with(sid) == [], 15, "the orphans to end")
    finally:
        stop(proc)


def test_a_dead_agent_is_a_lost_robot_and_the_run_ends_cleanly(tmp_path: Path) -> None:
    duration_s = 8.0
    s, err = kill_robot_mid_run(tmp_path, 2, duration_s)
    assert "agent 2 exited with code -9" in err
    lost = s.robots[2].lost_at_s
    # Killed once the 20 % progress line is out (after frame 15 of 80), so noticed at frame
    # 16 or later; no upper bound: how soon is realtime detection, a benchmark's number.
    assert lost is not None and lost >= 0.2 * duration_s - 1e-9, lost
    assert s.robots[1].lost_at_s is None and s.robots[1].final_status
    assert s.totals.periodic_messages == 3 * 80 + round(lost / 0.1)

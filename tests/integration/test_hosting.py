"""Several robots in one agent process (`python -m agents --ids`), over real zenoh."""

from __future__ import annotations

from pathlib import Path

from harness import new_swarm_id, processes_with, run_swarm


def test_hosted_robots_are_participants_of_their_own_and_match_one_process_each(
    tmp_path: Path,
) -> None:
    sid = new_swarm_id()
    args = ("circle", "--robots", "5", "--duration", "10", "--seed", "2")
    hosted = run_swarm(tmp_path / "h", *args, "--hosts-per-process", "2", "--swarm-id", sid)
    alone = run_swarm(tmp_path / "m", *args, "--transport", "memory")
    # Three agent processes (0-1, 2-3, 4), each exiting cleanly.
    assert hosted.process_exit_codes == {
        "sim": 0,
        "agents 0-1": 0,
        "agents 2-3": 0,
        "agent 4": 0,
    }
    for rh, ra in zip(hosted.robots, alone.robots, strict=True):
        # Own keys and status: the tap counts each robot's messages and final status apart.
        assert rh.final_status and rh.state_messages == rh.triggers > 0, rh
        assert rh.dropped_messages == 0 and rh.deadline_misses == 0, rh
        # Same closed loop as one robot per process (memory transport): bit for bit.
        assert (rh.triggers, rh.rmse_m) == (ra.triggers, ra.rmse_m)
    assert hosted.totals.rtf > 0
    # What a frame cost, by process: each process's CPU holds at least its robots' steps.
    tot, frames = hosted.totals, hosted.totals.frames
    steps_s = sum(r.step_cpu_ms or 0.0 for r in hosted.robots) * frames / 1e3
    assert tot.agents_cpu_s is not None and tot.agents_cpu_s > steps_s > 0
    assert tot.sim_cpu_s and tot.swarm_cpu_s and tot.cpu_ms_per_frame
    cpu_s = tot.agents_cpu_s + tot.sim_cpu_s + tot.swarm_cpu_s
    assert abs(tot.cpu_ms_per_frame - 1e3 * cpu_s / frames) < 1e-2
    assert alone.totals.agents_cpu_s is None and alone.totals.swarm_cpu_s  # one process
    assert set(hosted.process_peak_rss_mb) == {"sim", "agents 0-1", "agents 2-3", "agent 4"}
    assert processes_with(sid) == []

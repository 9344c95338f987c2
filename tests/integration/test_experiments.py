"""The paper's strategy in whole runs over zenoh: obstacle avoidance and leader loss (§3, §4)."""

from __future__ import annotations

from pathlib import Path

from harness import kill_robot_mid_run, run_swarm


def test_obstacle_run_enters_and_leaves_avoidance_with_few_switches(tmp_path: Path) -> None:
    s = run_swarm(tmp_path, "obstacle")
    leader = s.robots[0]
    log = leader.switch_log
    assert any("->behaviour" in e and "obstacle" in e for e in log), log
    assert "behaviour->" in log[-1], log  # and it left avoidance again
    for r in s.robots:
        assert 1 <= r.mode_switches <= 4, r
        assert r.rmse_m < 0.5, r
        assert r.state_messages == r.triggers
    assert s.totals.message_ratio < 0.5
    # §4 "maintain the team shape", issue 7's bound: relative to the leader the followers
    # stay within 0.10 m RMSE round the swerve (docs/design.md, "Manoeuvres").
    for r in s.robots[1:]:
        assert r.formation_rmse_m is not None and r.formation_rmse_m <= 0.10, r


def test_followers_go_leaderless_when_the_leader_is_lost(tmp_path: Path) -> None:
    s, _ = kill_robot_mid_run(tmp_path, 0, 10.0)
    assert s.robots[0].lost_at_s is not None
    for r in s.robots[1:]:
        assert r.lost_at_s is None and r.final_status, r
        assert any(
            "leader" in e and ("virtual_structure" in e or "new_leader" in e) for e in r.switch_log
        ), r.switch_log
        # They kept tracking the reference instead of stalling.
        assert r.rmse_m < 0.5, r

"""Issue 11, item 5: ``--loss P`` loses P % of the state broadcasts before the bus,
seeded and counted, and the swarm degrades gracefully.

Over real zenoh processes, lockstep, 30 % loss: every broadcast a robot made either
reached the tap or is counted as lost; the run is as deterministic as a clean one (the
memory transport gives the same per-robot results); the followers still hold the
formation (the heartbeat and the trigger bound how stale a neighbour's view gets).
"""

from __future__ import annotations

import asyncio
from pathlib import Path

from harness import run_swarm as run_cli

from protocol.scenario import load_scenario
from swarm.launcher import RunOptions, run_swarm

DURATION = "20"
#: [m] a loose bound on follower RMSE at 30 % loss (measured: 0.070 m, 0.064 m clean)
RMSE_BOUND_M = 0.3


def test_lost_broadcasts_are_counted_and_the_run_is_deterministic(tmp_path: Path) -> None:
    z = run_cli(tmp_path / "zenoh", "circle", "--duration", DURATION, "--loss", "30")
    sc = load_scenario("circle")
    sc = sc.with_overrides(duration_s=float(DURATION), warmup_s=10.0)
    opts = RunOptions(transport="memory", out_dir=tmp_path / "mem", progress=False, loss=30.0)
    m = asyncio.run(run_swarm(sc, opts))
    assert z.totals.loss_dropped > 0
    for r in z.robots:
        # every broadcast the robot's trigger fired went out (the tap saw it) or was lost
        assert r.state_messages + (r.loss_dropped or 0) == r.triggers, r
        assert r.final_status
    keep = ("rmse_m", "state_messages", "loss_dropped", "triggers", "formation_rmse_m")
    assert [{k: getattr(r, k) for k in keep} for r in z.robots] == [
        {k: getattr(r, k) for k in keep} for r in m.robots
    ]
    rmse = z.totals.follower_rmse_m
    assert rmse is not None  # the followers' RMSE was measured
    assert rmse < RMSE_BOUND_M


def test_the_lossy_link_loses_its_share_seeded() -> None:
    from agents.lossy import LossyLink

    a, b = LossyLink(0.3, 1, 2), LossyLink(0.3, 1, 2)
    passed = [a.passes(seq) for seq in range(1, 10_001)]
    assert passed == [b.passes(seq) for seq in range(1, 10_001)]  # seeded
    assert 2800 < a.dropped < 3200 and a.dropped == passed.count(False)
    assert a.sent_seq == max(s for s, ok in zip(range(1, 10_001), passed, strict=True) if ok)

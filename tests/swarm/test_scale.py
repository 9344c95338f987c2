"""Event triggering keeps its accuracy as the swarm grows (in-process runs)."""

import asyncio
from pathlib import Path

from protocol.scenario import load_scenario, resize
from swarm.launcher import RunOptions, run_swarm


def _run(tmp_path: Path, robots: int, rule: str) -> dict:  # type: ignore[type-arg]
    sc = resize(load_scenario("circle"), robots)
    # Anchor mode: the neighbours are placed by their held broadcasts, whose hold error
    # this test is about (in relative mode each follower ranges them instead).
    sc = sc.with_overrides(
        duration_s=30.0, trigger={"rule": rule}, localisation={"followers": "anchors"}
    )
    opts = RunOptions(transport="memory", out_dir=tmp_path / rule, progress=False)
    return asyncio.run(run_swarm(sc, opts))


def test_twelve_robots_event_triggered_track_nearly_as_well_as_periodic(
    tmp_path: Path,
) -> None:
    event = _run(tmp_path, 12, "guarded")
    periodic = _run(tmp_path, 12, "periodic")
    e, p = event.totals, periodic.totals
    assert p.message_ratio == 1.0
    assert e.message_ratio < 0.1
    # Eleven held neighbour states must not amplify the hold error (cap_total_weight).
    assert e.follower_rmse_m < p.follower_rmse_m + 0.02
    assert max(r.max_error_m for r in event.robots) < 0.25

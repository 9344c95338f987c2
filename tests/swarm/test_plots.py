"""The run pictures: drawn from a short obstacle run into a temporary folder."""

from __future__ import annotations

import asyncio
import re
from pathlib import Path
from typing import Any

import matplotlib.image
import pytest

from protocol.scenario import load_scenario
from swarm import plots
from swarm.launcher import RunOptions, run_swarm_tap
from swarm.summary import Summary


@pytest.fixture(scope="module")
def obstacle_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Any, Any, Summary]:
    # 25 s: the leader meets the post about 20 s in, so there are mode switches to draw.
    sc = load_scenario("obstacle").with_overrides(duration_s=25.0, warmup_s=5.0)
    opts = RunOptions(
        transport="memory", out_dir=tmp_path_factory.mktemp("plots"), progress=False, record=False
    )
    summary, tap = asyncio.run(run_swarm_tap(sc, opts))
    return sc, tap, summary


def test_plot_run_writes_three_readable_pictures(
    obstacle_run: tuple[Any, Any, Summary], tmp_path: Path
) -> None:
    sc, tap, summary = obstacle_run
    paths = plots.plot_run(sc, tap, summary, tmp_path, "Fig. 8")
    assert [p.name for p in paths] == ["trajectories.png", "error.png", "events.png"]
    for p in paths:
        img = matplotlib.image.imread(p)
        assert img.shape[0] > 300 and img.shape[1] > 500, (p, img.shape)


def test_figures_have_units_legends_and_obstacles(
    obstacle_run: tuple[Any, Any, Summary],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    sc, tap, summary = obstacle_run
    figs: dict[str, Any] = {}
    monkeypatch.setattr(plots, "_save", lambda fig, path: figs.setdefault(path.name, fig) and path)
    plots.plot_run(sc, tap, summary, tmp_path, "Fig. 8")
    traj = figs["trajectories.png"].axes[0]
    assert traj.get_xlabel() == "x [m]" and traj.get_ylabel() == "y [m]"
    assert traj.get_aspect() == 1.0
    legend = [t.get_text() for t in traj.get_legend().get_texts()]
    assert {"obstacle", "start", "end", "UWB anchor", "robot 0 (leader)"} <= set(legend)
    assert len(traj.patches) == len(sc.obstacles) == 1
    err = figs["error.png"].axes
    assert [a.get_ylabel() for a in err] == ["tracking error [m]", "formation error [m]"]
    assert err[1].get_xlabel() == "time t [s]"
    events = figs["events.png"].axes[0]
    labels = [t.get_text() for t in events.texts]
    switches = sum(r.mode_switches for r in summary.robots)
    markers = [ln for ln in events.lines if ln.get_marker() == "v"]
    assert switches > 0 and len(markers) == switches, markers
    gap = 0.06 * sc.duration_s
    runs = [plots.switch_labels(plots.switch_times(r.switch_log), gap) for r in summary.robots]
    assert labels == [text for run in runs for _, _, text in run]
    assert all(re.fullmatch(r"(\d+x )?→ \S+", label) for label in labels), labels


def test_switches_close_together_share_one_label() -> None:
    switches = [(10.0, "l-phi->l-l"), (11.0, "l-l->l-phi"), (30.0, "l-phi->l-l")]
    assert plots.switch_labels(switches, 3.0) == [
        (10.0, 11.0, "2x → l-phi"),
        (30.0, 30.0, "→ l-l"),
    ]
    assert plots.switch_labels(switches, 0.5) == [
        (10.0, 10.0, "→ l-l"),
        (11.0, 11.0, "→ l-phi"),
        (30.0, 30.0, "→ l-l"),
    ]


def test_switch_times_parse_the_supervisor_log() -> None:
    log = [
        "21.0 leader_follower->behaviour: obstacle 1.2 m",
        "41.5 behaviour->leader_follower: clear",
    ]
    assert plots.switch_times(log) == [
        (21.0, "leader_follower->behaviour"),
        (41.5, "behaviour->leader_follower"),
    ]
    assert plots.switch_times(["garbled"]) == []

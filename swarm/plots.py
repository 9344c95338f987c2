"""The pictures of a run: trajectories (the paper's Figs. 6-8), errors over time, events.

Drawn with matplotlib's Agg backend (files only, no display), from what the tap recorded:
ground truth, the state broadcasts it counted, and the agents' final statuses.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # files only: no display needed, before pyplot is imported

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch, Polygon
from numpy.typing import NDArray

from protocol.paths import formation_reference
from protocol.scenario import Scenario
from swarm.metrics import formation_errors, tracking_errors
from swarm.summary import RobotResult, Summary
from swarm.tap import Tap

__all__ = ["plot_errors", "plot_events", "plot_run", "plot_trajectories", "switch_times"]

FloatArray = NDArray[np.float64]
DPI = 120
_REASON_COLOURS = {
    "first": "tab:green",
    "threshold": "tab:blue",
    "heartbeat": "tab:orange",
    "periodic": "tab:gray",
    "mode": "tab:red",
}


def _colour(i: int) -> str:
    return f"C{i % 10}"


def _label(i: int) -> str:
    return "robot 0 (leader)" if i == 0 else f"robot {i}"


def _times(scenario: Scenario, tap: Tap) -> FloatArray:
    seen = np.isfinite(tap.truth_t)
    return np.where(seen, tap.truth_t, np.arange(scenario.frames) * scenario.period_s)


def _title(scenario: Scenario, what: str, note: str = "") -> str:
    rule = scenario.trigger.rule
    trig = "periodic" if rule == "periodic" else f"event-triggered ({rule})"
    return f"{scenario.name}: {what}, {trig}, seed {scenario.seed}{note}"


def plot_trajectories(scenario: Scenario, tap: Tap, path: Path, figure: str = "") -> Path:
    """Reference path, every robot's true trajectory, obstacles, anchors, start/end marks.

    Parameters
    ----------
    figure : str
        The paper's figure this corresponds to (e.g. "Fig. 6"), put in the title.
    """
    t = _times(scenario, tap)
    p = tap.truth_p  # (K, N, 2) [m, world]
    fig, ax = plt.subplots(figsize=(7.5, 6.5), dpi=DPI)
    for obs in scenario.obstacles:
        shape = (
            Circle(obs.center, obs.radius)
            if obs.kind == "circle"
            else Polygon(np.asarray(obs.points), closed=True)
        )
        shape.set(facecolor="0.55", edgecolor="black", hatch="//", zorder=2)
        ax.add_patch(shape)
    if scenario.arena.anchors:
        a = np.asarray(scenario.arena.anchors)
        ax.plot(a[:, 0], a[:, 1], "k^", ms=9, zorder=3)
    ref0 = formation_reference(scenario, 0, t).position
    # References on top of the trajectories: a robot that tracks well would hide them.
    ax.plot(ref0[:, 0], ref0[:, 1], "k--", lw=1.1, zorder=6)
    for i in range(scenario.robots):
        ref = formation_reference(scenario, i, t).position
        if i:
            ax.plot(ref[:, 0], ref[:, 1], ":", color="0.15", lw=1.0, zorder=6)
        ok = np.isfinite(p[:, i, 0])
        xy = p[ok, i]
        if not len(xy):
            continue
        ax.plot(xy[:, 0], xy[:, 1], "-", color=_colour(i), lw=1.8, zorder=4)
        ax.plot(*xy[0], "o", color=_colour(i), mec="black", ms=8, zorder=5)
        ax.plot(*xy[-1], "s", color=_colour(i), mec="black", ms=8, zorder=5)
    _formation_outline(ax, p, scenario.robots)
    handles: list[Any] = [
        Line2D([], [], color=_colour(i), lw=1.8, label=_label(i)) for i in range(scenario.robots)
    ]
    handles += [
        Line2D([], [], color="black", ls="--", label="leader's reference path"),
        Line2D([], [], color="0.15", ls=":", label="followers' references\n(leader's + offset)"),
        Line2D([], [], color="0.4", marker="o", ls="", mec="black", label="start"),
        Line2D([], [], color="0.4", marker="s", ls="", mec="black", label="end"),
        Line2D([], [], color="0.6", lw=0.8, label="formation at start / end"),
    ]
    if scenario.obstacles:
        handles.append(Patch(facecolor="0.55", edgecolor="black", hatch="//", label="obstacle"))
    if scenario.arena.anchors:
        handles.append(Line2D([], [], color="black", marker="^", ls="", label="UWB anchor"))
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    _fit(ax, p, scenario)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(True, alpha=0.3)
    note = f" (the paper's {figure})" if figure else ""
    ax.set_title(_title(scenario, "trajectories", note), fontsize=10)
    return _save(fig, path)


def _fit(ax: Axes, p: FloatArray, scenario: Scenario) -> None:
    """Equal axes around the trajectories, the obstacles and the anchors, 0.5 m margin."""
    pts = [p[np.isfinite(p[:, :, 0])]]
    pts += [np.asarray(scenario.arena.anchors).reshape(-1, 2)]
    for obs in scenario.obstacles:
        c, r = np.asarray(obs.center), obs.radius
        pts.append(np.asarray(obs.points) if obs.kind == "polygon" else np.array([c - r, c + r]))
    xy = np.concatenate([q for q in pts if len(q)])
    lo, hi = xy.min(axis=0) - 0.5, xy.max(axis=0) + 0.5
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal", adjustable="box")


def _formation_outline(ax: Axes, p: FloatArray, n: int) -> None:
    """Lines from the leader to each follower at the first and the last recorded frame."""
    ok = np.flatnonzero(np.all(np.isfinite(p[:, :, 0]), axis=1))
    if not len(ok) or n < 2:
        return
    for k in (ok[0], ok[-1]):
        for i in range(1, n):
            seg = p[k, [0, i]]
            ax.plot(seg[:, 0], seg[:, 1], "-", color="0.6", lw=0.8, zorder=3)


def plot_errors(scenario: Scenario, tap: Tap, path: Path, robots: list[RobotResult]) -> Path:
    """Tracking error of every robot and formation error of every follower over time.

    ``robots`` is the summary's per-robot list: the legends show each robot's RMSE.
    """
    lost_at = [r.lost_at_s for r in robots]
    t = _times(scenario, tap)
    whole = scenario.with_overrides(warmup_s=0.0)  # draw the warm-up too
    te = tracking_errors(whole, t, tap.truth_p, lost_at).error
    fe = formation_errors(whole, t, tap.truth_p, lost_at).error
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 6), dpi=DPI, sharex=True)
    for i in range(scenario.robots):
        r = robots[i]
        label = f"{_label(i)}, RMSE {_rmse(r.rmse_m)}"
        ax1.plot(t, te[:, i], color=_colour(i), lw=1.2, label=label)
        if i:
            label = f"{_label(i)}, RMSE {_rmse(r.formation_rmse_m)}"
            ax2.plot(t, fe[:, i], color=_colour(i), lw=1.2, label=label)
    for ax in (ax1, ax2):
        ax.axvspan(0, scenario.warmup_s, color="0.9", label="warm-up (not in the RMSE)")
        ax.set_ylim(bottom=0)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8, loc="upper right")
    ax1.set_ylabel("tracking error [m]")
    ax1.set_title(
        _title(scenario, "errors over time")
        + "\ntracking: distance from the robot's reference (leader's reference path + its offset)",
        fontsize=9,
    )
    ax2.set_ylabel("formation error [m]")
    ax2.set_title(
        "formation: error of the position relative to the leader's true position, against "
        "the offset",
        fontsize=9,
    )
    ax2.set_xlabel("time t [s]")
    return _save(fig, path)


def _rmse(x: float | None) -> str:
    return "-" if x is None else f"{x:.3f} m"


#: broadcast reasons from the most to the least frequent: the rare ones are drawn on top
_DRAW_ORDER = ("periodic", "threshold", "heartbeat", "mode", "first")


def _draw_order(reason: str) -> int:
    return _DRAW_ORDER.index(reason) if reason in _DRAW_ORDER else -1


def switch_times(log: list[str]) -> list[tuple[float, str]]:
    """``(t, "old->new")`` of each ``"t old->new: reason"`` supervisor log entry."""
    out = []
    for entry in log:
        head, _, _ = entry.partition(":")
        t_text, _, change = head.partition(" ")
        try:
            out.append((float(t_text), change.strip()))
        except ValueError:
            continue
    return out


def switch_labels(
    switches: list[tuple[float, str]], gap_s: float
) -> list[tuple[float, float, str]]:
    """One label per run of switches less than ``gap_s`` apart: ``(first t, last t, text)``,
    the text the mode the run ends in and how many switches it took (labels side by side
    ran into each other)."""
    runs: list[list[tuple[float, str]]] = []
    for t, change in switches:
        if runs and t - runs[-1][-1][0] < gap_s:
            runs[-1].append((t, change))
        else:
            runs.append([(t, change)])
    return [
        (
            run[0][0],
            run[-1][0],
            ("" if len(run) == 1 else f"{len(run)}x ") + "→ " + run[-1][1].partition("->")[2],
        )
        for run in runs
    ]


def _count(switches: int | None) -> str:
    return "1 switch" if switches == 1 else f"{switches or 0} switches"


def plot_events(scenario: Scenario, tap: Tap, path: Path, summary: Summary) -> Path:
    """Each robot's state broadcasts (ticks, by reason) and mode switches (labelled)."""
    n = scenario.robots
    fig, ax = plt.subplots(figsize=(10, 1.2 + 1.1 * n), dpi=DPI)
    by_robot: dict[int, list[tuple[float, str]]] = {i: [] for i in range(n)}
    for i, t, reason in tap.broadcast_log:
        by_robot[i].append((t, reason))
    reasons_seen: set[str] = set()
    for i in range(n):
        y = n - 1 - i
        for reason in sorted({r for _, r in by_robot[i]}, key=_draw_order):
            ts = [t for t, r in by_robot[i] if r == reason]
            ax.vlines(ts, y - 0.3, y + 0.3, color=_REASON_COLOURS.get(reason, "black"), lw=1.0)
            reasons_seen.add(reason)
        switches = switch_times(summary.robots[i].switch_log)
        for t, _ in switches:
            ax.plot(t, y + 0.38, "v", color="black", ms=6)
        for first, last, text in switch_labels(switches, 0.06 * scenario.duration_s):
            # After the run's last marker; near the right edge, before its first instead.
            right = last > 0.85 * scenario.duration_s
            ax.annotate(
                text,
                (first if right else last, y + 0.38),
                xytext=(-4 if right else 4, 0),
                textcoords="offset points",
                fontsize=7,
                va="center",
                ha="right" if right else "left",
            )
    ax.set_yticks(
        range(n),
        [
            f"{_label(i)}\n{len(by_robot[i])} sent, {_count(summary.robots[i].mode_switches)}"
            for i in reversed(range(n))
        ],
        fontsize=8,
    )
    ax.set_ylim(-0.6, n - 0.1)
    pad = 0.01 * scenario.duration_s  # a broadcast at t = 0 is not hidden by the axis
    ax.set_xlim(-pad, scenario.duration_s + pad)
    ax.set_xlabel("time t [s]")
    ax.grid(True, axis="x", alpha=0.3)
    handles: list[Any] = [
        Line2D([], [], color=_REASON_COLOURS.get(r, "black"), lw=1.5, label=f"broadcast: {r}")
        for r in sorted(reasons_seen)
    ]
    handles.append(Line2D([], [], color="black", marker="v", ls="", label="mode switch"))
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    ax.set_title(_title(scenario, "state broadcasts and mode switches"), fontsize=10)
    return _save(fig, path)


def plot_run(
    scenario: Scenario, tap: Tap, summary: Summary, out_dir: Path, figure: str = ""
) -> list[Path]:
    """trajectories.png, error.png and events.png of one run in ``out_dir``."""
    return [
        plot_trajectories(scenario, tap, out_dir / "trajectories.png", figure),
        plot_errors(scenario, tap, out_dir / "error.png", summary.robots),
        plot_events(scenario, tap, out_dir / "events.png", summary),
    ]


def _save(fig: Any, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
    return path

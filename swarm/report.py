"""summary.json and the per-robot table printed at the end of a run."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from protocol.scenario import Scenario
from swarm.metrics import formation_errors, tracking_errors
from swarm.summary import RobotResult, Summary, Totals, encode_summary
from swarm.table import Column, cell, format_rows
from swarm.tap import Tap

__all__ = ["SUMMARY_FILE", "build_summary", "format_table", "write_summary"]

#: the summary's file name in a run's (or a replay's) output directory
SUMMARY_FILE = "summary.json"


def _num(x: float) -> float | None:
    return None if not math.isfinite(x) else round(float(x), 6)


def build_summary(
    scenario: Scenario,
    tap: Tap,
    *,
    transport: str,
    wall_s: float,
    swarm_cpu_s: float | None = None,
) -> Summary:
    """The summary of a finished run, from what the tap counted and recorded.

    ``periodic_messages`` is what broadcasting every frame would have sent: one state
    message per live robot per frame. ``message_ratio`` = state_messages / that.
    ``swarm_cpu_s``: the swarm process's CPU time over the run [s], if not the tap's own
    measure (``swarm replay`` takes it from the recording).
    """
    n, frames = scenario.robots, scenario.frames
    report = tap.report
    lost_at: list[float | None] = list(report.lost_at) if report else [None] * n
    for i, tl in tap.lost.items():
        lost_at[i] = lost_at[i] if lost_at[i] is not None else tl
    seen = np.isfinite(tap.truth_t)
    t = np.where(seen, tap.truth_t, np.arange(frames) * scenario.period_s)
    te = tracking_errors(scenario, t, tap.truth_p, lost_at)
    fe = formation_errors(scenario, t, tap.truth_p, lost_at)
    rejoined_at: list[float | None] = (
        list(report.rejoined_at) if report and report.rejoined_at else [None] * n
    )
    for i, tr in tap.rejoined.items():
        rejoined_at[i] = rejoined_at[i] if rejoined_at[i] is not None else tr
    # after a rejoin: its error from then on, apart from rmse_m (which stops at the loss)
    after = tracking_errors(scenario, t, tap.truth_p) if any(rejoined_at) else None
    robots = []
    periodic = 0
    for i in range(n):
        st = tap.status.get(i)
        lost, back = lost_at[i], rejoined_at[i]
        alive_frames = frames if lost is None else round(lost / scenario.period_s)
        if lost is not None and back is not None:
            alive_frames += frames - round(back / scenario.period_s)
        periodic += alive_frames
        rmse_after = None
        if after is not None and back is not None:
            tail = after.error[t >= back - 1e-9, i]
            tail = tail[np.isfinite(tail)]
            rmse_after = _num(float(np.sqrt(np.mean(tail * tail)))) if tail.size else None
        robots.append(
            RobotResult(
                id=i,
                role="leader" if i == 0 else "follower",
                rmse_m=_num(te.rmse_m[i]),
                max_error_m=_num(te.max_error_m[i]),
                state_messages=int(tap.state_messages[i]),
                state_bytes=int(tap.state_bytes[i]),
                triggers=st.triggers if st else None,
                heartbeats=st.heartbeats if st else None,
                mode_switches=st.mode_switches if st else None,
                dropped_messages=st.dropped_messages if st else None,
                deadline_misses=int(report.deadline_misses[i]) if report else None,
                lost_at_s=lost_at[i],
                final_status=bool(st and st.final),
                sources=list(st.sources) if st else [],
                rejected_ranges=st.rejected_ranges if st else None,
                switch_log=list(st.switch_log) if st else [],
                formation_rmse_m=_num(fe.rmse_m[i]),
                formation_max_m=_num(fe.max_error_m[i]),
                loss_dropped=st.loss_dropped if st else None,
                rejoined_at_s=back,
                rmse_after_rejoin_m=rmse_after,
                braked_frames=int(report.braked_frames[i])
                if report and report.braked_frames
                else None,
                step_p50_ms=st.step_p50_ms if st else None,
                step_p99_ms=st.step_p99_ms if st else None,
                step_max_ms=st.step_max_ms if st else None,
                step_cpu_ms=st.step_cpu_ms if st else None,
                turnaround_p50_ms=st.turnaround_p50_ms if st else None,
                turnaround_p99_ms=st.turnaround_p99_ms if st else None,
                turnaround_max_ms=st.turnaround_max_ms if st else None,
                compiled_core=st.compiled_core if st else None,
            )
        )
    cpu = _cpu_totals(tap, transport, frames, tap.cpu_s if swarm_cpu_s is None else swarm_cpu_s)
    total_msgs = int(tap.state_messages.sum())
    follower_rmse = [float(x) for x in te.rmse_m[1:] if np.isfinite(x)]
    formation_rmse = [float(x) for x in fe.rmse_m[1:] if np.isfinite(x)]
    return Summary(
        scenario=scenario.name,
        trigger="periodic" if scenario.trigger.rule == "periodic" else "event",
        trigger_rule=scenario.trigger.rule,
        seed=scenario.seed,
        robots_count=n,
        duration_s=scenario.duration_s,
        period_s=scenario.period_s,
        transport=transport,
        clock=scenario.clock.mode,
        uwb_sigma_m=scenario.uwb.sigma_m,
        error_reference="reference path (absolute, anchors present)"
        if scenario.arena.anchors
        else "reference path (no anchors: absolute position unobservable)",
        robots=robots,
        totals=Totals(
            state_messages=total_msgs,
            state_bytes=int(tap.state_bytes.sum()),
            periodic_messages=periodic,
            message_ratio=round(total_msgs / periodic, 6) if periodic else None,
            follower_rmse_m=_num(float(np.mean(follower_rmse))) if follower_rmse else None,
            sensor_messages=tap.sensor_messages,
            sensor_bytes=tap.sensor_bytes,
            command_messages=tap.command_messages,
            frames_recorded=int(seen.sum()),
            frames=frames,
            invalid_messages_at_tap=tap.invalid,
            tap_overflowed=tap.overflowed,
            sim_dropped_messages=report.dropped_messages if report else None,
            deadline_misses=int(sum(report.deadline_misses)) if report else None,
            sim_wall_s=round(report.wall_s, 3) if report else None,
            sim_behind_max_s=round(report.behind_max_s, 4) if report else None,
            command_delay_max_s=round(report.delay_max_s, 4) if report else None,
            wall_s=round(wall_s, 3),
            follower_formation_rmse_m=_num(float(np.mean(formation_rmse)))
            if formation_rmse
            else None,
            # real-time factor: simulated seconds per wall second of the sim's stepping loop
            rtf=round(scenario.duration_s / report.wall_s, 3)
            if report and report.wall_s > 0
            else None,
            loss_dropped=sum(r.loss_dropped or 0 for r in robots),
            **cpu,
        ),
        # every sample the tap counted, per key (a recording's per-topic counts match it)
        messages_by_key=dict(sorted(tap.messages_by_key.items())),
    )


def _cpu_totals(
    tap: Tap, transport: str, frames: int, swarm_cpu_s: float | None
) -> dict[str, float | None]:
    """The CPU fields of :class:`Totals`: per process kind, per frame and per step.

    On the memory transport the swarm process is the whole run, and the agents and the sim
    report none of their own.
    """
    agents = [st.process_cpu_s for st in tap.status.values() if st.process_cpu_s is not None]
    steps = [st.step_cpu_ms for st in tap.status.values() if st.step_cpu_ms is not None]
    # Rounded before they are added up: a replay has only the rounded swarm figure.
    agents_s = _round3(sum(agents) if agents else None)
    sim_s = _round3(tap.report.cpu_s if tap.report is not None else None)
    swarm_s = _round3(swarm_cpu_s)
    parts = [swarm_s] if transport == "memory" else [swarm_s, sim_s, agents_s]
    known = [x for x in parts if x is not None]
    per_frame = 1e3 * sum(known) / frames if frames and len(known) == len(parts) else None
    return {
        "agents_cpu_s": agents_s,
        "sim_cpu_s": sim_s,
        "swarm_cpu_s": swarm_s,
        "cpu_ms_per_frame": _round3(per_frame),
        "step_cpu_ms": _round3(float(np.mean(steps)) if steps else None),
    }


def _round3(x: float | None) -> float | None:
    return None if x is None else round(x, 3)


def format_cpu(summary: Summary, recorded: bool = False) -> str | None:
    """One line: what a frame cost in CPU, by process kind; None if not measured.

    ``recorded``: the figures are the recorded run's (a replay's summary carries them
    from the recording), and the line says so.
    """
    tot = summary.totals
    if tot.cpu_ms_per_frame is None:
        return None
    if recorded:
        return "recorded run: " + (format_cpu(summary) or "")
    f, n = tot.frames, summary.robots_count
    step = f"Brain.step {cell(tot.step_cpu_ms, '.2f')} ms per robot"
    rtf = f"rtf {cell(tot.rtf, '.3f')}"
    agents, sim, swarm = tot.agents_cpu_s, tot.sim_cpu_s, tot.swarm_cpu_s
    if summary.transport == "memory" or agents is None or sim is None or swarm is None:
        return f"CPU per frame {tot.cpu_ms_per_frame:.1f} ms, one process ({step}); {rtf}"
    return (
        f"CPU per frame {tot.cpu_ms_per_frame:.1f} ms: {n} agents "
        f"{1e3 * agents / f:.1f} ({step}), sim {1e3 * sim / f:.1f}, "
        f"swarm (router, tap) {1e3 * swarm / f:.1f}; {rtf}"
    )


def write_summary(summary: Summary, out_dir: Path) -> Path:
    """``out_dir/summary.json``; returns its path."""
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / SUMMARY_FILE
    path.write_bytes(encode_summary(summary))
    return path


#: the per-robot table of ``swarm run`` (README "What `make run` shows" is its output)
ROBOT_COLUMNS = (
    Column("robot", width=5),
    Column("role", width=8, left=True),
    Column("rmse_m", ".3f", 7),
    Column("max_m", ".3f", 7),
    Column("form_m", ".3f", 7),
    Column("state_msgs", width=10),
    Column("bytes", width=8),
    Column("triggers", width=8),
    Column("heartb", width=6),
    Column("switches", width=8),
    Column("dropped", width=7),
    Column("misses", width=6),
    Column("lost_at_s", ".10g", 9),  # k·h: 11.700000000000001 printed 11.7
)


def format_table(summary: Summary, recorded: bool = False) -> str:
    """A fixed-width per-robot table with the totals underneath (``recorded``: see
    :func:`format_cpu`)."""
    rows = [
        (
            r.id,
            r.role,
            r.rmse_m,
            r.max_error_m,
            r.formation_rmse_m,
            r.state_messages,
            r.state_bytes,
            r.triggers,
            r.heartbeats,
            r.mode_switches,
            r.dropped_messages,
            r.deadline_misses,
            r.lost_at_s,
        )
        for r in summary.robots
    ]
    table = format_rows(ROBOT_COLUMNS, rows, rule=True)
    tot = summary.totals
    return "\n".join(
        [
            table,
            "-" * len(table.splitlines()[0]),
            f"state messages {tot.state_messages} of {tot.periodic_messages} periodic "
            f"(ratio {cell(tot.message_ratio, '.4f')}), {tot.state_bytes} bytes; "
            f"follower RMSE {cell(tot.follower_rmse_m, '.3f')} m, formation "
            f"{cell(tot.follower_formation_rmse_m, '.3f')} m "
            f"[{summary.trigger_rule} trigger, {summary.transport}, {summary.clock}, "
            f"seed {summary.seed}]",
            *filter(None, [format_cpu(summary, recorded)]),
        ]
    )

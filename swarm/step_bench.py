"""``swarm bench step``: the robots' controller, ``Brain.step``, timed on a run's recording.

A recording holds every sensor frame and state broadcast of a run, in the order the tap
consumed them. Fed in that order into fresh brains in one process, they reproduce the
run's every command and broadcast to the bit: lockstep frames name the broadcasts they
wait for, and a brain holds what a frame names whatever order its messages came in. So
the replay checks itself (``commands_differing``, ``broadcasts_differing``: 0 for a
nominal run) and times each step hot, the same inputs again in the same process, which a
live run cannot: there, one process per robot shares two cores with thirty others, each
step finds its data gone from the caches, and summary.json's ``step_cpu_ms`` is that cold
cost (README, "What one process per robot costs").

Each build replays in a child process of its own (``python -m swarm.step_bench``), the
compiled core if ``make`` built it and then pure Python (``SWARM_PURE=1``), one after the
other in one run, so the ratio compares like with like. A recording of a run with faults
does not reproduce: liveliness (a robot lost, back) is not in it.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Literal, NamedTuple

import msgspec
import numpy as np
from msgspec import Meta

from protocol.messages import Command, SensorFrame, StateBroadcast
from protocol.runtime import settle_gc, single_thread_blas
from protocol.scenario import Scenario
from swarm.recording import RecordingError, read_recording
from swarm.table import Column, format_rows

__all__ = [
    "DEFAULT_REPEATS",
    "StepReport",
    "StepTimes",
    "format_table",
    "load_inputs",
    "replay_steps",
    "run_step_bench",
]

#: what ``--repeat`` defaults to: timed passes over the recording after the checking one
DEFAULT_REPEATS = 3


class StepTimes(msgspec.Struct, frozen=True, tag="swarm.step/1"):
    """One build's replay of a recording: its steps' times and what they reproduced."""

    build: Annotated[
        Literal["compiled", "pure"],
        Meta(description="compiled: the core `make` builds (agents/accel.py); pure: Python"),
    ]
    steps: Annotated[int, Meta(ge=0, description="Brain.step calls timed (every pass)")]
    mean_ms: Annotated[float, Meta(ge=0, description="[ms] their mean, wall time")]
    p50_ms: Annotated[float, Meta(ge=0, description="[ms] their median")]
    p99_ms: Annotated[float, Meta(ge=0, description="[ms] their 99th percentile")]
    commands: Annotated[int, Meta(ge=0, description="recorded commands replayed against")]
    commands_differing: Annotated[
        int, Meta(ge=0, description="steps whose command is not the recorded one (or none is)")
    ]
    broadcasts: Annotated[int, Meta(ge=0, description="recorded state broadcasts")]
    broadcasts_differing: Annotated[
        int, Meta(ge=0, description="steps whose broadcast is not the recorded one")
    ]


class StepReport(msgspec.Struct, frozen=True, tag="swarm.step-report/1"):
    """step.json: every build's replay of one recording."""

    recording: Annotated[str, Meta(description="the run.mcap replayed")]
    robots: Annotated[int, Meta(ge=1, description="robots of its scenario")]
    frames: Annotated[int, Meta(ge=0, description="sensor frames in it")]
    repeats: Annotated[int, Meta(ge=1, description="timed passes per build")]
    rows: list[StepTimes]
    compiled_over_pure: Annotated[
        float | None,
        Meta(description="mean step compiled / pure; None unless both builds ran"),
    ] = None


class Inputs(NamedTuple):
    """What a replay feeds and checks against, from one recording."""

    scenario: Scenario
    #: sensor frames and state broadcasts, in the order the tap consumed them
    messages: list[SensorFrame | StateBroadcast]
    #: the recorded command of each (robot, frame)
    commands: dict[tuple[int, int], Command]
    #: the recorded broadcast of each (robot, seq)
    broadcasts: dict[tuple[int, int], StateBroadcast]


def load_inputs(path: Path) -> Inputs:
    """The sensor frames, broadcasts and commands of the recording at ``path``.

    Raises
    ------
    RecordingError
        Unreadable, or holding no sensor frame (a run without recording, an external tap).
    """
    rec = read_recording(path)
    messages: list[SensorFrame | StateBroadcast] = []
    commands: dict[tuple[int, int], Command] = {}
    broadcasts: dict[tuple[int, int], StateBroadcast] = {}
    for m in rec.messages():
        match m.message:
            case SensorFrame() as frame:
                messages.append(frame)
            case StateBroadcast() as st:
                messages.append(st)
                broadcasts[st.robot, st.seq] = st
            case Command() as cmd:
                commands[cmd.robot, cmd.frame] = cmd
            case _:
                pass
    if not any(isinstance(m, SensorFrame) for m in messages):
        raise RecordingError(f"{path} holds no sensor frame to replay")
    return Inputs(rec.scenario, messages, commands, broadcasts)


def _replay_once(inputs: Inputs, times: list[float] | None) -> tuple[int, int]:
    """Feed every input into fresh brains once; append each step's time [s] to ``times``.

    Returns the commands and broadcasts that differ from the recorded ones.
    """
    from agents.brain import Brain
    from agents.references import FrameReferences

    sc = inputs.scenario
    refs = FrameReferences(sc)
    brains = [Brain(sc, r, refs) for r in range(sc.robots)]
    cmd_diff = st_diff = 0
    clock = time.perf_counter
    for m in inputs.messages:
        if isinstance(m, StateBroadcast):
            for brain in brains:
                brain.receive(m)
            continue
        if not 0 <= m.robot < sc.robots:
            continue
        start = clock()
        step = brains[m.robot].step(m)
        took = clock() - start
        if step is None:
            continue
        if times is not None:
            times.append(took)
        rec = inputs.commands.get((m.robot, m.frame))
        c = step.command
        if rec is None or rec.u != c.u or rec.state_seq != c.state_seq:
            cmd_diff += 1
        sent = step.broadcast
        if sent is not None and inputs.broadcasts.get((sent.robot, sent.seq)) != sent:
            st_diff += 1
    return cmd_diff, st_diff


def replay_steps(inputs: Inputs, repeats: int) -> StepTimes:
    """This process's build replaying ``inputs``: one checking pass, ``repeats`` timed.

    The checking pass warms the caches and counts what differs from the recording; the
    timed passes, with the collector as the agents run it (:func:`settle_gc`), give the
    times.
    """
    from agents.accel import running_compiled

    cmd_diff, st_diff = _replay_once(inputs, None)
    settle_gc()
    times: list[float] = []
    for _ in range(repeats):
        _replay_once(inputs, times)
    ms = np.array(times) * 1e3
    return StepTimes(
        build="compiled" if running_compiled() else "pure",
        steps=len(times),
        mean_ms=round(float(ms.mean()), 4) if len(ms) else 0.0,
        p50_ms=round(float(np.percentile(ms, 50)), 4) if len(ms) else 0.0,
        p99_ms=round(float(np.percentile(ms, 99)), 4) if len(ms) else 0.0,
        commands=len(inputs.commands),
        commands_differing=cmd_diff,
        broadcasts=len(inputs.broadcasts),
        broadcasts_differing=st_diff,
    )


def _child_replay(recording: Path, repeats: int, pure: bool) -> StepTimes:
    """:func:`replay_steps` in a child process: pure Python, or the compiled core if
    built (else pure, which the row's ``build`` says)."""
    from agents.accel import PURE_ENV
    from swarm.launcher import RunError

    env = {**os.environ, PURE_ENV: "1" if pure else "0"}
    args = [sys.executable, "-P", "-m", "swarm.step_bench", str(recording), str(repeats)]
    done = subprocess.run(args, env=env, capture_output=True, check=False)
    if done.returncode != 0:
        why = done.stderr.decode(errors="replace").strip().splitlines()
        raise RunError(f"the replay of {recording} failed: {why[-1] if why else '?'}")
    return msgspec.json.decode(done.stdout, type=StepTimes)


def run_step_bench(recording: Path, repeats: int, out: Path) -> StepReport:
    """Replay ``recording`` with the compiled core (if built) and pure Python, each in a
    child process; write ``out``/step.json."""
    inputs = load_inputs(recording)  # here: a clear error before any child starts
    frames = sum(isinstance(m, SensorFrame) for m in inputs.messages)
    rows = []
    for pure in (False, True):
        print(
            f"bench: step, replaying {recording} ({inputs.scenario.robots} robots, {frames} "
            f"sensor frames) {'in pure Python' if pure else 'compiled'}, {repeats} passes",
            file=sys.stderr,
            flush=True,
        )
        row = _child_replay(recording, repeats, pure)
        if not pure and row.build == "pure":
            print("bench: step: no compiled core is built (`make accel`)", file=sys.stderr)
            continue
        rows.append(row)
    by = {r.build: r for r in rows}
    ratio = None
    if "compiled" in by and by["pure"].mean_ms > 0:
        ratio = round(by["compiled"].mean_ms / by["pure"].mean_ms, 4)
    report = StepReport(str(recording), inputs.scenario.robots, frames, repeats, rows, ratio)
    out.mkdir(parents=True, exist_ok=True)
    (out / "step.json").write_bytes(msgspec.json.format(msgspec.json.encode(report)) + b"\n")
    return report


COLUMNS = (
    Column("build", width=8, left=True),
    Column("steps", width=6),
    Column("mean_ms", ".3f"),
    Column("p50_ms", ".3f"),
    Column("p99_ms", ".3f"),
    Column("commands_differing"),
    Column("broadcasts_differing"),
)


def format_table(report: StepReport) -> str:
    """The rows as a table, the ratio under it."""
    table = format_rows(
        COLUMNS,
        [
            (
                r.build,
                r.steps,
                r.mean_ms,
                r.p50_ms,
                r.p99_ms,
                f"{r.commands_differing} of {r.commands}",
                f"{r.broadcasts_differing} of {r.broadcasts}",
            )
            for r in report.rows
        ],
    )
    if report.compiled_over_pure is not None:
        table += f"\ncompiled / pure, mean step: {report.compiled_over_pure:.2f}"
    return table


def main(argv: Sequence[str] | None = None) -> None:
    """The child: replay a recording with this process's build; print the row as JSON."""
    parser = argparse.ArgumentParser(prog="python -m swarm.step_bench")
    parser.add_argument("recording", type=Path)
    parser.add_argument("repeats", type=int)
    args = parser.parse_args(argv)
    single_thread_blas()
    row = replay_steps(load_inputs(args.recording), args.repeats)
    sys.stdout.buffer.write(msgspec.json.encode(row))


if __name__ == "__main__":
    main()

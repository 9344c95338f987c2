"""``swarm replay``: a run's summary recomputed from its run.mcap alone.

The recorded messages are fed, in the order the live tap consumed them, into a fresh
:class:`swarm.tap.Tap` through :meth:`~swarm.tap.Tap.observe`, the method the live tap
counts with; the summary is then built by :func:`swarm.report.build_summary` as after a
live run. Per-robot results therefore match the live summary exactly; what only the live
process knew (wall time, exit codes, inbox overflow) comes from the recording's
``swarm.run`` metadata.
"""

from __future__ import annotations

from pathlib import Path

import msgspec

from protocol.keys import Keys
from swarm.recording import Recording, read_recording
from swarm.report import build_summary
from swarm.summary import Summary
from swarm.tap import INVALID, Tap

__all__ = ["replay", "replay_tap"]


def replay_tap(recording: Recording) -> Tap:
    """A tap that has observed every message of ``recording``."""
    sc = recording.scenario
    tap = Tap(Keys(str(recording.run.get("swarm_id", "replay"))), sc.robots, sc.frames)
    for m in recording.messages():
        tap.observe(m.key, m.wire_bytes, INVALID if m.message is None else m.message)
    return tap


def replay(path: Path) -> tuple[Summary, Tap, Recording]:
    """The summary of the run recorded in ``path``, the replayed tap, and the recording."""
    rec = read_recording(path)
    tap = replay_tap(rec)
    run = rec.run
    summary = build_summary(
        rec.scenario,
        tap,
        transport=str(run.get("transport", "unknown")),
        wall_s=float(run.get("wall_s", 0.0)),
        swarm_cpu_s=run.get("swarm_cpu_s"),
    )
    totals = msgspec.structs.replace(
        summary.totals, tap_overflowed=int(run.get("tap_overflowed", 0))
    )
    summary = msgspec.structs.replace(
        summary,
        swarm_id=tap.keys.swarm_id,
        process_exit_codes=run.get("process_exit_codes", {}),
        totals=totals,
        replayed_from=str(path),
    )
    return summary, tap, rec

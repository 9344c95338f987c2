"""summary.json, schema ``swarm.summary/1``: what a run measured, as typed results.

:func:`swarm.report.build_summary` makes a :class:`Summary`; every reader (the benches,
the experiments, the tests) reads its attributes. Encoded by msgspec, field order = key
order of summary.json. ``swarm schema summary`` prints the JSON schema, descriptions
included. Schema evolution: append fields with defaults; never rename or remove one.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated, Any, Literal

import msgspec
from msgspec import Meta

__all__ = [
    "SCHEMA",
    "CpuPerFrame",
    "DeadlineMisses",
    "FollowerRmse",
    "FormationRmse",
    "LossDropped",
    "MessageRatio",
    "RobotResult",
    "Rtf",
    "Summary",
    "Totals",
    "decode_summary",
    "encode_summary",
    "read_summary",
    "summary_schema",
]

SCHEMA = "swarm.summary/1"


class RobotResult(msgspec.Struct, frozen=True):
    """One robot's row of the summary: its errors, its traffic, its own counters.

    ``None`` where the source never reported (no agent status, no sim report).
    """

    id: Annotated[int, Meta(ge=0, description="robot id; 0 is the leader")]
    role: Annotated[Literal["leader", "follower"], Meta(description="leader is robot 0")]
    rmse_m: (
        Annotated[
            float,
            Meta(
                ge=0,
                description="[m] RMSE of the true position against the expected one (the "
                "leader's reference plus the robot's offset) over the frames after warmup_s",
            ),
        ]
        | None
    )
    max_error_m: (
        Annotated[float, Meta(ge=0, description="[m] largest such error after warmup_s")] | None
    )
    state_messages: Annotated[
        int, Meta(ge=0, description="state broadcasts the tap counted on the bus")
    ]
    state_bytes: Annotated[int, Meta(ge=0, description="[B] their payload bytes")]
    triggers: (
        Annotated[
            int,
            Meta(
                ge=0, description="state broadcasts the agent says it fired (heartbeats included)"
            ),
        ]
        | None
    )
    heartbeats: Annotated[int, Meta(ge=0, description="of the triggers, heartbeats")] | None
    mode_switches: (
        Annotated[int, Meta(ge=0, description="formation-algorithm switches of the supervisor")]
        | None
    )
    dropped_messages: (
        Annotated[
            int, Meta(ge=0, description="payloads the robot's process rejected (bad, NaN, range)")
        ]
        | None
    )
    deadline_misses: (
        Annotated[int, Meta(ge=0, description="frames whose command reached the sim too late")]
        | None
    )
    lost_at_s: (
        Annotated[float, Meta(ge=0, description="[s] sim time the robot was lost; null if never")]
        | None
    )
    final_status: Annotated[bool, Meta(description="the agent's final status arrived")]
    sources: Annotated[
        list[str],
        Meta(description='sensing sources used: "anchors", "robots", "odometry", "lidar"'),
    ]
    rejected_ranges: (
        Annotated[
            int, Meta(ge=0, description="UWB ranges the estimator's innovation gate rejected")
        ]
        | None
    )
    switch_log: Annotated[
        list[str], Meta(description='latest supervisor switches, "t from->to: reason"')
    ]
    formation_rmse_m: (
        Annotated[
            float,
            Meta(
                ge=0,
                description="[m] RMSE of the position relative to the leader's, against the "
                "offset (null for the leader)",
            ),
        ]
        | None
    )
    formation_max_m: (
        Annotated[float, Meta(ge=0, description="[m] largest such error (null for the leader)")]
        | None
    )
    loss_dropped: (
        Annotated[
            int,
            Meta(ge=0, description="state broadcasts lost on purpose before the bus (--loss)"),
        ]
        | None
    ) = None
    rejoined_at_s: (
        Annotated[
            float,
            Meta(ge=0, description="[s] sim time the robot came back after its last loss"),
        ]
        | None
    ) = None
    rmse_after_rejoin_m: (
        Annotated[
            float,
            Meta(ge=0, description="[m] tracking RMSE from rejoined_at_s to the end (apart)"),
        ]
        | None
    ) = None
    braked_frames: (
        Annotated[
            int,
            Meta(
                ge=0,
                description="realtime: frames the sim braked the robot to rest for want of a "
                "fresh command (clock.command_hold_s)",
            ),
        ]
        | None
    ) = None
    step_p50_ms: (
        Annotated[
            float,
            Meta(
                ge=0,
                description="[ms, wall] median time of the robot's Brain.step per frame, by "
                "its agent's clock (depends on the machine and its load; null without a final "
                "status)",
            ),
        ]
        | None
    ) = None
    step_p99_ms: (
        Annotated[float, Meta(ge=0, description="[ms, wall] 99th percentile of the same")] | None
    ) = None
    step_max_ms: (
        Annotated[float, Meta(ge=0, description="[ms, wall] the longest step of the run")] | None
    ) = None
    step_cpu_ms: (
        Annotated[
            float,
            Meta(
                ge=0,
                description="[ms, CPU] mean CPU time of the robot's Brain.step per frame (its "
                "thread's; unlike step_p50_ms, no wait for a core)",
            ),
        ]
        | None
    ) = None
    turnaround_p50_ms: (
        Annotated[
            float,
            Meta(
                ge=0,
                description="[ms, wall] median time from a sensor frame's arrival in the "
                "agent's process to its command's publication, by its agent's clock: the step "
                "and the process's own handling, not the network",
            ),
        ]
        | None
    ) = None
    turnaround_p99_ms: (
        Annotated[float, Meta(ge=0, description="[ms, wall] 99th percentile of the same")] | None
    ) = None
    turnaround_max_ms: (
        Annotated[float, Meta(ge=0, description="[ms, wall] the longest turnaround of the run")]
        | None
    ) = None
    compiled_core: (
        Annotated[
            bool,
            Meta(
                description="the robot's Brain ran as the compiled core `make` builds "
                "(agents/accel.py), not as Python; the results are the same, the timing not"
            ),
        ]
        | None
    ) = None


#: Totals' fields that the benchmarks' rows copy from a run's summary, defined once so that
#: every file that carries one describes it alike
StateMessages = Annotated[
    int, Meta(ge=0, description="state broadcasts of all robots, counted by the tap")
]
PeriodicMessages = Annotated[
    int,
    Meta(
        ge=0,
        description="what broadcasting every frame would have sent: one per live robot per frame",
    ),
]
MessageRatio = Annotated[float, Meta(ge=0, description="state_messages / periodic_messages")] | None
FollowerRmse = Annotated[float, Meta(ge=0, description="[m] mean of the followers' rmse_m")] | None
FormationRmse = (
    Annotated[float, Meta(ge=0, description="[m] mean of the followers' formation_rmse_m")] | None
)
DeadlineMisses = (
    Annotated[int, Meta(ge=0, description="frames whose command came too late, all robots")] | None
)
Rtf = Annotated[float, Meta(ge=0, description="real-time factor: duration_s / sim_wall_s")] | None
LossDropped = Annotated[
    int, Meta(ge=0, description="state broadcasts lost on purpose before the bus (--loss)")
]
CpuPerFrame = (
    Annotated[
        float,
        Meta(
            ge=0,
            description="[ms, CPU] (agents_cpu_s + sim_cpu_s + swarm_cpu_s) / frames: what "
            "a frame costs the machine, all processes (null if a part is missing)",
        ),
    ]
    | None
)


class Totals(msgspec.Struct, frozen=True):
    """The whole swarm's traffic, errors and timing; ``None`` where there was no sim report."""

    state_messages: StateMessages
    state_bytes: Annotated[int, Meta(ge=0, description="[B] their payload bytes")]
    periodic_messages: PeriodicMessages
    message_ratio: MessageRatio
    follower_rmse_m: FollowerRmse
    sensor_messages: Annotated[int, Meta(ge=0, description="sensor frames the tap counted")]
    sensor_bytes: Annotated[int, Meta(ge=0, description="[B] their payload bytes")]
    command_messages: Annotated[int, Meta(ge=0, description="commands the tap counted")]
    frames_recorded: Annotated[int, Meta(ge=0, description="frames whose ground truth the tap saw")]
    frames: Annotated[int, Meta(ge=0, description="frames of the run")]
    invalid_messages_at_tap: Annotated[
        int, Meta(ge=0, description="payloads the tap could not decode")
    ]
    tap_overflowed: Annotated[
        int, Meta(ge=0, description="samples the tap's inboxes dropped when full")
    ]
    sim_dropped_messages: Annotated[int, Meta(ge=0, description="commands the sim rejected")] | None
    deadline_misses: DeadlineMisses
    sim_wall_s: (
        Annotated[
            float, Meta(ge=0, description="[s] wall-clock duration of the sim's stepping loop")
        ]
        | None
    )
    sim_behind_max_s: (
        Annotated[
            float,
            Meta(ge=0, description="[s] realtime: furthest the sim fell behind the wall clock"),
        ]
        | None
    )
    command_delay_max_s: (
        Annotated[float, Meta(ge=0, description="[s] realtime: largest command delay measured")]
        | None
    )
    wall_s: Annotated[float, Meta(ge=0, description="[s] wall-clock duration of the whole run")]
    follower_formation_rmse_m: FormationRmse
    rtf: Rtf
    loss_dropped: LossDropped = 0
    agents_cpu_s: (
        Annotated[
            float,
            Meta(
                ge=0,
                description="[s, CPU] the agent processes' CPU time from their first sensor "
                "frame to their final status, all threads, summed over the processes that sent "
                "one (null on the memory transport)",
            ),
        ]
        | None
    ) = None
    sim_cpu_s: (
        Annotated[
            float,
            Meta(
                ge=0,
                description="[s, CPU] the sim process's over its stepping loop (null on the "
                "memory transport)",
            ),
        ]
        | None
    ) = None
    swarm_cpu_s: (
        Annotated[
            float,
            Meta(
                ge=0,
                description="[s, CPU] the swarm process's (the embedded router and the tap; "
                "the tap alone with --connect; on the memory transport the whole run) from the "
                "sim's start to its report",
            ),
        ]
        | None
    ) = None
    cpu_ms_per_frame: CpuPerFrame = None
    step_cpu_ms: (
        Annotated[float, Meta(ge=0, description="[ms, CPU] mean of the robots' step_cpu_ms")] | None
    ) = None


class Summary(msgspec.Struct, frozen=True, omit_defaults=True, tag_field="schema", tag=SCHEMA):
    """The summary of one run (summary.json). The tag is the ``schema`` key, first.

    The trailing fields with defaults are set by who ran it (the launcher, ``swarm
    replay``) and left out of the JSON when not set.
    """

    scenario: Annotated[str, Meta(description="scenario name")]
    trigger: Annotated[
        Literal["event", "periodic"], Meta(description="event-triggered or the periodic baseline")
    ]
    trigger_rule: Annotated[str, Meta(description="the scenario's trigger.rule")]
    seed: Annotated[int, Meta(description="random seed of the run")]
    robots_count: Annotated[int, Meta(ge=0, description="number of robots")]
    duration_s: Annotated[float, Meta(ge=0, description="[s] simulated run length")]
    period_s: Annotated[float, Meta(gt=0, description="[s] frame period h")]
    transport: Annotated[str, Meta(description="zenoh or memory (replay: as recorded)")]
    clock: Annotated[Literal["lockstep", "realtime"], Meta(description="the sim's clock mode")]
    uwb_sigma_m: Annotated[float, Meta(ge=0, description="[m] UWB range noise σ")]
    error_reference: Annotated[str, Meta(description="what rmse_m is measured against")]
    robots: Annotated[list[RobotResult], Meta(description="one row per robot, by id")]
    totals: Annotated[Totals, Meta(description="the whole swarm")]
    messages_by_key: Annotated[
        dict[str, Annotated[int, Meta(ge=0)]],
        Meta(description="every sample the tap counted, per zenoh key"),
    ]
    swarm_id: Annotated[str, Meta(description="key-space id of the run")] | None = None
    process_exit_codes: (
        Annotated[
            dict[str, int | None],
            Meta(description="exit code per child process (null: still running when read)"),
        ]
        | None
    ) = None
    process_peak_rss_mb: (
        Annotated[dict[str, float], Meta(description="[MB] peak resident memory per child process")]
        | None
    ) = None
    replayed_from: (
        Annotated[str, Meta(description="the recording a `swarm replay` summary was computed from")]
        | None
    ) = None


def encode_summary(summary: Summary) -> bytes:
    """summary.json's bytes: indented JSON, one key per line, a final newline."""
    return msgspec.json.format(msgspec.json.encode(summary), indent=2) + b"\n"


def decode_summary(data: bytes | str) -> Summary:
    """A summary from summary.json's text (``msgspec.ValidationError`` if it is not one)."""
    return msgspec.json.decode(data, type=Summary)


def read_summary(path: str | os.PathLike[str]) -> Summary:
    """The summary in ``path`` (a summary.json)."""
    return decode_summary(Path(path).read_bytes())


def summary_schema() -> dict[str, Any]:
    """The JSON schema of summary.json, with every field's bounds and description."""
    return msgspec.json.schema(Summary)

"""Wire messages: every payload that crosses the bus.

Messages are frozen, tagged ``msgspec.Struct`` s encoded as msgpack arrays (``array_like``),
so a state broadcast is a few dozen bytes. Every numeric field carries bounds
(``msgspec.Meta``): a NaN, an infinity or an absurd value fails to decode, and the
receiver drops and counts it (see :mod:`protocol.codec`) instead of letting it reach a
controller.

Schema evolution: append fields with defaults, never rename or reorder (array-like
encoding is positional). The key a message travels on is in :mod:`protocol.keys`.

Frames: positions and velocities are in the world frame ``[m]``, ``[m/s]``; headings are
radians counter-clockwise from the world x axis.
"""

from __future__ import annotations

from typing import Annotated, Literal

import msgspec

__all__ = [
    "AgentMessage",
    "AgentStatus",
    "AnchorRange",
    "Command",
    "LidarScan",
    "Message",
    "RobotRange",
    "SensorFrame",
    "SimEvent",
    "SimReport",
    "StateBroadcast",
    "Truth",
]

#: Coordinates, velocities, accelerations: any real arena is far inside ±1e6.
Real = Annotated[float, msgspec.Meta(ge=-1e6, le=1e6)]
Time = Annotated[float, msgspec.Meta(ge=0.0, le=1e9)]
Range_m = Annotated[float, msgspec.Meta(ge=0.0, le=1e5)]
Sigma = Annotated[float, msgspec.Meta(ge=0.0, le=1e6)]
Count = Annotated[int, msgspec.Meta(ge=0)]
Duration_ms = Annotated[float, msgspec.Meta(ge=0.0, le=1e9)]
RobotId = Annotated[int, msgspec.Meta(ge=0, lt=1_000_000)]
Module = Annotated[int, msgspec.Meta(ge=0, lt=16)]
Vec2 = tuple[Real, Real]


class _Wire(msgspec.Struct, frozen=True, array_like=True, forbid_unknown_fields=False):
    """Base of all wire messages (positional msgpack arrays, tag first)."""


class RobotRange(_Wire, frozen=True, tag="rr"):
    """One two-way UWB range between a module of this robot and a module of another."""

    module: Module  #: own module index: 0 = A (left, +l0/2), 1 = B (right, -l0/2)
    peer: RobotId  #: robot carrying the other module
    peer_module: Module
    range_m: Range_m  #: measured distance [m]
    #: the chip flags this range as likely NLOS (first-path power well below receive power)
    nlos: bool = False


class AnchorRange(_Wire, frozen=True, tag="ar"):
    """One two-way UWB range between a module of this robot and a fixed anchor."""

    module: Module
    anchor: Annotated[int, msgspec.Meta(ge=0, lt=1024)]  #: index into scenario anchors
    range_m: Range_m


class LidarScan(_Wire, frozen=True, tag="lidar"):
    """A planar scan in the body frame: ray k at ``angle_min + k * angle_step``."""

    angle_min: Real  #: [rad, body]
    angle_step: Real  #: [rad]
    max_range: Range_m  #: [m]; a ray that hits nothing reads max_range
    ranges: list[Range_m]  #: [m]


class SensorFrame(_Wire, frozen=True, tag="sensors"):
    """What robot ``robot`` sensed at frame ``frame`` (sim → agent, every h).

    On-board sensing, not inter-robot communication: counted apart from state traffic.
    """

    robot: RobotId
    frame: Count
    t: Time  #: sim time t_k [s]
    robot_ranges: list[RobotRange]
    anchor_ranges: list[AnchorRange]
    odom_v: Vec2  #: measured velocity [m/s, world] (wheel odometry rotated by the IMU heading)
    heading: Real  #: measured heading [rad, world]
    lidar: LidarScan | None = None
    #: lockstep only: (robot, seq) pairs, each robot's last state broadcast as of its command
    #: for the previous frame; the agent steps once it holds them (published before this
    #: frame, they may still arrive after it), so a run is the same on every transport
    state_seqs: list[tuple[RobotId, Count]] = []


class Command(_Wire, frozen=True, tag="cmd"):
    """Control input u_i for one frame (agent → sim)."""

    robot: RobotId
    frame: Count  #: the sensor frame this command answers
    u: Vec2  #: commanded acceleration [m/s², world], eq. (8)
    state_seq: Count = 0  #: sequence number of the agent's last state broadcast


class StateBroadcast(_Wire, frozen=True, tag="state"):
    """A robot's state for its neighbours, sent only when its trigger fires (eq. (14)).

    In error coordinates, eq. (15): ``x_bar = x_i - x_ref_i(t)``, ``v_bar = v_i - v_ref_i(t)``,
    where ``x_ref_i = x_0(t) + x_di`` is the scenario's reference path (the paper's x_0 is
    robot 0's state) plus robot i's formation offset, and ``v_ref_i = v_0(t) + ẋ_di``
    (ẋ_di = 0 unless ``formation.rotate_with_path``). Every robot knows ``x_ref`` from the
    scenario, so a held ``x_bar`` stays accurate while the robot tracks (docs/design.md,
    "What to broadcast").
    """

    robot: RobotId
    seq: Count  #: 1, 2, ... per robot; a gap means a lost broadcast
    frame: Count
    t: Time  #: sim time of the estimate [s]
    x_bar: Vec2  #: [m, world]
    v_bar: Vec2  #: [m/s, world]
    sigma_x: Sigma  #: 1-σ of the position estimate [m]
    mode: str  #: formation algorithm in use (supervisor mode)
    #: what fired: "first", "threshold", "heartbeat", "periodic", "mode", "rejoin"
    reason: str
    heading: Real = 0.0  #: heading of the sender's module baseline [rad, world] (its UWB geometry)
    #: the manoeuvre acceleration ū = u - a_ref [m/s², world] while the leader avoids an
    #: obstacle (its own, and that of followers going with it; trigger.hold = "manoeuvre"):
    #: receivers hold this state to second order, and followers feed the leader's forward;
    #: None: none; the state is held zero-order (the paper's), or decaying back to its slot
    #: if a follower's with trigger.hold = "decay" (the default)
    u_bar: Vec2 | None = None


class Truth(_Wire, frozen=True, tag="truth"):
    """Ground truth at frame ``frame`` (sim → tap only; agents never subscribe)."""

    frame: Count
    t: Time
    positions: list[Vec2]  #: (N, 2) [m, world]
    velocities: list[Vec2]  #: (N, 2) [m/s, world]
    headings: list[Real]  #: (N,) [rad]


class SimEvent(_Wire, frozen=True, tag="sim"):
    """Lifecycle of the run, on ``sim/clock``: start, robot lost (and back), end."""

    kind: Literal["start", "lost", "end", "rejoined"]
    frame: Count
    t: Time
    robot: RobotId | None = None  #: for "lost"
    frames: Count = 0  #: total frames of the run (known at "start")
    #: at "start": the sim's scenario name and digest (protocol.handshake.scenario_digest);
    #: a process whose own scenario has another digest refuses to run with this sim
    scenario: Annotated[str, msgspec.Meta(max_length=128)] = ""
    digest: Annotated[str, msgspec.Meta(max_length=64)] = ""


class SimReport(_Wire, frozen=True, tag="simreport"):
    """The sim's own accounting, published once at the end of the run."""

    frames: Count
    deadline_misses: list[Count]  #: per robot: frames whose command came too late
    lost_at: list[Time | None]  #: per robot: sim time lost, or None
    dropped_messages: Count  #: commands the sim rejected (malformed, out of range)
    wall_s: Sigma  #: wall-clock duration of the stepping loop [s]
    delay_max_s: Sigma = 0.0  #: realtime clock: largest command delay τ measured [s]
    behind_max_s: Sigma = 0.0  #: realtime clock: furthest the sim fell behind the wall clock [s]
    #: per robot: sim time it came back after its last loss (its token reappeared), or None
    rejoined_at: list[Time | None] = []
    #: realtime clock, per robot: frames it braked to rest for want of a fresh command
    braked_frames: list[Count] = []
    #: CPU time of the sim's process over the stepping loop (the span of ``wall_s``), its
    #: zenoh threads included [s]; None where the sim shares its process (``--transport
    #: memory``)
    cpu_s: Sigma | None = None


class AgentStatus(_Wire, frozen=True, tag="status"):
    """An agent's own counters (agent → tap), periodically and once with ``final``."""

    robot: RobotId
    frame: Count
    t: Time
    triggers: Count  #: state broadcasts the trigger fired (heartbeats included)
    heartbeats: Count  #: of which heartbeats
    mode: str
    mode_switches: Count
    dropped_messages: Count  #: payloads this process rejected
    final: bool = False
    sources: list[str] = []  #: sensing sources used: "anchors", "robots", "odometry", "lidar"
    rejected_ranges: Count = 0  #: UWB ranges the estimator's innovation gate rejected
    switch_log: list[str] = []  #: latest supervisor switches, "t from->to: reason" (bounded)
    #: state broadcasts lost on purpose before the bus (``--loss``, fault injection)
    loss_dropped: Count = 0
    #: wall time of the robot's Brain.step per frame [ms]: median, 99th percentile and
    #: maximum over the run (final status only; ``agents.steptimes``)
    step_p50_ms: Duration_ms | None = None
    step_p99_ms: Duration_ms | None = None
    step_max_ms: Duration_ms | None = None
    #: CPU time (thread) of the robot's Brain.step per frame, the run's mean [ms] (final)
    step_cpu_ms: Duration_ms | None = None
    #: CPU time of the agent process from its first sensor frame to its final status, all
    #: its threads [s]: on the final status of the lowest-numbered robot it hosts only (so
    #: a sum over robots counts each process once), None where the process is shared
    #: (``--transport memory``)
    process_cpu_s: Sigma | None = None
    #: wall time from each sensor frame's arrival in the agent's process (zenoh's
    #: callback) to its command's publication [ms]: median, 99th percentile and maximum
    #: (final status only): the step plus the hop into asyncio, decoding, any wait for
    #: the broadcasts a lockstep frame names, and encoding
    turnaround_p50_ms: Duration_ms | None = None
    turnaround_p99_ms: Duration_ms | None = None
    turnaround_max_ms: Duration_ms | None = None
    #: whether the robot's Brain ran as the compiled core (``agents.accel``) or as Python
    #: (final status only)
    compiled_core: bool | None = None


#: What an agent's single subscription carries (sensors for it, neighbours' states, clock).
AgentMessage = SensorFrame | StateBroadcast | SimEvent | SimReport
#: Every message type.
Message = SensorFrame | Command | StateBroadcast | Truth | SimEvent | SimReport | AgentStatus

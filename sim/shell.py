"""The simulator's asyncio shell: the bus, the world, and a clock (:mod:`sim.clock`).

Lockstep (default): publish frame k to every robot, wait for every live robot's command
for frame k (or the wall-clock deadline, after which the last command is held and a miss
counted), then integrate [t_k, t_k + h]. Deterministic for a seed, faster than real time.

Realtime: frames leave on the wall clock every h and each integrates exactly h of sim
time; a command applies from the moment it arrives (the world is integrated piecewise),
and its delay τ is measured, not assumed. A command later than min(``clock.deadline_s``,
h) after its frame, or none within the frame, counts as a miss; one that comes in a later
frame still applies when it arrives (if it is the robot's newest). A sim slower than the
wall clock still integrates h per frame and reports how far behind it fell.

Misses per robot, lost robots, rejected commands and τ go into the :class:`SimReport`
published at the end. Obstacles and lidar scans come from the world (:mod:`sim.world`);
lidar carriers get their scan in their :class:`SensorFrame`.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterator

import numpy as np

from protocol.bus import Bus, LivelinessEvent, Sample, Subscription
from protocol.codec import TypedSubscription, encode
from protocol.handshake import deliver, scenario_digest
from protocol.keys import Keys, robot_of
from protocol.messages import (
    AnchorRange,
    Command,
    LidarScan,
    RobotRange,
    SensorFrame,
    SimEvent,
    SimReport,
    Truth,
)
from protocol.scenario import Scenario
from sim.clock import TimeSource, WallTime, make_clock
from sim.world import SensorBatch, World

__all__ = ["SimError", "run_sim", "sensor_frames", "wait_for_agents"]

log = logging.getLogger("sim")


class SimError(RuntimeError):
    """The run cannot go on (e.g. agents never came up)."""


#: up to this many robots every sensor frame lists every robot's last state seq; beyond
#: it only the ranged robots' and the leader's (the others' held states matter little, and
#: N² pairs per frame would not)
ALL_SEQS_MAX = 64
#: [s, wall] a robot's loss is logged once the sim has outlived it this long (not on Ctrl-C)
LOST_LOG_DELAY_S = 0.5


def sensor_frames(
    batch: SensorBatch,
    frame: int,
    robots: list[int],
    state_seqs: dict[int, int] | None = None,
) -> dict[int, SensorFrame]:
    """Per-robot wire messages for one frame of sensing.

    Parameters
    ----------
    batch : SensorBatch
        What :meth:`sim.world.World.sense` measured.
    frame : int
    robots : list of int
        The robots to build messages for (the live ones).
    state_seqs : dict robot -> seq, optional
        Lockstep: the live robots' last state broadcast seqs, from their commands for the
        previous frame (:attr:`sim.clock.Lockstep.state_seq`); each frame lists those of
        the other robots (:attr:`protocol.messages.SensorFrame.state_seqs`).

    Returns
    -------
    dict robot -> SensorFrame
        With its UWB ranges (to robots and anchors), odometry, heading, and for lidar
        carriers their scan (body frame).
    """
    return dict(each_sensor_frame(batch, frame, robots, state_seqs))


def each_sensor_frame(
    batch: SensorBatch,
    frame: int,
    robots: list[int],
    state_seqs: dict[int, int] | None = None,
) -> Iterator[tuple[int, SensorFrame]]:
    """:func:`sensor_frames` one robot at a time, in the order of ``robots``.

    The sim publishes each frame as it is built, so that the robots' steps start while
    it builds the others' (on another core) rather than after the last.
    """
    scans = {int(c): k for k, c in enumerate(batch.lidar_robots.tolist())}
    odom = batch.odom_v.tolist()
    heading = batch.heading.tolist()
    seqs_of = state_seqs or {}
    # Up to ALL_SEQS_MAX robots every robot's seq, sorted once per frame, not per robot.
    every_seq = sorted(seqs_of.items()) if len(robots) <= ALL_SEQS_MAX else None
    # Every robot's ranges as lists once a frame; each robot's frame slices them.
    rv, av = batch.robot_views, batch.anchor_views
    mod, peer, peer_mod, rr, flags = (a.tolist() for a in rv[:5])
    amod, anc, ar = (a.tolist() for a in av[:3])
    for i in robots:
        lo, hi = rv.bounds[i], rv.bounds[i + 1]
        ranges = [
            RobotRange(m, j, pm, r, f)
            for m, j, pm, r, f in zip(
                mod[lo:hi], peer[lo:hi], peer_mod[lo:hi], rr[lo:hi], flags[lo:hi], strict=True
            )
        ]
        alo, ahi = av.bounds[i], av.bounds[i + 1]
        anchors = [
            AnchorRange(m, a, r)
            for m, a, r in zip(amod[alo:ahi], anc[alo:ahi], ar[alo:ahi], strict=True)
        ]
        lidar = None
        if i in scans:
            lidar = LidarScan(
                angle_min=batch.lidar_angle_min,
                angle_step=batch.lidar_angle_step,
                max_range=batch.lidar_max_range,
                ranges=batch.lidar[scans[i]].tolist(),
            )
        if every_seq is not None:
            seqs = [(j, q) for j, q in every_seq if j != i]
        else:  # the leader's and the ranged robots', by robot id
            seqs = [(j, seqs_of[j]) for j in sorted({0, *peer[lo:hi]} - {i}) if j in seqs_of]
        yield (
            i,
            SensorFrame(
                robot=i,
                frame=frame,
                t=batch.t,
                robot_ranges=ranges,
                anchor_ranges=anchors,
                odom_v=(odom[i][0], odom[i][1]),
                heading=heading[i],
                lidar=lidar,
                state_seqs=seqs,
            ),
        )


class _Commands(TypedSubscription[Command]):
    """The robots' commands: one whose robot is not its key's, or not in 0..n-1, is
    dropped and counted (``drops["foreign"]``) like an undecodable one, before any clock
    sees it (a command on robot 2's key must not steer robot 1)."""

    def __init__(self, raw: Subscription[Sample], n: int) -> None:
        super().__init__(raw, Command)
        self._n = n

    def decode(self, sample: Sample) -> Command | None:
        cmd = super().decode(sample)
        if cmd is not None and (cmd.robot >= self._n or robot_of(sample.key) != cmd.robot):
            self.drops["foreign"] += 1
            return None
        return cmd


async def wait_for_agents(
    watch: Subscription[LivelinessEvent], n: int, timeout: float, time: TimeSource
) -> set[int]:
    """Robots whose liveliness token is up, once all ``n`` are (or SimError at ``timeout``).

    ``watch`` stays open afterwards: the run keeps reading it, so a robot lost right after
    it came up is still noticed.
    """
    alive: set[int] = set()
    deadline = time.now() + timeout
    while len(alive) < n:
        remaining = deadline - time.now()
        if remaining <= 0:
            missing = sorted(set(range(n)) - alive)
            raise SimError(
                f"only {len(alive)} of {n} agents came up within {timeout:.0f} s "
                f"(missing robots {missing})"
            )
        for ev in await time.next_batch(watch, remaining):
            i = robot_of(ev.key)
            if i is not None and 0 <= i < n:
                (alive.add if ev.alive else alive.discard)(i)
    return alive


async def run_sim(
    bus: Bus,
    scenario: Scenario,
    keys: Keys,
    *,
    on_frame: Callable[[int], None] | None = None,
    time: TimeSource | None = None,
    world: World | None = None,
    cpu: Callable[[], float] | None = None,
) -> SimReport:
    """Run the whole experiment on ``bus`` and return the sim's own accounting.

    Parameters
    ----------
    bus : Bus
    scenario : Scenario
    keys : Keys
    on_frame : callable, optional
        Called with k after frame k (progress).
    time : TimeSource, optional
        The wall clock by default; tests pass :class:`sim.clock.FakeTime`.
    world : World, optional
        The scenario's world seeded with ``scenario.seed`` by default.
    cpu : callable, optional
        The process's CPU clock [s] (``time.process_time``), where the sim has the process
        to itself (``python -m sim``): the report then carries its CPU time over the
        stepping loop (``SimReport.cpu_s``).
    """
    n, h, frames = scenario.robots, scenario.period_s, scenario.frames
    time = time or WallTime()
    world = world or World(scenario, np.random.default_rng(scenario.seed))
    cmds = _Commands(bus.subscribe(keys.cmd()), n)
    token = bus.declare_token(keys.sim_alive)
    # One liveliness watch for the whole run, from before the agents come up to the end.
    watch = bus.watch_liveliness(keys.alive())
    try:
        live = await wait_for_agents(watch, n, scenario.clock.start_timeout_s, time)
        lost_at: list[float | None] = [None] * n
        rejoined_at: list[float | None] = [None] * n
        misses = [0] * n
        u = np.zeros((n, 2))

        unsaid: list[tuple[float, str]] = []  # (when noticed, warning) not yet logged

        def say_lost(now: float | None) -> None:
            # Ctrl-C stops the agents a moment before the sim: a loss is logged only once
            # the sim has outlived it by LOST_LOG_DELAY_S, so an interrupt prints no losses.
            while unsaid and (now is None or now - unsaid[0][0] >= LOST_LOG_DELAY_S):
                log.warning(unsaid.pop(0)[1])

        def poll_lost(k: int) -> None:
            say_lost(time.now())
            for ev in watch.poll():
                i = robot_of(ev.key)
                if i is None or not 0 <= i < n:
                    continue
                if not ev.alive and i in live:
                    live.discard(i)
                    lost_at[i] = k * h
                    world.deactivate(i)
                    u[i] = 0.0
                    bus.publish(keys.clock, encode(SimEvent("lost", k, k * h, robot=i)))
                    unsaid.append((time.now(), f"robot {i} lost at t={k * h:.1f} s"))
                elif ev.alive and i not in live:
                    # Its token is back: a restarted agent, or every session reconnecting
                    # after a router restart. It gets frames (and is waited for) again.
                    live.add(i)
                    rejoined_at[i] = k * h
                    world.active[i] = True
                    bus.publish(keys.clock, encode(SimEvent("rejoined", k, k * h, robot=i)))
                    log.warning("robot %d back at t=%.1f s", i, k * h)

        clock = make_clock(
            scenario.clock.mode,
            cmds,
            n=n,
            frames=frames,
            h=h,
            deadline_s=scenario.clock.deadline_s,
            poll_lost=poll_lost,
            live=live,
            time=time,
            hold_s=scenario.clock.command_hold_s,
        )
        started, cpu_started = time.now(), cpu() if cpu is not None else 0.0
        start = SimEvent(
            "start", 0, 0.0, frames=frames, scenario=scenario.name, digest=scenario_digest(scenario)
        )
        bus.publish(keys.clock, encode(start))
        for k in range(frames):
            poll_lost(k)
            seqs = {i: q for i, q in clock.state_seq.items() if i in live}
            sent = _publish_frame(bus, keys, world, k, k * h, sorted(live), time, seqs)
            waiting = set(live)
            if not waiting:
                await time.pause()  # lockstep waits for nobody: let signals be handled
            late = await clock.advance(k, world, u, waiting, sent)
            # Missed: no command for this frame by its deadline (the last one was held), or
            # (realtime) one that came after the deadline and applied late.
            for i in waiting | late:
                misses[i] += 1
            if on_frame is not None:
                on_frame(k)
        bus.publish(keys.clock, encode(SimEvent("end", frames, frames * h)))
        say_lost(None)
        if clock.behind_max > h:
            log.warning(
                "realtime: the sim fell up to %.3f s behind the wall clock", clock.behind_max
            )
        report = SimReport(
            frames=frames,
            deadline_misses=misses,
            lost_at=lost_at,
            dropped_messages=cmds.dropped,
            wall_s=time.now() - started,
            delay_max_s=clock.tau_max,
            behind_max_s=clock.behind_max,
            rejoined_at=rejoined_at,
            braked_frames=clock.braked_frames,
            cpu_s=cpu() - cpu_started if cpu is not None else None,
        )
        await deliver(bus, keys.clock, encode(report))  # acknowledged by the tap
        return report
    finally:
        watch.close()
        cmds.close()
        token.undeclare()


def _publish_frame(
    bus: Bus,
    keys: Keys,
    world: World,
    k: int,
    t: float,
    live: list[int],
    time: TimeSource,
    state_seqs: dict[int, int],
) -> float:
    """Sense frame k, publish the ground truth and every live robot's sensor frame.

    Returns when the sensor frames left [s, ``time``]: command delays count from there.
    """
    batch = world.sense(t)
    truth = Truth(
        k,
        t,
        [tuple(r) for r in world.p.tolist()],
        [tuple(r) for r in world.v.tolist()],
        world.heading.tolist(),
    )
    # N + 1 messages at once on the sim's one link: batched, they and the commands cost
    # the sim and the router a fifth less CPU at 30 robots, at the same latency
    # (docs/performance.md, "Every per-frame module compiled, sensor frames and commands
    # batched").
    bus.publish(keys.truth, encode(truth), batched=True)
    sent = time.now()
    for i, msg in each_sensor_frame(batch, k, live, state_seqs):
        bus.publish(keys.sensors(i), encode(msg), batched=True)
    return sent

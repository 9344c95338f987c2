"""The simulator's asyncio shell: clock, bus and world.

Lockstep (default): publish frame k to every robot, wait for every live robot's command
for frame k (or the wall-clock deadline, after which the last command is held and a miss
counted), then integrate [t_k, t_k + h]. Deterministic for a seed, faster than real time.

Realtime: frames leave on the wall clock every h; a command applies from the moment it
arrives (the world is integrated piecewise), and its delay τ is measured, not assumed. A
command later than min(``clock.deadline_s``, h) after its frame, or none within the
frame, counts as a miss.

Misses per robot, lost robots, rejected commands and τ go into the :class:`SimReport`
published at the end. Obstacles and lidar scans come from the world (:mod:`sim.world`);
lidar carriers get their scan in their :class:`SensorFrame`.
"""

from __future__ import annotations

import asyncio
import functools
import logging
import time
from collections.abc import Callable

import numpy as np

from protocol.bus import Bus
from protocol.codec import TypedSubscription, encode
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
from sim.world import SensorBatch, World

__all__ = ["SimError", "run_sim", "sensor_frames"]

log = logging.getLogger("sim")


class SimError(RuntimeError):
    """The run cannot go on (e.g. agents never came up)."""


def sensor_frames(batch: SensorBatch, frame: int, robots: list[int]) -> dict[int, SensorFrame]:
    """Per-robot wire messages for one frame of sensing.

    Parameters
    ----------
    batch : SensorBatch
        What :meth:`sim.world.World.sense` measured.
    frame : int
    robots : list of int
        The robots to build messages for (the live ones).

    Returns
    -------
    dict robot -> SensorFrame
        With its UWB ranges (to robots and anchors), odometry, heading, and for lidar
        carriers their scan (body frame).
    """
    out: dict[int, SensorFrame] = {}
    scans = {int(c): k for k, c in enumerate(batch.lidar_robots.tolist())}
    odom = batch.odom_v.tolist()
    heading = batch.heading.tolist()
    for i in robots:
        mod, peer, peer_mod, rr = (a.tolist() for a in batch.robot_ranges_of(i))
        ranges = [
            RobotRange(m, j, pm, r) for m, j, pm, r in zip(mod, peer, peer_mod, rr, strict=True)
        ]
        amod, anc, ar = (a.tolist() for a in batch.anchor_ranges_of(i))
        anchors = [AnchorRange(m, a, r) for m, a, r in zip(amod, anc, ar, strict=True)]
        lidar = None
        if i in scans:
            lidar = LidarScan(
                angle_min=batch.lidar_angle_min,
                angle_step=batch.lidar_angle_step,
                max_range=batch.lidar_max_range,
                ranges=batch.lidar[scans[i]].tolist(),
            )
        out[i] = SensorFrame(
            robot=i,
            frame=frame,
            t=batch.t,
            robot_ranges=ranges,
            anchor_ranges=anchors,
            odom_v=(odom[i][0], odom[i][1]),
            heading=heading[i],
            lidar=lidar,
        )
    return out


async def _wait_for_agents(bus: Bus, keys: Keys, n: int, timeout: float) -> set[int]:
    watch = bus.watch_liveliness(keys.alive())
    alive: set[int] = set()
    deadline = time.monotonic() + timeout
    try:
        while len(alive) < n:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                missing = sorted(set(range(n)) - alive)
                raise SimError(
                    f"only {len(alive)} of {n} agents came up within {timeout:.0f} s "
                    f"(missing robots {missing})"
                )
            try:
                events = await asyncio.wait_for(watch.batch(), remaining)
            except TimeoutError:
                continue
            for ev in events:
                i = robot_of(ev.key)
                if i is not None and 0 <= i < n:
                    (alive.add if ev.alive else alive.discard)(i)
    finally:
        watch.close()
    return alive


async def run_sim(
    bus: Bus,
    scenario: Scenario,
    keys: Keys,
    *,
    on_frame: Callable[[int], None] | None = None,
) -> SimReport:
    """Run the whole experiment on ``bus`` and return the sim's own accounting."""
    n, h, frames = scenario.robots, scenario.period_s, scenario.frames
    realtime = scenario.clock.mode == "realtime"
    world = World(scenario, np.random.default_rng(scenario.seed))
    cmds: TypedSubscription[Command] = TypedSubscription(bus.subscribe(keys.cmd()), Command)
    token = bus.declare_token(keys.sim_alive)
    live = await _wait_for_agents(bus, keys, n, scenario.clock.start_timeout_s)
    watch = bus.watch_liveliness(keys.alive())
    lost_at: list[float | None] = [None] * n
    misses = [0] * n
    u = np.zeros((n, 2))
    delay_max = 0.0
    started = time.monotonic()
    bus.publish(keys.clock, encode(SimEvent("start", 0, 0.0, frames=frames)))

    def poll_lost(k: int) -> None:
        for ev in watch.poll():
            i = robot_of(ev.key)
            if i is not None and 0 <= i < n and not ev.alive and i in live:
                live.discard(i)
                lost_at[i] = k * h
                world.deactivate(i)
                u[i] = 0.0
                bus.publish(keys.clock, encode(SimEvent("lost", k, k * h, robot=i)))
                log.warning("robot %d lost at t=%.1f s", i, k * h)

    try:
        for k in range(frames):
            t = k * h
            poll_lost(k)
            batch = world.sense(t)
            bus.publish(
                keys.truth,
                encode(
                    Truth(
                        k,
                        t,
                        [tuple(r) for r in world.p.tolist()],
                        [tuple(r) for r in world.v.tolist()],
                        world.heading.tolist(),
                    )
                ),
            )
            sent = time.monotonic()
            for i, msg in sensor_frames(batch, k, sorted(live)).items():
                bus.publish(keys.sensors(i), encode(msg))
            waiting = set(live)
            late: set[int] = set()
            if realtime:
                frame_end = started + (k + 1) * h
                deadline = sent + min(scenario.clock.deadline_s, h)
                tau, late = await _collect_realtime(
                    cmds, waiting, k, u, world, h, sent, frame_end, deadline
                )
                delay_max = max(delay_max, tau)
            else:
                await _collect_lockstep(
                    cmds,
                    waiting,
                    k,
                    u,
                    scenario.clock.deadline_s,
                    functools.partial(poll_lost, k),
                    live,
                )
                world.step(u, h)
            # Missed: no command for this frame by its deadline (the last one was held), or
            # (realtime) one that came after the deadline and applied late.
            for i in waiting | late:
                misses[i] += 1
            if on_frame is not None:
                on_frame(k)
        bus.publish(keys.clock, encode(SimEvent("end", frames, frames * h)))
        report = SimReport(
            frames=frames,
            deadline_misses=misses,
            lost_at=lost_at,
            dropped_messages=cmds.dropped,
            wall_s=time.monotonic() - started,
            delay_max_s=delay_max,
        )
        bus.publish(keys.clock, encode(report))
        return report
    finally:
        watch.close()
        cmds.close()
        token.undeclare()


def _apply(cmd: Command, k: int, waiting: set[int], u: np.ndarray, n: int) -> bool:
    """Take a command for frame k; stale or unknown commands are ignored (False)."""
    i = cmd.robot
    if i >= n or cmd.frame != k or i not in waiting:
        return False
    u[i] = cmd.u
    waiting.discard(i)
    return True


async def _collect_lockstep(
    cmds: TypedSubscription[Command],
    waiting: set[int],
    k: int,
    u: np.ndarray,
    deadline_s: float,
    poll_lost: Callable[[], None],
    live: set[int],
) -> None:
    n = u.shape[0]
    deadline = time.monotonic() + deadline_s
    while waiting:
        # A robot lost meanwhile is not waited for: its token's loss ends the wait.
        poll_lost()
        waiting &= live
        remaining = deadline - time.monotonic()
        if remaining <= 0 or not waiting:
            return
        try:
            batch = await asyncio.wait_for(cmds.batch(), min(remaining, 0.05))
        except TimeoutError:
            continue
        for _, cmd in batch:
            _apply(cmd, k, waiting, u, n)


async def _collect_realtime(
    cmds: TypedSubscription[Command],
    waiting: set[int],
    k: int,
    u: np.ndarray,
    world: World,
    h: float,
    sent: float,
    frame_end: float,
    deadline: float,
) -> tuple[float, set[int]]:
    """Integrate frame k on the wall clock, switching each robot's input on arrival.

    Returns the largest command delay τ measured [s] and the robots whose command came
    after ``deadline`` (it still applied, from its arrival on).
    """
    n = u.shape[0]
    last = time.monotonic()
    tau_max = 0.0
    late: set[int] = set()
    while True:
        remaining = frame_end - time.monotonic()
        if remaining <= 0:
            break
        try:
            batch = await asyncio.wait_for(cmds.batch(), remaining)
        except TimeoutError:
            break
        now = time.monotonic()
        world.step(u, min(max(now - last, 0.0), h))
        last = now
        for _, cmd in batch:
            if _apply(cmd, k, waiting, u, n):
                tau_max = max(tau_max, now - sent)
                if now > deadline:
                    late.add(cmd.robot)
    world.step(u, min(max(frame_end - last, 0.0), h))
    return tau_max, late

"""The agent's asyncio shell: one robot's bus I/O around its pure :class:`Brain`.

One subscription carries, in arrival order, the robot's sensor frames, every robot's
state broadcasts and the sim's clock events: processing them in that order is what makes
lockstep deterministic (a neighbour's broadcast for frame k-1 is routed before the frame
k that the sim sends only after every command for k-1). Liveliness tokens tell it which
neighbours are lost (and back), and when the sim is gone.

Dropped and counted (``AgentStatus.dropped_messages``): undecodable or invalid payloads,
a state broadcast whose robot id is not the one in its key, a sensor frame for another
robot, and what the brain refuses (:attr:`Brain.dropped`: stale frames, broadcasts from
unknown robots or dated ahead).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import msgspec

from agents.accel import running_compiled
from agents.brain import Brain
from agents.gate import FrameGate, Release
from agents.lossy import LossyLink
from agents.references import FrameReferences
from agents.steptimes import StepTimes
from protocol.bus import Bus
from protocol.codec import TypedSubscription, encode
from protocol.handshake import Refused, deliver, digest_mismatch
from protocol.keys import Keys, robot_of
from protocol.messages import AgentMessage, AgentStatus, SensorFrame, SimEvent, StateBroadcast
from protocol.scenario import Scenario

__all__ = ["run_agent", "run_agents"]

log = logging.getLogger("agents")

#: sim-time seconds between periodic status reports
STATUS_PERIOD_S = 1.0
#: wall seconds a lockstep frame waits for the neighbours' broadcasts it names
STATE_WAIT_S = 2.0
#: wall seconds the sim's token may be gone before the agent stops: the end-of-run event
#: may still be on its way (declarations overtake data), and a restarted router brings
#: the token back once the sessions reconnect (measured: a `swarm router` took 0.6-4 s to
#: listen again on a loaded machine, the sessions 0.65 s more, protocol.zenoh_bus.RECONNECT)
SIM_GONE_GRACE_S = 20.0


@dataclass
class _Hosted:
    """One hosted robot: its brain, keys and the counters its status reports."""

    brain: Brain
    state_key: str
    cmd_key: str
    status_key: str
    #: the lossy radio of ``--loss`` (None: every broadcast goes out)
    link: LossyLink | None = None
    frame: int = 0
    t: float = 0.0
    next_status: float = STATUS_PERIOD_S
    #: well-formed messages refused here (robot id not the key's, wrong robot)
    rejected: int = 0
    #: the wall and CPU time of each Brain.step, for the final status
    steps: StepTimes = field(default_factory=StepTimes)
    #: each frame's turnaround: its arrival in this process to its command's publication
    turnarounds: StepTimes = field(default_factory=StepTimes)

    def status(
        self,
        shared_dropped: int,
        final: bool,
        frame: int,
        t: float,
        process_cpu_s: float | None = None,
    ) -> AgentStatus:
        """The robot's status; the final one also says what its steps cost."""
        brain = self.brain
        q = self.steps.quantiles_ms() if final else None
        turn = self.turnarounds.quantiles_ms() if final else None
        return AgentStatus(
            robot=brain.robot,
            frame=frame,
            t=t,
            triggers=brain.triggers,
            heartbeats=brain.heartbeats,
            mode=brain.mode,
            mode_switches=brain.mode_switches,
            dropped_messages=shared_dropped + self.rejected + brain.dropped,
            final=final,
            sources=brain.sources,
            rejected_ranges=brain.rejected_ranges,
            switch_log=brain.switch_log,
            loss_dropped=self.link.dropped if self.link is not None else 0,
            step_p50_ms=q[0] if q else None,
            step_p99_ms=q[1] if q else None,
            step_max_ms=q[2] if q else None,
            step_cpu_ms=self.steps.mean_cpu_ms() if final else None,
            process_cpu_s=process_cpu_s,
            turnaround_p50_ms=turn[0] if turn else None,
            turnaround_p99_ms=turn[1] if turn else None,
            turnaround_max_ms=turn[2] if turn else None,
            compiled_core=running_compiled() if final else None,
        )


async def _refuse_duplicates(bus: Bus, keys: Keys, robots: Sequence[int]) -> None:
    """Refuse (:class:`Refused`) if an agent of one of ``robots`` is alive already."""
    alive = {robot_of(k) for k in await bus.alive_tokens(keys.alive())}
    taken = sorted(r for r in robots if r in alive)
    if taken:
        ids = ", ".join(map(str, taken))
        raise Refused(
            f"robot {ids} {'is' if len(taken) == 1 else 'are'} already running in swarm "
            f"{keys.swarm_id!r} (a liveliness token is alive): stop that agent first, or "
            "give this one another --id"
        )


async def run_agent(
    bus: Bus,
    scenario: Scenario,
    keys: Keys,
    robot: int,
    *,
    loss: float = 0.0,
    loss_window: tuple[float, float] | None = None,
) -> AgentStatus:
    """Run robot ``robot`` until the sim ends the run (or disappears)."""
    return (await run_agents(bus, scenario, keys, [robot], loss=loss, loss_window=loss_window))[0]


async def run_agents(
    bus: Bus,
    scenario: Scenario,
    keys: Keys,
    robots: Sequence[int],
    *,
    loss: float = 0.0,
    loss_window: tuple[float, float] | None = None,
    process_cpu: Callable[[], float] | None = None,
) -> list[AgentStatus]:
    """Run the robots ``robots`` on one bus until the sim ends the run (or disappears).

    Each robot keeps its own keys, liveliness token, brain and status, so to the sim, the
    tap and the other robots it is a participant of its own. What they share is the
    process's subscription: every state broadcast and clock event is decoded once and
    handed to each hosted robot in arrival order (a bad payload counts as dropped by
    every hosted robot, as each would have received it alone).

    ``loss`` in [0, 1]: the chance that a state broadcast is lost before the bus (fault
    injection, :class:`agents.lossy.LossyLink`; seeded from the scenario's seed, counted
    in ``AgentStatus.loss_dropped``), from ``loss_window[0]`` until ``loss_window[1]`` [s,
    sim time] if given.

    ``process_cpu``: the process's CPU clock [s] (``time.process_time``), given where the
    robots have the process to themselves (``python -m agents``): the lowest-numbered
    robot's final status then carries the process's CPU time from its first sensor frame
    (``AgentStatus.process_cpu_s``).

    Returns
    -------
    list of AgentStatus
        The final status of each robot, in the order of ``robots``.
    """
    if not robots or len(set(robots)) != len(robots):
        raise ValueError(f"robots must be distinct and non-empty, got {list(robots)}")
    references = FrameReferences(scenario)  # the hosted robots are at the same frame
    hosted = {
        r: _Hosted(
            Brain(scenario, r, references),
            keys.state(r),
            keys.cmd(r),
            keys.status(r),
            LossyLink(loss, scenario.seed, r, loss_window) if loss > 0 else None,
        )
        for r in robots
    }
    # First: a liveliness query made after this session declared a liveliness watch
    # sometimes came back empty (zenoh 1.10: 5 of 15 tries); made before, never (30 of 30).
    await _refuse_duplicates(bus, keys, robots)
    sensor_keys = [keys.sensors(r) for r in robots]
    sub: TypedSubscription[AgentMessage] = TypedSubscription(
        bus.subscribe(*sensor_keys, keys.state(), keys.clock), AgentMessage
    )
    peers = bus.watch_liveliness(keys.alive())
    sim_alive = bus.watch_liveliness(keys.sim_alive)
    # The tokens last: the sim starts only when every agent's subscriptions are in place.
    tokens = [bus.declare_token(keys.alive(r)) for r in robots]
    label = f"robot {robots[0]}" if len(robots) == 1 else f"robots {robots[0]}..{robots[-1]}"

    cpu_at_first_frame: float | None = None

    async def finals(frame: int | None = None, t: float | None = None) -> list[AgentStatus]:
        cpu = None
        if process_cpu is not None and cpu_at_first_frame is not None:
            cpu = process_cpu() - cpu_at_first_frame
        first = min(hosted)
        out = [
            h.status(
                sub.dropped,
                True,
                h.frame if frame is None else frame,
                h.t if t is None else t,
                cpu if r == first else None,
            )
            for r, h in hosted.items()
        ]
        # Acknowledged by the tap (protocol.handshake.deliver), all robots at once.
        await asyncio.gather(
            *(
                deliver(bus, h.status_key, encode(st))
                for h, st in zip(hosted.values(), out, strict=True)
            )
        )
        return out

    async def watch_sim() -> None:
        # The sim's token gone for SIM_GONE_GRACE_S ends the run: wake the main loop by
        # closing its inbox. Back within it (a router restart: every token goes, and comes
        # back once the sessions reconnect), the run goes on.
        seen = False
        while True:
            events = await sim_alive.batch()
            if not events:
                return
            seen |= any(ev.alive for ev in events)
            if not seen or events[-1].alive:
                continue
            back = False
            try:
                async with asyncio.timeout(SIM_GONE_GRACE_S):
                    while not back:
                        got = await sim_alive.batch()
                        if not got:
                            return  # closed: the run is over anyway
                        back = got[-1].alive
            except TimeoutError:
                pass
            if not back:
                log.warning("%s: the sim is gone; stopping", label)
                sub.close()
                return

    def on_frame(h: _Hosted, msg: SensorFrame, received: float) -> None:
        start, start_cpu = time.perf_counter(), time.thread_time()
        step = h.brain.step(msg)
        if step is None:
            return  # duplicate or older frame: dropped (counted)
        h.steps.add(time.perf_counter() - start, time.thread_time() - start_cpu)
        if step.switch is not None:
            log.info("robot %d: mode %s", h.brain.robot, step.switch)
        command = step.command
        b = step.broadcast
        if b is not None and (h.link is None or h.link.passes(b.seq, b.t)):
            bus.publish(h.state_key, encode(b))
        if h.link is not None:  # the sim names what neighbours can hold: what went out
            command = msgspec.structs.replace(command, state_seq=h.link.sent_seq)
        bus.publish(h.cmd_key, encode(command), batched=True)  # converging on the sim's link
        if received > 0.0:  # a bus that stamps arrivals
            h.turnarounds.add(max(time.monotonic() - received, 0.0))
        h.frame, h.t = msg.frame, msg.t
        if h.t >= h.next_status:
            h.next_status = h.t + STATUS_PERIOD_S
            bus.publish(h.status_key, encode(h.status(sub.dropped, False, h.frame, h.t)))

    def step_released(item: Release[float]) -> None:
        if not item.held:  # a newer frame came, or no message within STATE_WAIT_S
            log.warning(
                "robot %d: frame %d stepped without the broadcasts it names",
                item.robot,
                item.frame.frame,
            )
        on_frame(hosted[item.robot], item.frame, item.stamp)

    # A lockstep frame steps once its brain holds the broadcasts it names; it is stamped
    # with its arrival [s, time.monotonic()] for the turnaround.
    gate: FrameGate[float] = FrameGate({r: h.brain.holds for r, h in hosted.items()}, step_released)

    watcher = asyncio.create_task(watch_sim())
    try:
        while True:
            if gate.waiting:
                try:  # asyncio.timeout: wait_for can swallow a cancel (sim.clock.WallTime)
                    async with asyncio.timeout(STATE_WAIT_S):
                        batch = await sub.batch()
                except TimeoutError:
                    gate.force()
                    continue
            else:
                batch = await sub.batch()
            if not batch:
                break
            # Liveliness after the wait: what changed while this batch was queued counts.
            for ev in peers.poll():
                j = robot_of(ev.key)
                if j is None or not 0 <= j < scenario.robots:
                    continue  # a token for a robot this scenario does not have
                for r, h in hosted.items():
                    if j != r:
                        (h.brain.mark_alive if ev.alive else h.brain.mark_lost)(j)
            for key, msg, received in batch:
                match msg:
                    case StateBroadcast():
                        bad = robot_of(key) != msg.robot  # claims another robot than its key
                        for h in hosted.values():
                            if bad:
                                h.rejected += 1
                            else:
                                h.brain.receive(msg)
                    case SensorFrame():
                        if cpu_at_first_frame is None and process_cpu is not None:
                            cpu_at_first_frame = process_cpu()
                        on_key = robot_of(key)
                        target = hosted.get(on_key) if on_key is not None else None
                        if target is None:
                            continue
                        if msg.robot != target.brain.robot:
                            target.rejected += 1  # another robot's frame on this robot's key
                        else:
                            gate.offer(msg.robot, msg, received)
                    case SimEvent(kind="start"):
                        why = digest_mismatch(scenario, msg.scenario, msg.digest)
                        if why is not None:
                            raise Refused(why)
                    case SimEvent(kind="end"):
                        return await finals(msg.frame, msg.t)
                    case _:
                        pass
            gate.ready()
        return await finals()
    finally:
        watcher.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await watcher
        for token in tokens:
            token.undeclare()
        sub.close()
        peers.close()
        sim_alive.close()

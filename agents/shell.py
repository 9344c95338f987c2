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

from agents.brain import Brain
from protocol.bus import Bus
from protocol.codec import TypedSubscription, encode
from protocol.keys import Keys, robot_of
from protocol.messages import AgentMessage, AgentStatus, SensorFrame, SimEvent, StateBroadcast
from protocol.scenario import Scenario

__all__ = ["run_agent"]

log = logging.getLogger("agents")

#: sim-time seconds between periodic status reports
STATUS_PERIOD_S = 1.0
#: wall seconds to wait for the end-of-run event after the sim's token went away
SIM_GONE_GRACE_S = 2.0


def _status(brain: Brain, frame: int, t: float, dropped: int, final: bool) -> AgentStatus:
    return AgentStatus(
        robot=brain.robot,
        frame=frame,
        t=t,
        triggers=brain.triggers,
        heartbeats=brain.heartbeats,
        mode=brain.mode,
        mode_switches=brain.mode_switches,
        dropped_messages=dropped,
        final=final,
        sources=brain.sources,
        rejected_ranges=brain.rejected_ranges,
        switch_log=brain.switch_log,
    )


async def run_agent(bus: Bus, scenario: Scenario, keys: Keys, robot: int) -> AgentStatus:
    """Run robot ``robot`` until the sim ends the run (or disappears)."""
    brain = Brain(scenario, robot)
    sub: TypedSubscription[AgentMessage] = TypedSubscription(
        bus.subscribe(keys.sensors(robot), keys.state(), keys.clock), AgentMessage
    )
    peers = bus.watch_liveliness(keys.alive())
    sim_alive = bus.watch_liveliness(keys.sim_alive)
    # The token last: the sim starts only when every agent's subscriptions are in place.
    token = bus.declare_token(keys.alive(robot))
    state_key, cmd_key, status_key = keys.state(robot), keys.cmd(robot), keys.status(robot)
    frame_no, t, next_status = 0, 0.0, STATUS_PERIOD_S
    rejected = 0  # well-formed messages refused here (robot id not the key's, wrong robot)

    def dropped() -> int:
        return sub.dropped + rejected + brain.dropped

    async def watch_sim() -> None:
        # The sim's token going away ends the run: wake the main loop by closing its inbox.
        seen = False
        async for ev in sim_alive:
            seen |= ev.alive
            if seen and not ev.alive:
                # Declarations travel at a higher priority than data: the sim's end-of-run
                # event may still be on its way. Give it a moment before giving up.
                await asyncio.sleep(SIM_GONE_GRACE_S)
                log.warning("robot %d: the sim is gone; stopping", robot)
                sub.close()
                return

    watcher = asyncio.create_task(watch_sim())
    try:
        while True:
            batch = await sub.batch()
            if not batch:
                break
            # Liveliness after the wait: what changed while this batch was queued counts.
            for ev in peers.poll():
                j = robot_of(ev.key)
                if j is not None and j != robot:
                    if ev.alive:
                        brain.mark_alive(j)
                    else:
                        brain.mark_lost(j)
            for key, msg in batch:
                match msg:
                    case StateBroadcast():
                        if robot_of(key) != msg.robot:
                            rejected += 1  # claims to be another robot than its key
                        else:
                            brain.receive(msg)
                    case SensorFrame(robot=r) if r == robot:
                        step = brain.step(msg)
                        if step is None:
                            continue  # duplicate or older frame: dropped (counted)
                        if step.switch is not None:
                            log.info("robot %d: mode %s", robot, step.switch)
                        if step.broadcast is not None:
                            bus.publish(state_key, encode(step.broadcast))
                        bus.publish(cmd_key, encode(step.command))
                        frame_no, t = msg.frame, msg.t
                        if t >= next_status:
                            next_status = t + STATUS_PERIOD_S
                            bus.publish(
                                status_key, encode(_status(brain, frame_no, t, dropped(), False))
                            )
                    case SensorFrame():
                        rejected += 1  # another robot's frame on this robot's key
                    case SimEvent(kind="end"):
                        final = _status(brain, msg.frame, msg.t, dropped(), True)
                        bus.publish(status_key, encode(final))
                        return final
                    case _:
                        pass
        final = _status(brain, frame_no, t, dropped(), True)
        bus.publish(status_key, encode(final))
        return final
    finally:
        watcher.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await watcher
        token.undeclare()
        sub.close()
        peers.close()
        sim_alive.close()

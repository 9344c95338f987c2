"""The tap: subscribes to everything of one swarm and counts it from the bus.

State messages and bytes per robot are counted here, not reported by agents: the number
the bandwidth claims rest on. Ground truth is recorded for the metrics; agents' statuses
and the sim's events and report are collected for the summary.

Two feeds, one accounting: :meth:`Tap.consume` takes a live bus sample (and hands it to
``on_sample``, the recorder, first); :meth:`Tap.observe` is where every message is
counted, called by ``consume`` and by :mod:`swarm.replay` with messages read back from
a recording, so a replayed summary comes out of the same code as the live one.
"""

from __future__ import annotations

import asyncio
import collections
from collections.abc import Callable
from typing import Final

import msgspec
import numpy as np

from protocol.bus import Bus, Request, Sample, Subscription
from protocol.codec import decoder
from protocol.keys import Keys, robot_of
from protocol.messages import AgentStatus, Message, SimEvent, SimReport, StateBroadcast, Truth

__all__ = ["INVALID", "REALTIME_DEFER_PERIODS", "Tap"]


class _Invalid:
    """Marks a payload that failed to decode or validate."""

    def __repr__(self) -> str:
        return "INVALID"


#: on the realtime clock, how long the tap defers its work from a frame's start [frame
#: periods]: the frames' latency windows are the first few ms of each period
REALTIME_DEFER_PERIODS = 0.5

#: what :meth:`Tap.observe` is given for a payload that failed to decode or validate
INVALID: Final = _Invalid()


class Tap:
    """Counts and records one swarm's traffic."""

    def __init__(
        self, keys: Keys, robots: int, frames: int, cpu: Callable[[], float] | None = None
    ) -> None:
        self.keys = keys
        self.n = robots
        self.frames = frames
        self.state_messages = np.zeros(robots, dtype=np.int64)
        self.state_bytes = np.zeros(robots, dtype=np.int64)
        #: on-board sensing (sim -> agent) and commands (agent -> sim), counted apart
        self.sensor_messages = 0
        self.sensor_bytes = 0
        self.command_messages = 0
        self.truth_t = np.full(frames, np.nan)
        self.truth_p = np.full((frames, robots, 2), np.nan)
        self.status: dict[int, AgentStatus] = {}
        self.report: SimReport | None = None
        self.lost: dict[int, float] = {}
        #: robots back after a loss: sim time [s] they came back (SimEvent "rejoined")
        self.rejoined: dict[int, float] = {}
        #: payloads the tap could not decode or validate (by key kind)
        self.invalid = 0
        self.started = asyncio.Event()
        #: frames the sim announced at its start event
        self.started_frames: int | None = None
        #: the sim's scenario name and digest (protocol.handshake), from its start event
        self.started_scenario = ("", "")
        #: ground-truth frames received so far
        self.frames_seen = 0
        self.ended = asyncio.Event()
        self.finals = asyncio.Event()
        self.on_truth: Callable[[int], None] | None = None
        #: called with every live sample before it is counted (the recorder)
        self.on_sample: Callable[[Sample], None] | None = None
        #: every sample counted, by key (what a recording's per-topic counts must match)
        self.messages_by_key: collections.Counter[str] = collections.Counter()
        #: every state broadcast counted: (robot, sim time [s], reason), in arrival order
        self.broadcast_log: list[tuple[int, float, str]] = []
        #: this process's CPU clock [s] (``time.process_time``; None: not measured), its
        #: reading at the sim's start event, and its CPU time from there to the sim's
        #: report [s] (None: no clock, or the run did not get that far)
        self._cpu = cpu
        self._cpu_at_start: float | None = None
        self.cpu_s: float | None = None
        self._decode = decoder(Message).decode
        self._subs: list[Subscription[Sample]] = []
        #: wall seconds the tap waits, once a frame's ground truth (the sim's first message
        #: of each frame) wakes it, before it counts what has come (0: at once). The
        #: launcher sets :data:`REALTIME_DEFER_PERIODS` of a frame period on the realtime
        #: clock, so that its work falls after the frame's latency window, where it took a
        #: core from the agents (docs/performance.md); what comes later in the period is
        #: counted as it comes.
        self.defer_s = 0.0

    def consume(self, sample: Sample) -> None:
        """Account for one sample from the bus."""
        if self.on_sample is not None:
            self.on_sample(sample)
        msg: Message | _Invalid | None = None
        if not _undecoded(sample.key):
            try:
                msg = self._decode(sample.payload)
            except msgspec.DecodeError:  # ValidationError included: counted, never raised
                msg = INVALID
        self.observe(sample.key, len(sample.payload), msg)

    def observe(self, key: str, size: int, msg: Message | _Invalid | None) -> None:
        """Account for one message of ``size`` wire bytes on ``key``.

        ``msg`` is the decoded message, :data:`INVALID` for a payload that failed to
        decode, or None on the keys the tap counts without decoding (sensors, commands).
        """
        self.messages_by_key[key] += 1
        leaf = key.rsplit("/", 1)[-1]
        if leaf == "sensors":
            self.sensor_messages += 1
            self.sensor_bytes += size
            return  # not decoded: the hot path, and not the tap's to validate
        if leaf == "cmd":
            self.command_messages += 1
            return
        match msg:
            case _Invalid():
                self.invalid += 1
            case StateBroadcast() if robot_of(key) != msg.robot:
                self.invalid += 1  # claims another robot than its key's: not its traffic
            case StateBroadcast():
                i = robot_of(key)
                if i is not None and 0 <= i < self.n:
                    self.state_messages[i] += 1
                    self.state_bytes[i] += size
                    self.broadcast_log.append((i, msg.t, msg.reason))
            case Truth(frame=k) if k < self.frames and len(msg.positions) == self.n:
                self.truth_t[k] = msg.t
                self.truth_p[k] = msg.positions
                self.frames_seen += 1
                if self.on_truth is not None:
                    self.on_truth(k)
            case AgentStatus():
                old = self.status.get(msg.robot)
                # A final status is acknowledged apart from the stream (Tap.subscribe): a
                # periodic one still queued there must not replace it.
                if msg.robot < self.n and not (old is not None and old.final and not msg.final):
                    self.status[msg.robot] = msg
                    if self.ended.is_set():
                        self._check_finals()
            case SimEvent(kind="start"):
                self.started_frames = msg.frames
                self.started_scenario = (msg.scenario, msg.digest)
                self.started.set()
                if self._cpu is not None:
                    self._cpu_at_start = self._cpu()
            case SimEvent(kind="lost", robot=r) if r is not None:
                self.lost[r] = msg.t
                self.rejoined.pop(r, None)
            case SimEvent(kind="rejoined", robot=r) if r is not None:
                self.rejoined[r] = msg.t
            case SimEvent(kind="end"):
                self.ended.set()
                self._check_finals()
            case SimReport():
                self.report = msg
                if self._cpu is not None and self._cpu_at_start is not None and self.cpu_s is None:
                    self.cpu_s = self._cpu() - self._cpu_at_start
                self._check_finals()
            case _:
                pass

    def _check_finals(self) -> None:
        live = [i for i in range(self.n) if i not in self.lost or i in self.rejoined]
        if self.report is not None and all(i in self.status and self.status[i].final for i in live):
            self.finals.set()

    @property
    def samples(self) -> int:
        """Samples counted so far."""
        return sum(self.messages_by_key.values())

    @property
    def overflowed(self) -> int:
        """Samples lost because the tap fell behind (its counts are then too low)."""
        return sum(s.overflowed for s in self._subs)

    def subscribe(self, bus: Bus) -> asyncio.Task[None]:
        """Start consuming now (subscription declared before this returns).

        Also serves the end-of-run requests (the agents' final statuses on their status
        keys, the sim's report on its clock key: :func:`protocol.handshake.deliver`): each
        is counted like any sample on its key, then acknowledged.
        """
        sub = bus.subscribe(self.keys.everything)
        served = bus.serve(self.keys.status())
        served_sim = bus.serve(self.keys.clock)
        self._subs.append(sub)

        async def answer(requests: Subscription[Request]) -> None:
            async for req in requests:
                self.consume(Sample(req.key, req.payload))
                req.reply(b"ok")

        async def loop() -> None:
            answering = [asyncio.create_task(answer(r)) for r in (served, served_sim)]
            batch: list[Sample] = []
            truth = self.keys.truth
            try:
                while True:
                    batch = await sub.batch()
                    if not batch:
                        return
                    if self.defer_s > 0 and any(s.key == truth for s in batch):
                        # a frame's start: its window, and its messages, come in the next ms
                        await asyncio.sleep(self.defer_s)
                        batch += sub.poll()
                    for s in batch:
                        self.consume(s)
                    batch = []
            finally:
                # What came before the end is counted, deferred or not.
                for s in [*batch, *sub.poll()]:
                    self.consume(s)
                for task in answering:
                    task.cancel()
                for stream in (sub, served, served_sim):
                    stream.close()

        return asyncio.create_task(loop())


def _undecoded(key: str) -> bool:
    """Keys the tap counts without decoding: per-frame sensing and commands."""
    return key.endswith(("/sensors", "/cmd"))

"""The tap: subscribes to everything of one swarm and counts it from the bus.

State messages and bytes per robot are counted here, not reported by agents: the number
the bandwidth claims rest on. Ground truth is recorded for the metrics; agents' statuses
and the sim's events and report are collected for the summary.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable

import msgspec
import numpy as np

from protocol.bus import Bus, Sample, Subscription
from protocol.codec import decoder
from protocol.keys import Keys, robot_of
from protocol.messages import AgentStatus, Message, SimEvent, SimReport, StateBroadcast, Truth

__all__ = ["Tap"]


class Tap:
    """Counts and records one swarm's traffic."""

    def __init__(self, keys: Keys, robots: int, frames: int) -> None:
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
        #: payloads the tap could not decode or validate (by key kind)
        self.invalid = 0
        self.started = asyncio.Event()
        #: frames the sim announced at its start event
        self.started_frames: int | None = None
        #: ground-truth frames received so far
        self.frames_seen = 0
        self.ended = asyncio.Event()
        self.finals = asyncio.Event()
        self.on_truth: Callable[[int], None] | None = None
        self._decode = decoder(Message).decode
        self._subs: list[Subscription[Sample]] = []

    def consume(self, sample: Sample) -> None:
        """Account for one sample."""
        key = sample.key
        leaf = key.rsplit("/", 1)[-1]
        if leaf == "sensors":
            self.sensor_messages += 1
            self.sensor_bytes += len(sample.payload)
            return  # not decoded: the hot path, and not the tap's to validate
        if leaf == "cmd":
            self.command_messages += 1
            return
        try:
            msg = self._decode(sample.payload)
        except msgspec.DecodeError:  # ValidationError included: counted, never raised
            self.invalid += 1
            return
        match msg:
            case StateBroadcast():
                i = robot_of(key)
                if i is not None and 0 <= i < self.n:
                    self.state_messages[i] += 1
                    self.state_bytes[i] += len(sample.payload)
            case Truth(frame=k) if k < self.frames and len(msg.positions) == self.n:
                self.truth_t[k] = msg.t
                self.truth_p[k] = msg.positions
                self.frames_seen += 1
                if self.on_truth is not None:
                    self.on_truth(k)
            case AgentStatus():
                if msg.robot < self.n:
                    self.status[msg.robot] = msg
                    if self.ended.is_set():
                        self._check_finals()
            case SimEvent(kind="start"):
                self.started_frames = msg.frames
                self.started.set()
            case SimEvent(kind="lost", robot=r) if r is not None:
                self.lost[r] = msg.t
            case SimEvent(kind="end"):
                self.ended.set()
                self._check_finals()
            case SimReport():
                self.report = msg
                self._check_finals()
            case _:
                pass

    def _check_finals(self) -> None:
        live = [i for i in range(self.n) if i not in self.lost]
        if self.report is not None and all(i in self.status and self.status[i].final for i in live):
            self.finals.set()

    @property
    def overflowed(self) -> int:
        """Samples lost because the tap fell behind (its counts are then too low)."""
        return sum(s.overflowed for s in self._subs)

    def subscribe(self, bus: Bus) -> asyncio.Task[None]:
        """Start consuming now (subscription declared before this returns)."""
        sub = bus.subscribe(self.keys.everything)
        self._subs.append(sub)

        async def loop() -> None:
            try:
                while True:
                    batch = await sub.batch()
                    if not batch:
                        return
                    for s in batch:
                        self.consume(s)
            finally:
                sub.close()

        return asyncio.create_task(loop())

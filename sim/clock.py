"""How the sim's world advances one frame: the lockstep and realtime clocks, and time itself.

Two abstractions, both injected into :func:`sim.shell.run_sim`:

- a :class:`TimeSource` says what time it is and waits for the next burst of commands
  with a timeout: :class:`WallTime` (``time.monotonic`` and asyncio) in the product,
  :class:`FakeTime` (a discrete-event clock that jumps to the next scheduled event when
  every task is idle, like trio's autojump clock) in the tests, so no test waits on or
  asserts the wall clock;
- a :class:`Clock` owns how the world advances frame k once its sensors are out:
  :class:`Lockstep` waits for every live robot's command (or a deadline) and then
  integrates h; :class:`Realtime` integrates h on the wall clock, piecewise between command
  arrivals (docs/design.md, "Time").
"""

from __future__ import annotations

import asyncio
import heapq
import itertools
import math
import time as _time
from collections.abc import Callable
from typing import Protocol, TypeVar

import numpy as np

from protocol.codec import TypedSubscription
from protocol.messages import Command
from sim.world import World

__all__ = [
    "DEFER_PERIODS",
    "Clock",
    "FakeTime",
    "Lockstep",
    "Realtime",
    "TimeSource",
    "WallTime",
    "make_clock",
]

Commands = TypedSubscription[Command]
T = TypeVar("T")


class Batches(Protocol[T]):
    """A subscription: the next burst (awaited), or what has arrived (polled)."""

    async def batch(self) -> list[T]: ...

    def poll(self) -> list[T]: ...


class TimeSource(Protocol):
    """What time it is, and waiting for messages until a time."""

    def now(self) -> float:
        """Seconds on a monotonic clock."""
        ...

    async def next_batch(self, source: Batches[T], timeout: float) -> list[T]:
        """The next burst from ``source``, or [] if none came within ``timeout`` [s]."""
        ...

    async def pause(self) -> None:
        """Let the other tasks run once (the sim is behind and must not starve them)."""
        ...


class WallTime:
    """The wall clock: ``time.monotonic`` and asyncio timeouts."""

    def now(self) -> float:
        return _time.monotonic()

    async def next_batch(self, source: Batches[T], timeout: float) -> list[T]:
        # One loop turn first, as wait_for's task took: a batch already queued would come
        # back without one, and the signal handlers and other tasks run between frames.
        await asyncio.sleep(0)
        if timeout <= 0.0:  # past the deadline: nothing taken
            return []
        # asyncio.timeout, not wait_for: on Python 3.11 wait_for swallows a cancel that
        # comes in the loop turn its batch arrives, which on the memory bus is every turn
        # (Ctrl-C on `swarm run --transport memory` was ignored)
        try:
            async with asyncio.timeout(timeout):
                return await source.batch()
        except TimeoutError:
            return []

    async def pause(self) -> None:
        await asyncio.sleep(0)


class FakeTime:
    """A discrete-event clock for tests: time moves only when every task is idle.

    Callbacks scheduled with :meth:`call_later` run at their fake time; a wait with a
    timeout returns as soon as something arrived, or jumps to the earlier of its timeout
    and the next scheduled callback. :meth:`spend` stands for work that takes time (an
    overloaded sim).

    Parameters
    ----------
    settle : int
        Loop iterations a wait yields before it decides that nothing more will arrive
        without time moving (enough for a memory-bus round trip through a few tasks).
    """

    def __init__(self, settle: int = 8) -> None:
        self.t = 0.0
        self._settle = settle
        self._events: list[tuple[float, int, Callable[[], None]]] = []
        self._order = itertools.count()

    def now(self) -> float:
        return self.t

    def call_later(self, delay: float, fn: Callable[[], None]) -> None:
        """Run ``fn`` once ``delay`` [s] of fake time has passed."""
        heapq.heappush(self._events, (self.t + max(delay, 0.0), next(self._order), fn))

    def spend(self, seconds: float) -> None:
        """Advance time by ``seconds`` at once, running what falls due on the way."""
        self._run_until(self.t + seconds)

    def _run_until(self, t: float) -> None:
        while self._events and self._events[0][0] <= t:
            when, _, fn = heapq.heappop(self._events)
            self.t = max(self.t, when)
            fn()
        self.t = max(self.t, t)

    async def next_batch(self, source: Batches[T], timeout: float) -> list[T]:
        deadline = self.t + max(timeout, 0.0)
        while True:
            for _ in range(self._settle):
                await asyncio.sleep(0)
                got = source.poll()
                if got:
                    return got
            if self._events and self._events[0][0] <= deadline:
                self._run_until(self._events[0][0])
                continue
            self.t = max(self.t, deadline)
            return []

    async def pause(self) -> None:
        await asyncio.sleep(0)


class Clock(Protocol):
    """How the world advances frame k (its sensors were published at ``sent``)."""

    time: TimeSource

    async def advance(
        self, k: int, world: World, u: np.ndarray, waiting: set[int], sent: float
    ) -> set[int]:
        """Integrate frame k; robots whose command arrived leave ``waiting``.

        Parameters
        ----------
        k : int
        world : World
        u : (N, 2) [m/s², world]
            The inputs in force; commands update rows as they arrive.
        waiting : set of int
            Robots whose command for frame k has not come yet.
        sent : float [s, time source]
            When frame k's sensor messages left.

        Returns
        -------
        set of int
            Robots whose frame-k command came, but after the deadline (a miss).
        """
        ...

    @property
    def behind_max(self) -> float:
        """How far behind the wall clock the sim fell [s] (0 in lockstep)."""
        ...

    @property
    def state_seq(self) -> dict[int, int]:
        """Each robot's last state broadcast seq from its latest command: what the next
        frame's agents wait for (lockstep; realtime frames wait for nothing: empty)."""
        ...

    @property
    def tau_max(self) -> float:
        """The largest command delay measured [s] (0 in lockstep)."""
        ...

    @property
    def braked_frames(self) -> list[int]:
        """Per robot: frames braked to rest for want of a fresh command (realtime; lockstep
        never integrates a frame without the live robots' commands: empty)."""
        ...


class Lockstep:
    """Wait for every live robot's command for frame k (or the deadline), then integrate h.

    Parameters
    ----------
    cmds : TypedSubscription[Command]
    h : float [s]
    deadline_s : float [s]
        Wait at most this long for a frame's commands; the last command is held after it.
    poll_lost : callable
        Reads the liveliness watch; a robot lost meanwhile is not waited for.
    live : set of int
        The live robots (updated by ``poll_lost``).
    time : TimeSource
    """

    behind_max = 0.0
    tau_max = 0.0
    braked_frames: list[int] = []  # noqa: RUF012 (read-only; see Clock.braked_frames)

    def __init__(
        self,
        cmds: Commands,
        h: float,
        deadline_s: float,
        poll_lost: Callable[[int], None],
        live: set[int],
        time: TimeSource,
    ) -> None:
        self.cmds, self.h, self.deadline_s = cmds, h, deadline_s
        self.poll_lost, self.live, self.time = poll_lost, live, time
        #: each robot's last state broadcast seq, from its latest command (0: none yet)
        self.state_seq: dict[int, int] = {}

    async def advance(
        self, k: int, world: World, u: np.ndarray, waiting: set[int], sent: float
    ) -> set[int]:
        n = u.shape[0]
        deadline = self.time.now() + self.deadline_s
        while waiting:
            self.poll_lost(k)
            waiting &= self.live
            remaining = deadline - self.time.now()
            if remaining <= 0 or not waiting:
                break
            for _, cmd, _ in await self.time.next_batch(self.cmds, min(remaining, 0.05)):
                i = cmd.robot
                if i < n and cmd.frame == k and i in waiting:
                    u[i] = cmd.u
                    waiting.discard(i)
                    if cmd.state_seq:
                        self.state_seq[i] = cmd.state_seq
        world.step(u, self.h)
        return set()


#: how far into a realtime frame its world may go unstepped while commands come [periods]:
#: the frames' latency windows are the first few ms of each period
DEFER_PERIODS = 0.5


class Realtime:
    """Frame k is integrated over exactly h of sim time, on the wall clock.

    Frame k is scheduled to start at ``started + k h`` and covers sim time
    [k h, (k + 1) h]. A command arriving at time a applies from sim time
    k h + clip(a - start, 0, h): the frame is integrated piecewise between arrivals, the
    pieces summing to h. If the sim falls behind the schedule (sensing or stepping slower
    than h), it still integrates h per frame and does not wait until it has caught up; how
    far behind it fell is kept in ``behind_max`` (``behind_frames`` counts the frames that
    started over one period late).

    A command for an earlier frame (it missed that frame's deadline, which was counted)
    applies when it arrives if it is newer than the robot's last applied command. Its delay
    τ is measured from when its own frame was sent. A robot whose last applied command is
    older than ``hold_s`` (its link cut, its agent frozen) does not coast on it: from the
    next frame it brakes to rest (:func:`brake`) until a new command arrives; such frames
    are counted per robot in ``braked_frames``.

    Parameters
    ----------
    cmds : TypedSubscription[Command]
    n, frames : int
    h : float [s]
    deadline_s : float [s]
        A command later than min(deadline_s, h) after its frame is a miss.
    started : float [s, time source]
        When frame 0 was scheduled.
    time : TimeSource
    hold_s : float [s]
        Longest a robot coasts on its last command (``clock.command_hold_s``).
    """

    def __init__(
        self,
        cmds: Commands,
        n: int,
        frames: int,
        h: float,
        deadline_s: float,
        started: float,
        time: TimeSource,
        hold_s: float,
    ) -> None:
        self.cmds, self.h, self.started, self.time = cmds, h, started, time
        self.deadline = min(deadline_s, h)
        self.hold_frames = max(1, math.ceil(hold_s / h - 1e-9))
        self._braked = np.zeros(n, dtype=np.int64)
        self.state_seq: dict[int, int] = {}  # realtime frames wait for no broadcast
        self.sent = np.full(frames, np.nan)  #: when each frame's sensors left
        self.applied = np.full(n, -1, dtype=np.int64)  #: frame of each robot's command in u
        self.tau_max = 0.0
        self.behind_max = 0.0
        self.behind_frames = 0

    def _take(
        self, cmd: Command, k: int, waiting: set[int], u: np.ndarray, world: World, now: float
    ) -> bool:
        """Apply ``cmd`` if it is for frame <= k, newer than the robot's last one, and the
        robot is still in the world; stale, future or unknown commands are ignored (False).
        """
        i, f = cmd.robot, cmd.frame
        if i >= u.shape[0] or f > k or f <= self.applied[i] or not world.active[i]:
            return False
        u[i] = cmd.u
        self.applied[i] = f
        if f == k:
            waiting.discard(i)
        self.tau_max = max(self.tau_max, now - float(self.sent[f]))
        return True

    async def advance(
        self, k: int, world: World, u: np.ndarray, waiting: set[int], sent: float
    ) -> set[int]:
        h = self.h
        start = self.started + k * h
        self.sent[k] = sent
        behind = max(sent - start, 0.0)
        self.behind_max = max(self.behind_max, behind)
        if behind > h:
            self.behind_frames += 1
        frame_end = start + h
        deadline = sent + self.deadline
        self._brake_silent(k, world, u)
        late: set[int] = set()
        done = 0.0  # sim time of this frame integrated so far [s]
        # The pieces between arrivals, (commands, seconds), integrated once every command of
        # the frame is in: stepping the world at each arrival took a core from the agents
        # still computing theirs (docs/performance.md, "The latency window, core by core").
        # The same steps in the same order, so the same world. Past DEFER_PERIODS of the
        # frame the backlog is stepped and each arrival as it comes, as before: a frame
        # whose commands straggle (30 robots on two cores) must not carry it to its end,
        # which delayed the next frame.
        pieces: list[tuple[np.ndarray, float]] = []
        defer_until = start + DEFER_PERIODS * h
        while True:
            remaining = frame_end - self.time.now()
            if remaining > 0:
                batch = await self.time.next_batch(self.cmds, remaining)
            else:
                # Behind the wall clock: take what has arrived, let the agents run, go on.
                batch = self.cmds.poll()
                await self.time.pause()
            if not batch:
                break
            now = self.time.now()
            at = min(max(now - start, done), h)
            pieces.append((u.copy(), at - done))
            done = at
            for _, cmd, _ in batch:
                if self._take(cmd, k, waiting, u, world, now) and cmd.frame == k and now > deadline:
                    late.add(cmd.robot)
            if not waiting or now >= defer_until:
                _integrate(world, pieces)
        _integrate(world, pieces)
        world.step(u, h - done)
        return late

    def _brake_silent(self, k: int, world: World, u: np.ndarray) -> None:
        """Robots with no command for ``hold_frames`` frames brake to rest this frame."""
        silent = np.flatnonzero(world.active & (self.applied < k - self.hold_frames))
        silent = silent[silent < u.shape[0]]
        if silent.shape[0] == 0 or k <= self.hold_frames:
            return
        u[silent] = brake(world.v[silent], world.scenario.dynamics.max_accel, self.h)
        self._braked[silent] += 1

    @property
    def braked_frames(self) -> list[int]:
        """Per robot: frames braked to rest for want of a fresh command."""
        return [int(b) for b in self._braked]


def _integrate(world: World, pieces: list[tuple[np.ndarray, float]]) -> None:
    """Step ``world`` through ``pieces`` ((commands, seconds), in order), and forget them."""
    for u, seconds in pieces:
        world.step(u, seconds)
    pieces.clear()


def brake(v: np.ndarray, max_accel: float, h: float) -> np.ndarray:
    """The acceleration that brings velocities ``v`` to rest within one frame, capped.

    Parameters
    ----------
    v : (M, 2) [m/s, world]
    max_accel : float [m/s²]
        ``dynamics.max_accel``.
    h : float [s]

    Returns
    -------
    (M, 2) [m/s², world]
        ``-v / h``, scaled down to norm ``max_accel`` where it is larger.
    """
    a = -np.asarray(v, dtype=np.float64) / h
    norm = np.linalg.norm(a, axis=1, keepdims=True)
    return np.asarray(a * np.minimum(1.0, max_accel / np.maximum(norm, 1e-12)), dtype=np.float64)


def make_clock(
    mode: str,
    cmds: Commands,
    *,
    n: int,
    frames: int,
    h: float,
    deadline_s: float,
    poll_lost: Callable[[int], None],
    live: set[int],
    time: TimeSource,
    hold_s: float,
) -> Lockstep | Realtime:
    """The clock a scenario's ``clock.mode`` names ("lockstep" or "realtime")."""
    if mode == "realtime":
        return Realtime(cmds, n, frames, h, deadline_s, time.now(), time, hold_s)
    return Lockstep(cmds, h, deadline_s, poll_lost, live, time)

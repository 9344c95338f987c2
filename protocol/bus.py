"""The Bus: the one transport interface the shells talk to.

Two implementations: :class:`protocol.memory_bus.MemoryBus` (one process, for unit tests
and ``--transport memory``) and :class:`protocol.zenoh_bus.ZenohBus` (the network). The
core (sim and agent shells, tap) takes a Bus as an argument and never knows which.

Delivery into asyncio goes through :class:`Inbox`: a bounded deque filled from any thread,
with one loop wake-up per burst rather than per sample (docs/design.md, "Zenoh facts":
10x the throughput of one ``call_soon_threadsafe`` per sample). A full inbox drops its
oldest item and counts it: nothing is lost silently.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import threading
from abc import ABC, abstractmethod
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass
from typing import Generic, TypeVar

import msgspec

__all__ = [
    "Bus",
    "BusError",
    "Inbox",
    "LivelinessEvent",
    "Request",
    "Sample",
    "Subscription",
    "Token",
]

T = TypeVar("T")


class BusError(RuntimeError):
    """A transport failure, translated at the boundary (the backend's error is the cause)."""


class Sample(msgspec.Struct, frozen=True, gc=False):
    """One message as it came off the bus.

    A struct, not a dataclass: a zenoh callback makes one per message while it holds the
    GIL, and a frozen dataclass took 1.0 µs to make against 0.08 µs
    (docs/performance.md, "Transport: what the Python work per message is"). ``gc=False``:
    its fields are a str, bytes and a float, which make no cycles.
    """

    key: str
    payload: bytes
    #: when this process got it [s, ``time.monotonic()``; 0.0: not stamped]: a duration
    #: measured from here counts the hop into asyncio (:class:`Inbox`)
    received: float = 0.0


@dataclass(frozen=True, slots=True)
class LivelinessEvent:
    """A liveliness token appeared (``alive``) or went away."""

    key: str
    alive: bool


@dataclass(frozen=True, slots=True)
class Request:
    """A request (a zenoh query with a payload) to a served key; answer it with ``reply``.

    ``reply`` may be called once, from the event loop, after the request was handled: the
    requester's acknowledgement means "consumed", not merely "arrived".
    """

    key: str
    payload: bytes
    reply: Callable[[bytes], None]


class Inbox(Generic[T]):
    """A bounded, thread-safe queue that wakes an asyncio loop once per burst.

    ``push`` may be called from any thread (a zenoh callback) or from the loop itself.
    """

    def __init__(self, loop: asyncio.AbstractEventLoop, capacity: int = 65536) -> None:
        self._loop = loop
        self._items: collections.deque[T] = collections.deque()
        self._capacity = capacity
        self._event = asyncio.Event()
        self._wake_pending = False
        self._lock = threading.Lock()
        self._closed = False
        #: items dropped because the consumer fell ``capacity`` behind
        self.overflowed = 0

    def push(self, item: T) -> None:
        with self._lock:
            if self._closed:
                return
            if len(self._items) >= self._capacity:
                self._items.popleft()
                self.overflowed += 1
            self._items.append(item)
            if self._wake_pending:
                return
            self._wake_pending = True
        try:
            running = asyncio.get_running_loop()
        except RuntimeError:
            running = None
        if running is self._loop:
            self._wake()
        else:
            # A late callback after the loop closed has nobody to wake.
            with contextlib.suppress(RuntimeError):
                self._loop.call_soon_threadsafe(self._wake)

    def _wake(self) -> None:
        with self._lock:
            self._wake_pending = False
        self._event.set()

    def close(self) -> None:
        """Stop accepting items and release a waiting consumer."""
        with self._lock:
            self._closed = True
        with contextlib.suppress(RuntimeError):
            self._loop.call_soon_threadsafe(self._event.set)

    @property
    def closed(self) -> bool:
        return self._closed

    def drain(self) -> list[T]:
        """Everything queued now, oldest first (never blocks)."""
        out: list[T] = []
        pop = self._items.popleft
        try:
            while True:
                out.append(pop())
        except IndexError:
            return out

    async def get_batch(self) -> list[T]:
        """Wait until something is queued (or the inbox is closed) and return it all."""
        while True:
            batch = self.drain()
            if batch or self._closed:
                return batch
            self._event.clear()
            batch = self.drain()
            if batch:
                return batch
            await self._event.wait()


class Subscription(Generic[T]):
    """An async iterator over what arrives on one or more key expressions, in order."""

    def __init__(self, inbox: Inbox[T], on_close: Callable[[], None] | None = None) -> None:
        self._inbox = inbox
        self._on_close = on_close
        self._pending: collections.deque[T] = collections.deque()

    @property
    def overflowed(self) -> int:
        """Items lost because this subscriber fell behind its capacity."""
        return self._inbox.overflowed

    def __aiter__(self) -> AsyncIterator[T]:
        return self

    async def __anext__(self) -> T:
        if not self._pending:
            batch = await self._inbox.get_batch()
            if not batch:
                raise StopAsyncIteration
            self._pending.extend(batch)
        return self._pending.popleft()

    def poll(self) -> list[T]:
        """Whatever has arrived, without waiting (possibly nothing)."""
        out = list(self._pending)
        self._pending.clear()
        out.extend(self._inbox.drain())
        return out

    async def batch(self) -> list[T]:
        """The next burst of items (empty once closed): one wake-up, many messages."""
        if self._pending:
            out = list(self._pending)
            self._pending.clear()
            out.extend(self._inbox.drain())
            return out
        return await self._inbox.get_batch()

    def close(self) -> None:
        """Stop delivery and undeclare the backend's subscriber. Safe to call twice."""
        self._inbox.close()
        if self._on_close is not None:
            on_close, self._on_close = self._on_close, None
            on_close()


class Token(ABC):
    """A liveliness token; undeclared explicitly or when its bus closes."""

    @abstractmethod
    def undeclare(self) -> None: ...


class Bus(ABC):
    """Publish bytes on keys, subscribe to key expressions, hold liveliness tokens."""

    @abstractmethod
    def publish(self, key: str, payload: bytes, *, batched: bool = False) -> None:
        """Send ``payload`` on ``key``. Never blocks the loop for long.

        ``batched``: the backend may carry it in one network batch with other messages
        that travel the same link at the same moment (a frame's sensor frames leaving the
        sim, the robots' commands converging on it) instead of sending it on its own at
        once; the order on each key is kept either way.
        """

    @abstractmethod
    def subscribe(self, *exprs: str, capacity: int = 65536) -> Subscription[Sample]:
        """One ordered stream of everything matching any of ``exprs``.

        Must be called from inside the running event loop.
        """

    @abstractmethod
    def declare_token(self, key: str) -> Token:
        """Announce that this participant is alive under ``key``."""

    @abstractmethod
    def watch_liveliness(self, expr: str) -> Subscription[LivelinessEvent]:
        """Tokens matching ``expr``: the ones alive now first, then appear/disappear events."""

    @abstractmethod
    async def alive_tokens(self, expr: str, timeout: float = 2.0) -> list[str]:
        """The keys of the liveliness tokens matching ``expr`` alive now (a query).

        Used before declaring a token, to refuse a second participant with the same id.
        """

    @abstractmethod
    def serve(self, expr: str) -> Subscription[Request]:
        """Requests sent to keys matching ``expr``, in arrival order (a queryable)."""

    @abstractmethod
    async def request(self, key: str, payload: bytes, timeout: float) -> list[bytes]:
        """Send ``payload`` to whoever serves ``key``; their replies (none if nobody
        answered within ``timeout`` [s]). An acknowledged put."""

    @abstractmethod
    async def close(self) -> None:
        """Undeclare everything and release the transport. Safe to call twice."""

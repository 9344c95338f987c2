"""An in-process bus: a test double that is product code (``--transport memory``).

All participants of one :class:`MemoryHub` share an event loop. Delivery is immediate and
in publication order, with the same key-expression semantics as zenoh
(:func:`protocol.keys.intersects`), so the shells behave as they do over the network.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from protocol.bus import (
    Bus,
    BusError,
    Inbox,
    LivelinessEvent,
    Request,
    Sample,
    Subscription,
    Token,
)
from protocol.keys import intersects

__all__ = ["MemoryBus", "MemoryHub"]


@dataclass
class _Route:
    exprs: tuple[str, ...]
    inbox: Inbox[Sample]


@dataclass
class _Watch:
    expr: str
    inbox: Inbox[LivelinessEvent]


@dataclass
class _Server:
    expr: str
    inbox: Inbox[Request]


@dataclass
class MemoryHub:
    """The shared medium: routes, tokens, and per-key traffic counters."""

    routes: list[_Route] = field(default_factory=list)
    watches: list[_Watch] = field(default_factory=list)
    tokens: dict[str, int] = field(default_factory=dict)
    servers: list[_Server] = field(default_factory=list)
    #: concrete key -> the routes it reaches; cleared whenever the routes change
    _fanout: dict[str, list[_Route]] = field(default_factory=dict)

    def add_route(self, route: _Route) -> None:
        self.routes.append(route)
        self._fanout.clear()

    def remove_route(self, route: _Route) -> None:
        if route in self.routes:
            self.routes.remove(route)
            self._fanout.clear()

    def fanout(self, key: str) -> list[_Route]:
        """The routes a publication on ``key`` reaches (matched once per key)."""
        routes = self._fanout.get(key)
        if routes is None:
            routes = [r for r in self.routes if any(intersects(e, key) for e in r.exprs)]
            self._fanout[key] = routes
        return routes

    def bus(self) -> MemoryBus:
        """A new participant."""
        return MemoryBus(self)

    def _set_token(self, key: str, delta: int) -> None:
        before = self.tokens.get(key, 0)
        after = before + delta
        if after:
            self.tokens[key] = after
        else:
            self.tokens.pop(key, None)
        if (before == 0) != (after == 0):
            for w in list(self.watches):
                if intersects(w.expr, key):
                    w.inbox.push(LivelinessEvent(key, after > 0))


class _MemoryToken(Token):
    def __init__(self, bus: MemoryBus, key: str) -> None:
        self._bus, self._key, self._live = bus, key, True

    def undeclare(self) -> None:
        if self._live:
            self._live = False
            self._bus._tokens.discard(self)
            self._bus._hub._set_token(self._key, -1)


class MemoryBus(Bus):
    """One participant on a :class:`MemoryHub`."""

    def __init__(self, hub: MemoryHub) -> None:
        self._hub = hub
        self._routes: list[_Route] = []
        self._watches: list[_Watch] = []
        self._tokens: set[_MemoryToken] = set()
        self._servers: list[_Server] = []
        self._closed = False

    def _check(self) -> None:
        if self._closed:
            raise BusError("bus is closed")

    def publish(self, key: str, payload: bytes, *, batched: bool = False) -> None:
        self._check()  # every sample is delivered at once, batched or not
        sample = Sample(key, bytes(payload), time.monotonic())  # delivered now
        for r in self._hub.fanout(key):
            r.inbox.push(sample)

    def subscribe(self, *exprs: str, capacity: int = 65536) -> Subscription[Sample]:
        self._check()
        route = _Route(exprs, Inbox(asyncio.get_running_loop(), capacity))
        self._hub.add_route(route)
        self._routes.append(route)
        return Subscription(route.inbox, lambda: self._hub.remove_route(route))

    def declare_token(self, key: str) -> Token:
        self._check()
        tok = _MemoryToken(self, key)
        self._tokens.add(tok)
        self._hub._set_token(key, +1)
        return tok

    def watch_liveliness(self, expr: str) -> Subscription[LivelinessEvent]:
        self._check()
        watch = _Watch(expr, Inbox(asyncio.get_running_loop()))
        for key in sorted(self._hub.tokens):
            if intersects(expr, key):
                watch.inbox.push(LivelinessEvent(key, True))
        self._hub.watches.append(watch)
        self._watches.append(watch)

        def undeclare() -> None:
            if watch in self._hub.watches:
                self._hub.watches.remove(watch)

        return Subscription(watch.inbox, undeclare)

    async def alive_tokens(self, expr: str, timeout: float = 2.0) -> list[str]:
        self._check()
        return [k for k in sorted(self._hub.tokens) if intersects(expr, k)]

    def serve(self, expr: str) -> Subscription[Request]:
        self._check()
        server = _Server(expr, Inbox(asyncio.get_running_loop()))
        self._hub.servers.append(server)
        self._servers.append(server)

        def undeclare() -> None:
            if server in self._hub.servers:
                self._hub.servers.remove(server)

        return Subscription(server.inbox, undeclare)

    async def request(self, key: str, payload: bytes, timeout: float) -> list[bytes]:
        self._check()
        loop = asyncio.get_running_loop()
        answers: list[asyncio.Future[bytes]] = []
        for server in self._hub.servers:
            if intersects(server.expr, key) and not server.inbox.closed:
                fut: asyncio.Future[bytes] = loop.create_future()
                answers.append(fut)
                server.inbox.push(Request(key, bytes(payload), _resolver(fut)))
        if not answers:
            return []
        done, pending = await asyncio.wait(answers, timeout=timeout)
        for fut in pending:
            fut.cancel()
        return [f.result() for f in answers if f in done]

    async def close(self) -> None:
        if self._closed:
            return
        for server in self._servers:
            server.inbox.close()
            if server in self._hub.servers:
                self._hub.servers.remove(server)
        for tok in list(self._tokens):
            tok.undeclare()
        for r in self._routes:
            r.inbox.close()
            self._hub.remove_route(r)
        for w in self._watches:
            w.inbox.close()
            if w in self._hub.watches:
                self._hub.watches.remove(w)
        self._closed = True


def _resolver(fut: asyncio.Future[bytes]) -> Callable[[bytes], None]:
    def reply(payload: bytes) -> None:
        if not fut.done():
            fut.set_result(bytes(payload))

    return reply

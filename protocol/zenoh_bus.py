"""The zenoh bus: the only module of the project that imports zenoh.

Facts it relies on (docs/design.md, "Zenoh facts"; measured here): no asyncio API, so
callbacks (on zenoh's threads) push into an :class:`~protocol.bus.Inbox` that wakes the
loop once per burst; ``open`` goes to a daemon thread and ``close`` to a worker thread;
never call zenoh from a zenoh callback; a session never closed hangs the process at exit,
so every owner closes it in ``finally``; multicast scouting is off and endpoints are
explicit.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import socket
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import zenoh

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

__all__ = ["CLOSE_LINGER_S", "LEASE_MS", "RECONNECT", "ZenohBus", "free_endpoint", "make_config"]

#: [s] how long close() waits after the last publish before tearing the session down
CLOSE_LINGER_S = 0.1
#: [ms] transport lease of every session we open (zenoh's default: 10000). A frozen
#: process (SIGSTOP, a hung host) keeps its TCP connection open, so only the lease ends
#: its liveliness tokens, the lease after the last message it sent: measured, with 2000
#: an idle process was dropped 1.5 s after its freeze and a busy agent 1.95 s after; with
#: 1500 a busy agent 1.44-1.55 s after; with the default, 9.5 s. It is the frozen side's
#: own lease that counts. Keep-alives go every lease/4. A ``--zenoh-config`` file that
#: sets ``transport.link.tx.lease`` keeps its value.
LEASE_MS = 1500
_ZENOH_DEFAULT_LEASE_MS = 10000
#: how a client retries its router once it has lost it (zenoh's default: 1 s, doubling to
#: 4 s). Measured on a restarted router: its token back 2.2 s after the router listened
#: again with the default, 0.65 s with this.
RECONNECT = {"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2}
#: zenoh's implicit shared memory: payloads over 3 KiB (a lidar carrier's sensor frame, a
#: frame with many ranges) copied into a 16 MiB pool of the publisher's, which every process
#: that receives one maps. Off, unless a ``--zenoh-config`` file sets it other than zenoh's
#: defaults (below): each frame goes to one agent through the router, and the mapped pool
#: showed as +16-19 MB in the RSS of the agents that received such frames (at 30 robots the
#: leader's process 77 MB, the others 58 MB; with it off all 58-59 MB, the same results).
_SHM_OPTIMISATION = "transport/shared_memory/transport_optimization"
_ZENOH_DEFAULT_SHM_OPTIMISATION = {
    "enabled": True,
    "pool_size": 16777216,
    "message_size_threshold": 3072,
    "messages": ["put", "query", "reply"],
}
#: config entries that name files; relative ones are resolved against the config's folder
_PATH_KEYS = (
    "transport/auth/usrpwd/dictionary_file",
    *(
        f"transport/link/tls/{k}"
        for k in (
            "root_ca_certificate",
            "listen_certificate",
            "listen_private_key",
            "connect_certificate",
            "connect_private_key",
        )
    ),
)


def free_endpoint(host: str = "127.0.0.1") -> str:
    """A ``tcp/host:port`` endpoint on a port that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        port = s.getsockname()[1]
    return f"tcp/{host}:{port}"


def make_config(
    mode: str = "client",
    connect: Sequence[str] = (),
    listen: Sequence[str] = (),
    extra: dict[str, Any] | None = None,
    config_file: str | Path | None = None,
    root: str | Path | None = None,
) -> Any:
    """A zenoh Config: explicit endpoints, multicast scouting off.

    ``config_file`` (json5; credentials, TLS, access control) is the base; relative file
    paths in it are resolved against ``root`` (default: the file's directory). ``mode``,
    scouting and the endpoints given here override it; ``extra`` maps config paths
    (``"transport/link/tx/lease"``) to JSON values.
    """
    if mode not in ("client", "peer", "router"):
        raise BusError(f"zenoh mode must be client, peer or router, not {mode!r}")
    conf = zenoh.Config() if config_file is None else _load_config(Path(config_file), root)
    settings: list[tuple[str, Any]] = [("mode", mode), ("scouting/multicast/enabled", False)]
    if json.loads(conf.get_json("transport/link/tx/lease")) == _ZENOH_DEFAULT_LEASE_MS:
        settings.append(("transport/link/tx/lease", LEASE_MS))
    if json.loads(conf.get_json(_SHM_OPTIMISATION)) == _ZENOH_DEFAULT_SHM_OPTIMISATION:
        settings.append((_SHM_OPTIMISATION + "/enabled", False))
    if connect:
        # Wait for the router rather than fail at once if it is a moment late.
        settings += [("connect/endpoints", list(connect)), ("connect/timeout_ms", 10000)]
        if json.loads(conf.get_json("connect/retry")) is None:
            settings.append(("connect/retry", RECONNECT))
    if listen:
        settings.append(("listen/endpoints", list(listen)))
    settings += list((extra or {}).items())
    for path, value in settings:
        try:
            conf.insert_json5(path, json.dumps(value))
        except zenoh.ZError as exc:  # e.g. a malformed endpoint
            raise BusError(f"bad zenoh setting {path} = {json.dumps(value)}: {exc}") from exc
    return conf


def _load_config(path: Path, root: str | Path | None) -> Any:
    try:
        conf = zenoh.Config.from_file(str(path))
    except (zenoh.ZError, OSError, ValueError) as exc:
        raise BusError(f"cannot read zenoh config {path}: {exc}") from exc
    base = Path(root) if root is not None else path.parent
    for key in _PATH_KEYS:
        value = json.loads(conf.get_json(key))
        if isinstance(value, str) and not Path(value).is_absolute():
            conf.insert_json5(key, json.dumps(str((base / value).resolve())))
    return conf


def _close_quietly(session: Any) -> None:
    if session is not None:
        # A close timeout while a queue drains: the process exits anyway.
        with contextlib.suppress(zenoh.ZError):
            session.close()


class _ZenohToken(Token):
    def __init__(self, token: Any) -> None:
        self._token: Any = token

    def undeclare(self) -> None:
        tok, self._token = self._token, None
        if tok is not None:
            with contextlib.suppress(zenoh.ZError):
                tok.undeclare()


class ZenohBus(Bus):
    """A Bus over one zenoh session. Create it with :meth:`open`."""

    def __init__(self, session: Any, loop: asyncio.AbstractEventLoop) -> None:
        self._session = session
        self._loop = loop
        self._publishers: dict[tuple[str, bool], Any] = {}  #: by (key, batched)
        self._subscribers: list[Any] = []
        self._tokens: list[_ZenohToken] = []
        self._inboxes: list[Inbox[Any]] = []
        self._closed = False
        self._last_put = -float("inf")

    @classmethod
    async def open(
        cls,
        mode: str = "client",
        connect: Sequence[str] = (),
        listen: Sequence[str] = (),
        extra: dict[str, Any] | None = None,
        config_file: str | Path | None = None,
        root: str | Path | None = None,
    ) -> ZenohBus:
        """Open a session (in a daemon thread: it may take a while).

        ``config_file``, ``root``: see :func:`make_config` (credentials, TLS, ACL).

        Cancelled while the thread is still opening (Ctrl-C, the parent gone), the open
        returns at once and the session the thread gets is closed, by the thread itself or
        here: a session never closed hangs the exit.
        """
        conf = make_config(mode, connect, listen, extra, config_file, root)
        lock = threading.Lock()
        abandoned = False
        loop = asyncio.get_running_loop()
        fut: asyncio.Future[Any] = loop.create_future()

        def settle(session: Any, exc: BaseException | None) -> None:
            if fut.cancelled():  # between the thread's hand-over and this turn
                _close_quietly(session)
            elif exc is not None:
                fut.set_exception(exc)
            else:
                fut.set_result(session)

        def open_session() -> None:
            nonlocal abandoned
            session: Any
            try:
                session, exc = zenoh.open(conf), None
            except BaseException as error:  # a Rust panic is one: the future must settle
                session, exc = None, error
            with lock:
                if not abandoned:
                    with contextlib.suppress(RuntimeError):  # the loop closed meanwhile
                        loop.call_soon_threadsafe(settle, session, exc)
                        return
                abandoned = True
            _close_quietly(session)

        # A daemon thread, not the loop's executor: an open that waits for a router
        # (connect/timeout_ms) must not hold the process's exit after Ctrl-C or its
        # parent's death; the executor's threads are joined at exit (8.5 s measured).
        threading.Thread(target=open_session, name="zenoh-open", daemon=True).start()
        try:
            session = await fut
        except zenoh.ZError as exc:
            where = ", ".join(connect or listen) or "default endpoints"
            hint = ""
            if connect:
                # A secured router refuses a bad password the same way: no session, timeout.
                hint = " (is the router up, and are this process's credentials right?)"
            raise BusError(f"cannot open a zenoh {mode} session on {where}{hint}: {exc}") from exc
        except asyncio.CancelledError:
            with lock:  # the thread closes what it opens from now on
                abandoned = True
            if fut.done() and not fut.cancelled() and fut.exception() is None:
                _close_quietly(fut.result())  # opened in the loop turn of the cancel
            raise
        return cls(session, loop)

    def _check(self) -> None:
        if self._closed:
            raise BusError("bus is closed")

    def publish(self, key: str, payload: bytes, *, batched: bool = False) -> None:
        self._check()
        pub = self._publishers.get((key, batched))
        try:
            if pub is None:
                # BLOCK: lockstep must not lose a frame; on loopback queues never fill.
                # express: each message its own network batch, at once. Batched, zenoh
                # joins messages only while the link is busy, holding a message 1 ms at most
                # (transport/link/tx/queue/batching).
                pub = self._session.declare_publisher(
                    key, congestion_control=zenoh.CongestionControl.BLOCK, express=not batched
                )
                self._publishers[key, batched] = pub
            pub.put(payload)
            self._last_put = time.monotonic()
        except zenoh.ZError as exc:
            raise BusError(f"publish on {key} failed: {exc}") from exc

    def _inbox(self, capacity: int) -> Inbox[Any]:
        inbox: Inbox[Any] = Inbox(self._loop, capacity)
        self._inboxes.append(inbox)
        return inbox

    def subscribe(self, *exprs: str, capacity: int = 65536) -> Subscription[Sample]:
        self._check()
        inbox: Inbox[Sample] = self._inbox(capacity)

        def on_sample(sample: Any) -> None:
            inbox.push(Sample(str(sample.key_expr), sample.payload.to_bytes(), time.monotonic()))

        subs = []
        try:
            for e in exprs:
                subs.append(self._session.declare_subscriber(e, on_sample))
        except zenoh.ZError as exc:
            raise BusError(f"subscribe to {exprs} failed: {exc}") from exc
        self._subscribers.extend(subs)

        def undeclare() -> None:
            for s in subs:
                self._undeclare(s)

        return Subscription(inbox, undeclare)

    def _undeclare(self, sub: Any) -> None:
        if sub in self._subscribers:
            self._subscribers.remove(sub)
            with contextlib.suppress(zenoh.ZError):
                sub.undeclare()

    def declare_token(self, key: str) -> Token:
        self._check()
        try:
            tok = _ZenohToken(self._session.liveliness().declare_token(key))
        except zenoh.ZError as exc:
            raise BusError(f"liveliness token {key} failed: {exc}") from exc
        self._tokens.append(tok)
        return tok

    def watch_liveliness(self, expr: str) -> Subscription[LivelinessEvent]:
        self._check()
        inbox: Inbox[LivelinessEvent] = self._inbox(4096)

        def on_sample(sample: Any) -> None:
            alive = sample.kind == zenoh.SampleKind.PUT
            inbox.push(LivelinessEvent(str(sample.key_expr), alive))

        try:
            sub = self._session.liveliness().declare_subscriber(expr, on_sample, history=True)
        except zenoh.ZError as exc:
            raise BusError(f"liveliness subscription {expr} failed: {exc}") from exc
        self._subscribers.append(sub)
        return Subscription(inbox, lambda: self._undeclare(sub))

    async def alive_tokens(self, expr: str, timeout: float = 2.0) -> list[str]:
        self._check()
        session = self._session

        def query() -> list[str]:
            return [
                str(r.ok.key_expr)
                for r in session.liveliness().get(expr, timeout=timeout)
                if r.ok is not None
            ]

        try:
            return await asyncio.to_thread(query)
        except zenoh.ZError as exc:
            raise BusError(f"liveliness query {expr} failed: {exc}") from exc

    def serve(self, expr: str) -> Subscription[Request]:
        self._check()
        inbox: Inbox[Request] = self._inbox(4096)

        def on_query(query: Any) -> None:
            payload = query.payload.to_bytes() if query.payload is not None else b""

            def reply(data: bytes) -> None:
                # The query is finalised (the requester's get completes) once dropped.
                with contextlib.suppress(zenoh.ZError):
                    query.reply(query.key_expr, data)
                    query.drop()

            inbox.push(Request(str(query.key_expr), payload, reply))

        try:
            queryable = self._session.declare_queryable(expr, on_query)
        except zenoh.ZError as exc:
            raise BusError(f"queryable {expr} failed: {exc}") from exc
        self._subscribers.append(queryable)
        return Subscription(inbox, lambda: self._undeclare(queryable))

    async def request(self, key: str, payload: bytes, timeout: float) -> list[bytes]:
        self._check()
        session = self._session

        def query() -> list[bytes]:
            replies = session.get(
                key, payload=payload, timeout=timeout, target=zenoh.QueryTarget.ALL
            )
            return [r.ok.payload.to_bytes() for r in replies if r.ok is not None]

        try:
            return await asyncio.to_thread(query)
        except zenoh.ZError as exc:
            raise BusError(f"request to {key} failed: {exc}") from exc

    async def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        # put() only queues, and a close right after a burst of puts lost part of it
        # (docs/design.md, "Zenoh facts"). What must arrive is acknowledged instead
        # (protocol.handshake.deliver); this moment to drain is for the rest.
        linger = CLOSE_LINGER_S - (time.monotonic() - self._last_put)
        if linger > 0:
            await asyncio.sleep(linger)
        for inbox in self._inboxes:
            inbox.close()
        for tok in self._tokens:
            tok.undeclare()
        session, self._session = self._session, None
        subs, self._subscribers = self._subscribers, []
        pubs, self._publishers = list(self._publishers.values()), {}

        def shutdown() -> None:
            for s in subs + pubs:
                with contextlib.suppress(zenoh.ZError):
                    s.undeclare()
            _close_quietly(session)

        await asyncio.to_thread(shutdown)

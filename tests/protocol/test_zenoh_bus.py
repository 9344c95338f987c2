"""The zenoh bus against a real zenoh router (in this process, loopback)."""

import asyncio
import threading
from collections.abc import AsyncIterator

import pytest
import pytest_asyncio
import zenoh

from protocol.bus import BusError, LivelinessEvent
from protocol.zenoh_bus import ZenohBus, free_endpoint, make_config


@pytest_asyncio.fixture
async def router() -> AsyncIterator[str]:
    ep = free_endpoint()
    bus = await ZenohBus.open("router", listen=[ep])
    try:
        yield ep
    finally:
        await bus.close()


async def _events(watch, count: int) -> list[LivelinessEvent]:  # type: ignore[no-untyped-def]
    got: list[LivelinessEvent] = []
    while len(got) < count:
        got += await asyncio.wait_for(watch.batch(), 5.0)
    return got


@pytest.mark.asyncio
async def test_publish_subscribe_in_order_across_sessions(router: str) -> None:
    a = await ZenohBus.open("client", connect=[router])
    b = await ZenohBus.open("client", connect=[router])
    try:
        sub = a.subscribe("t/*/x", "t/clock")
        # As the agents do: a token declared after the subscriber tells the publisher
        # that the router knows the subscriber.
        a.declare_token("t/ready")
        await _events(b.watch_liveliness("t/ready"), 1)
        for i in range(200):
            b.publish(f"t/{i % 3}/x", i.to_bytes(2, "big"))
            if i % 50 == 0:
                b.publish("t/clock", b"c")
        got: list[bytes] = []
        while len(got) < 204:
            got += [s.payload for s in await asyncio.wait_for(sub.batch(), 5.0)]
        data = [int.from_bytes(p, "big") for p in got if p != b"c"]
        assert data == list(range(200))
        assert got.count(b"c") == 4
        assert sub.overflowed == 0
    finally:
        await a.close()
        await b.close()


@pytest.mark.asyncio
async def test_batched_messages_go_without_express_and_the_rest_with(router: str) -> None:
    # What the wire says: zenoh's express flag, as a plain zenoh subscriber receives it.
    seen: list[tuple[str, bytes, bool]] = []

    def on_sample(s: zenoh.Sample) -> None:
        seen.append((str(s.key_expr), s.payload.to_bytes(), s.express))

    raw = await asyncio.to_thread(zenoh.open, make_config("client", connect=[router]))
    bus = await ZenohBus.open("client", connect=[router])
    try:
        sub = raw.declare_subscriber("t/*", on_sample)
        token = raw.liveliness().declare_token("t/ready")
        await _events(bus.watch_liveliness("t/ready"), 1)
        for i in range(3):
            bus.publish("t/batched", b"b%d" % i, batched=True)
            bus.publish("t/once", b"o%d" % i)
        async with asyncio.timeout(5.0):
            while len(seen) < 6:
                await asyncio.sleep(0.01)
        for key, flag, tag in (("t/batched", False, b"b"), ("t/once", True, b"o")):
            assert [(p, e) for k, p, e in seen if k == key] == [
                (tag + b"%d" % i, flag) for i in range(3)
            ]
        token.undeclare()
        sub.undeclare()
    finally:
        await bus.close()
        await asyncio.to_thread(raw.close)


@pytest.mark.asyncio
async def test_liveliness_appears_and_disappears(router: str) -> None:
    watcher = await ZenohBus.open("client", connect=[router])
    owner = await ZenohBus.open("client", connect=[router])
    try:
        owner.declare_token("t/robot/1/alive")
        watch = watcher.watch_liveliness("t/robot/*/alive")
        assert await _events(watch, 1) == [LivelinessEvent("t/robot/1/alive", True)]
        await owner.close()
        assert await _events(watch, 1) == [LivelinessEvent("t/robot/1/alive", False)]
    finally:
        await owner.close()
        await watcher.close()


@pytest.mark.asyncio
async def test_errors_are_translated_at_the_boundary() -> None:
    with pytest.raises(BusError, match="zenoh mode"):
        await ZenohBus.open("satellite")
    bus = await ZenohBus.open("peer", listen=[free_endpoint()])
    await bus.close()
    await bus.close()  # twice is fine
    with pytest.raises(BusError, match="closed"):
        bus.publish("k", b"")


class _SlowOpen:
    """``zenoh.open`` that returns a fake session once released: an open waiting for its
    router, under the test's control."""

    def __init__(self) -> None:
        self.release = threading.Event()
        self.started = threading.Event()
        self.closed = threading.Event()

    def __call__(self, conf: object) -> object:
        self.started.set()
        self.release.wait(10.0)  # a hang guard
        slow = self

        class Session:
            def close(self) -> None:
                slow.closed.set()

        return Session()


async def _start_opening(
    slow: _SlowOpen, monkeypatch: pytest.MonkeyPatch
) -> tuple[asyncio.Task[ZenohBus], threading.Thread]:
    """An open of a client session under way in its thread, inside ``slow``."""
    monkeypatch.setattr(zenoh, "open", slow)
    opening = asyncio.create_task(ZenohBus.open("client", connect=[free_endpoint()]))
    while not slow.started.is_set():
        await asyncio.sleep(0.001)
    (thread,) = [t for t in threading.enumerate() if t.name == "zenoh-open"]
    return opening, thread


@pytest.mark.asyncio
async def test_a_cancelled_open_returns_at_once_and_closes_the_session_it_gets_later(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # Ctrl-C while a client waited for a router that is not up (connect/timeout_ms) took
    # 8.5 s: the open's thread was the loop's executor's, which the exit joins. The thread
    # is a daemon now, and a session it gets after the cancel is closed, by the thread.
    slow = _SlowOpen()
    opening, thread = await _start_opening(slow, monkeypatch)
    opening.cancel()
    with pytest.raises(asyncio.CancelledError):
        await opening
    assert thread.daemon  # not joined at exit
    slow.release.set()
    thread.join(10.0)
    assert slow.closed.is_set()


@pytest.mark.asyncio
async def test_a_session_handed_over_as_the_open_is_cancelled_is_closed(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    slow = _SlowOpen()
    opening, thread = await _start_opening(slow, monkeypatch)
    slow.release.set()
    thread.join(10.0)  # blocking the loop: the hand-over is queued, not yet run
    opening.cancel()
    with pytest.raises(asyncio.CancelledError):
        await opening
    assert slow.closed.is_set()  # by the hand-over, in the loop turn after the cancel

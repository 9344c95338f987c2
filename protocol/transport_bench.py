"""How close the protocol layer comes to raw zenoh: throughput and round trip, one run.

``swarm bench transport`` calls :func:`measure`. It opens a zenoh router in this process
and starts one child process (``python -m protocol.transport_bench``, a client of that
router) per phase; every message is a real encoded :class:`~protocol.messages.StateBroadcast`
(the message the agents send), so both paths move the same bytes:

This process's session is the router in every phase (the child is its client), so both
paths cross the same topology.

- ``raw``: a zenoh publisher puts the bytes, a zenoh callback subscriber in the child
  counts them (no decoding, no asyncio);
- ``protocol``: :func:`~protocol.codec.encode` + :meth:`ZenohBus.publish` on an asyncio
  loop, and in the child :class:`ZenohBus` + :class:`~protocol.codec.TypedSubscription`
  (decode and validate) delivered into asyncio, the agents' receive path;
- round trip: the child echoes every message back (raw: a channel subscriber and a
  publisher on a thread; protocol: decode, re-encode, publish on the loop); the parent
  times ping → echo one message at a time.

Throughput is counted at the receiver, from its first to its last message. This module
and :mod:`protocol.zenoh_bus` are the only ones that import zenoh.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import statistics
import subprocess
import sys
import threading
import time
from typing import Annotated, Any, NamedTuple

import msgspec
import zenoh
from msgspec import Meta

from protocol.codec import TypedSubscription, encode
from protocol.exitcode import exit_on_interrupt
from protocol.messages import StateBroadcast
from protocol.runtime import single_thread_blas
from protocol.zenoh_bus import ZenohBus, free_endpoint, make_config

__all__ = [
    "Arrival",
    "ArrivalLog",
    "TransportReport",
    "TransportRuns",
    "measure",
    "sample_payload",
    "sample_state",
]

_PREFIX = "swarm/v1/transport-bench"
_DATA, _ECHO, _DONE, _READY = (f"{_PREFIX}/{k}" for k in ("data", "echo", "done", "ready"))


def sample_state(seq: int = 1) -> StateBroadcast:
    """A typical state broadcast (what an agent sends)."""
    return StateBroadcast(
        robot=17,
        seq=seq,
        frame=1234,
        t=123.4,
        x_bar=(0.0123, -0.0456),
        v_bar=(0.00789, 0.00123),
        sigma_x=0.0311,
        mode="consensus",
        reason="threshold",
        heading=0.5,
    )


def sample_payload(seq: int = 1) -> bytes:
    """The wire bytes of :func:`sample_state`."""
    return encode(sample_state(seq))


def _close(session: Any) -> None:
    session.close()


# --------------------------------------------------------------------------- child side


def _child_raw(endpoint: str, count: int, echo: bool) -> None:
    session = zenoh.open(make_config("client", connect=[endpoint]))
    try:
        done = threading.Event()
        times: list[float] = []
        if echo:
            pub = session.declare_publisher(_ECHO, congestion_control=zenoh.CongestionControl.BLOCK)
            sub = session.declare_subscriber(_DATA, zenoh.handlers.FifoChannel(1024))
            session.put(_READY, b"1")
            for _ in range(count):
                pub.put(sub.recv().payload.to_bytes())
        else:

            def on_sample(sample: Any) -> None:
                times.append(time.perf_counter())
                if len(times) >= count:
                    done.set()

            session.declare_subscriber(_DATA, on_sample)
            session.put(_READY, b"1")
            done.wait(120.0)
            rate = (len(times) - 1) / (times[-1] - times[0]) if len(times) > 1 else 0.0
            session.put(_DONE, json.dumps({"received": len(times), "msgs_per_s": rate}))
        time.sleep(0.2)
    finally:
        _close(session)


async def _child_protocol(endpoint: str, count: int, echo: bool) -> None:
    bus = await ZenohBus.open("client", connect=[endpoint])
    try:
        sub: TypedSubscription[StateBroadcast] = TypedSubscription(
            bus.subscribe(_DATA), StateBroadcast
        )
        bus.publish(_READY, b"1")
        got, first, last = 0, 0.0, 0.0
        async with asyncio.timeout(120.0):
            while got < count:
                batch = await sub.batch()
                if not batch:
                    break
                now = time.perf_counter()
                if echo:
                    for _, msg, _ in batch:
                        bus.publish(_ECHO, encode(msg))
                first = first or now
                last = now
                got += len(batch)
        if not echo:
            rate = (got - 1) / (last - first) if got > 1 and last > first else 0.0
            bus.publish(_DONE, json.dumps({"received": got, "msgs_per_s": rate}).encode())
        await asyncio.sleep(0.2)
    finally:
        await bus.close()


def _child_main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="python -m protocol.transport_bench")
    p.add_argument("--connect", required=True)
    p.add_argument("--path", choices=["raw", "protocol"], required=True)
    p.add_argument("--echo", action="store_true")
    p.add_argument("--count", type=int, required=True)
    args = p.parse_args(argv)
    if args.path == "raw":
        _child_raw(args.connect, args.count, args.echo)
    else:
        asyncio.run(_child_protocol(args.connect, args.count, args.echo))
    return 0


# --------------------------------------------------------------------------- parent side


def _spawn(endpoint: str, path: str, count: int, echo: bool) -> subprocess.Popen[bytes]:
    cmd = [sys.executable, "-m", "protocol.transport_bench", "--connect", endpoint]
    cmd += ["--path", path, "--count", str(count)] + (["--echo"] if echo else [])
    return subprocess.Popen(cmd, stdin=subprocess.DEVNULL)


def _raw_throughput(session: Any, endpoint: str, count: int, express: bool) -> float:
    ready = session.declare_subscriber(_READY, zenoh.handlers.FifoChannel(16))
    done = session.declare_subscriber(_DONE, zenoh.handlers.FifoChannel(16))
    child = _spawn(endpoint, "raw", count, echo=False)
    try:
        ready.recv()
        time.sleep(0.2)  # the child's subscriber is declared before READY; let it propagate
        pub = session.declare_publisher(
            _DATA, congestion_control=zenoh.CongestionControl.BLOCK, express=express
        )
        payloads = [sample_payload(k) for k in range(1, 257)]
        for k in range(count):
            pub.put(payloads[k & 255])
        result = json.loads(done.recv().payload.to_bytes())
        pub.undeclare()
        return float(result["msgs_per_s"])
    finally:
        ready.undeclare()
        done.undeclare()
        child.wait(30)


def _raw_rtt(session: Any, endpoint: str, count: int) -> list[float]:
    ready = session.declare_subscriber(_READY, zenoh.handlers.FifoChannel(16))
    echo = session.declare_subscriber(_ECHO, zenoh.handlers.FifoChannel(16))
    child = _spawn(endpoint, "raw", count, echo=True)
    try:
        ready.recv()
        time.sleep(0.2)
        pub = session.declare_publisher(
            _DATA, congestion_control=zenoh.CongestionControl.BLOCK, express=True
        )
        out = []
        payload = sample_payload()
        for _ in range(count):
            t0 = time.perf_counter()
            pub.put(payload)
            echo.recv()
            out.append(time.perf_counter() - t0)
        pub.undeclare()
        return out
    finally:
        ready.undeclare()
        echo.undeclare()
        child.wait(30)


async def _protocol_phase(count: int, echo: bool) -> tuple[float, list[float]]:
    # The same topology as the raw phases: this process's session is the router.
    endpoint = free_endpoint()
    bus = await ZenohBus.open("router", listen=[endpoint])
    child = _spawn(endpoint, "protocol", count, echo)
    try:
        ready = bus.subscribe(_READY)
        back: TypedSubscription[StateBroadcast] = TypedSubscription(
            bus.subscribe(_ECHO), StateBroadcast
        )
        done = bus.subscribe(_DONE)
        async with asyncio.timeout(30.0):
            await ready.batch()
        await asyncio.sleep(0.2)
        states = [sample_state(k) for k in range(1, 257)]
        if not echo:
            for k in range(count):
                bus.publish(_DATA, encode(states[k & 255]))
                if k % 256 == 0:
                    await asyncio.sleep(0)  # let the loop breathe, as an agent's would
            async with asyncio.timeout(120.0):
                result = json.loads((await done.batch())[0].payload)
            return float(result["msgs_per_s"]), []
        rtts = []
        async with asyncio.timeout(120.0):
            for k in range(count):
                t0 = time.perf_counter()
                bus.publish(_DATA, encode(states[k & 255]))
                if await back.batch():
                    rtts.append(time.perf_counter() - t0)
        return 0.0, rtts
    finally:
        await bus.close()
        await asyncio.to_thread(child.wait, 30)


class TransportRuns(msgspec.Struct, frozen=True):
    """Each repeat's throughput per path, counted at the receiver from its first to its last
    message."""

    raw: Annotated[list[float], Meta(description="[msgs/s] raw zenoh, express")]
    raw_batched: Annotated[list[float], Meta(description="[msgs/s] raw zenoh, batched")]
    protocol: Annotated[list[float], Meta(description="[msgs/s] the protocol layer, express")]


class TransportReport(msgspec.Struct, frozen=True, tag_field="schema", tag="swarm.transport/1"):
    """transport.json: the protocol layer against raw zenoh, one run (:func:`measure`).

    Round trips are ping to echo, one message at a time, over every repeat's pings.
    """

    raw_msgs_per_s: Annotated[int, Meta(ge=0, description="[msgs/s] raw zenoh, express (median)")]
    protocol_msgs_per_s: Annotated[
        int, Meta(ge=0, description="[msgs/s] encode, bus, decode, asyncio; express (median)")
    ]
    raw_rtt_us_p50: Annotated[float, Meta(ge=0, description="[us] raw round trip, median")]
    protocol_rtt_us_p50: Annotated[
        float, Meta(ge=0, description="[us] the protocol layer's round trip, median")
    ]
    raw_batched_msgs_per_s: Annotated[
        int, Meta(ge=0, description="[msgs/s] raw zenoh with its default batching (median)")
    ]
    raw_rtt_us_p99: Annotated[float, Meta(ge=0, description="[us] raw round trip, 99th pct")]
    protocol_rtt_us_p99: Annotated[
        float, Meta(ge=0, description="[us] the protocol layer's round trip, 99th percentile")
    ]
    throughput_ratio: (
        Annotated[float, Meta(ge=0, description="protocol / raw, express both (goal: >= 0.5)")]
        | None
    )
    runs: Annotated[TransportRuns, Meta(description="each repeat's throughput, per path")]
    payload_bytes: Annotated[int, Meta(ge=0, description="[B] one encoded StateBroadcast")]
    messages: Annotated[int, Meta(ge=0, description="messages per throughput phase")]
    pings: Annotated[int, Meta(ge=0, description="round trips per repeat")]
    repeats: Annotated[int, Meta(ge=1, description="alternating repeats of every phase")]
    qos: Annotated[str, Meta(description="the congestion control and batching of each path")]


def measure(messages: int = 50_000, pings: int = 2_000, repeats: int = 3) -> dict[str, Any]:
    """Raw zenoh and the protocol layer, throughput and round trip, in one run.

    The phases alternate ``repeats`` times (raw, then protocol) so that a load spike on
    a shared machine hits both; throughputs are the medians over the repeats, round-trip
    percentiles are over all pings of a path.
    """
    raw, batched, proto = [], [], []
    raw_rtt: list[float] = []
    proto_rtt: list[float] = []
    for _ in range(repeats):
        endpoint = free_endpoint()
        session = zenoh.open(make_config("router", listen=[endpoint]))
        try:
            raw.append(_raw_throughput(session, endpoint, messages, express=True))
            batched.append(_raw_throughput(session, endpoint, messages, express=False))
            raw_rtt += _raw_rtt(session, endpoint, pings)
        finally:
            _close(session)
        proto.append(asyncio.run(_protocol_phase(messages, echo=False))[0])
        proto_rtt += asyncio.run(_protocol_phase(pings, echo=True))[1]

    def us(xs: list[float], q: int) -> float:
        return round(1e6 * statistics.quantiles(xs, n=100)[q - 1], 1)

    raw_rate, proto_rate = statistics.median(raw), statistics.median(proto)
    return {
        "raw_msgs_per_s": round(raw_rate),
        "protocol_msgs_per_s": round(proto_rate),
        "raw_rtt_us_p50": us(raw_rtt, 50),
        "protocol_rtt_us_p50": us(proto_rtt, 50),
        "raw_batched_msgs_per_s": round(statistics.median(batched)),
        "raw_rtt_us_p99": us(raw_rtt, 99),
        "protocol_rtt_us_p99": us(proto_rtt, 99),
        "throughput_ratio": round(proto_rate / raw_rate, 3) if raw_rate else None,
        "runs": {"raw": raw, "raw_batched": batched, "protocol": proto},
        "payload_bytes": len(sample_payload()),
        "messages": messages,
        "pings": pings,
        "repeats": repeats,
        "qos": "raw and protocol: BLOCK, express; raw_batched: BLOCK, batched",
    }


class Arrival(NamedTuple):
    """One sample the :class:`ArrivalLog` observer saw."""

    key: str
    #: when the observer's callback ran [s, ``time.monotonic()``]
    observed: float
    payload: bytes
    #: when the router took the sample in [ns, its HLC: the system clock]; None if the
    #: sample has no stamp or another node's (a session with timestamping on)
    routed_ns: int | None


class ArrivalLog:
    """A zenoh router, and a client of it that records when samples on some keys arrive.

    For ``swarm bench latency``: the swarm's processes join this router, and every
    matching sample the observing client receives is kept, and :meth:`close` makes the
    :attr:`records` of them (:class:`Arrival`), with two times: the router's own
    timestamp, which zenoh's router puts on a sample as it takes it in (timestamping is on
    for routers by default), and the observer callback's ``time.monotonic()``. The
    router's stamp is taken in its Rust threads, so it never waits for this process's
    GIL, which the tap beside it holds while it decodes a frame's messages; the
    callback's does. The observer is a client rather than a subscriber of the router
    itself, so that its Python callback never sits in the router's forwarding path.
    """

    def __init__(self, endpoint: str, exprs: list[str]) -> None:
        #: every arrival, in order, once :meth:`close` has run
        self.records: list[Arrival] = []
        self._router = zenoh.open(make_config("router", listen=[endpoint]))
        self._session = zenoh.open(make_config("client", connect=[endpoint]))
        self._raw: list[tuple[str, float, bytes, Any]] = []
        lock = threading.Lock()

        def on_sample(sample: Any) -> None:
            # The least work here, with the GIL held: the stamp is read at close.
            now = time.monotonic()
            item = (str(sample.key_expr), now, bytes(sample.payload.to_bytes()), sample.timestamp)
            with lock:
                self._raw.append(item)

        self._subs = [self._session.declare_subscriber(e, on_sample) for e in exprs]

    def close(self) -> None:
        """Stop observing and fill :attr:`records`."""
        for sub in self._subs:
            sub.undeclare()  # type: ignore[no-untyped-call]
        router = str(self._router.zid())
        _close(self._session)
        _close(self._router)
        self.records = [
            Arrival(key, now, payload, _routed_ns(stamp, router))
            for key, now, payload, stamp in self._raw
        ]


def _routed_ns(stamp: Any, router: str) -> int | None:
    """A zenoh timestamp's time [ns] if the router ``router`` (its zid) made it, else None."""
    if stamp is None or str(stamp.get_id()) != router:
        return None
    return int(stamp.get_time_as_ntp64().as_nanos())


if __name__ == "__main__":
    # A disposable child of the bench: Ctrl-C (the bench's group gets it) ends it at once,
    # without a KeyboardInterrupt traceback from inside a zenoh wait.
    exit_on_interrupt()
    single_thread_blas()
    sys.exit(_child_main(sys.argv[1:]))

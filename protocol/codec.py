"""Encoding, and typed subscriptions that drop and count bad payloads.

One :class:`TypedSubscription` per subscription, with one msgspec Decoder over the union
of message types that subscription may carry. A payload that fails to decode, or whose
values break the bounds declared in :mod:`protocol.messages` (NaN, inf, absurd), is
dropped and counted by reason; it never raises into the loop.
"""

from __future__ import annotations

import collections
from collections.abc import AsyncIterator
from typing import Any, Generic, TypeVar

import msgspec

from protocol.bus import Sample, Subscription

__all__ = ["TypedSubscription", "decoder", "encode"]

M = TypeVar("M")

_encoder = msgspec.msgpack.Encoder()


def encode(msg: msgspec.Struct) -> bytes:
    """The wire bytes of a message."""
    return _encoder.encode(msg)


def decoder(type_: Any) -> msgspec.msgpack.Decoder[Any]:
    """A typed decoder for one message type or a union of them."""
    return msgspec.msgpack.Decoder(type_)


class TypedSubscription(Generic[M]):
    """Decoded messages from a raw subscription; bad payloads dropped and counted.

    Iterating yields ``(key, message, received)`` in arrival order, ``received`` the
    sample's arrival in this process (:attr:`protocol.bus.Sample.received`).
    """

    def __init__(self, raw: Subscription[Sample], type_: Any) -> None:
        self.raw = raw
        self._decode = decoder(type_).decode
        #: dropped payloads by reason: "undecodable", "invalid"
        self.drops: collections.Counter[str] = collections.Counter()

    @property
    def dropped(self) -> int:
        """Payloads rejected here plus samples lost to inbox overflow."""
        return sum(self.drops.values()) + self.raw.overflowed

    def decode(self, sample: Sample) -> M | None:
        """The message in ``sample``, or None (counted) if it is bad."""
        try:
            msg: M = self._decode(sample.payload)
        except msgspec.ValidationError:
            self.drops["invalid"] += 1
            return None
        except msgspec.DecodeError:
            self.drops["undecodable"] += 1
            return None
        return msg

    async def batch(self) -> list[tuple[str, M, float]]:
        """The next burst, decoded; empty once the subscription is closed."""
        while True:
            samples = await self.raw.batch()
            if not samples:
                return []
            out = []
            for s in samples:
                m = self.decode(s)
                if m is not None:
                    out.append((s.key, m, s.received))
            if out:
                return out

    def poll(self) -> list[tuple[str, M, float]]:
        """What has already arrived, decoded, without waiting (bad payloads counted)."""
        return [
            (s.key, m, s.received) for s in self.raw.poll() if (m := self.decode(s)) is not None
        ]

    def __aiter__(self) -> AsyncIterator[tuple[str, M, float]]:
        return self._iterate()

    async def _iterate(self) -> AsyncIterator[tuple[str, M, float]]:
        while True:
            items = await self.batch()
            if not items:
                return
            for item in items:
                yield item

    def close(self) -> None:
        self.raw.close()

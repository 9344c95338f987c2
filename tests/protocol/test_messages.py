import math

import msgspec
import pytest

from protocol.codec import decoder, encode
from protocol.messages import (
    AgentMessage,
    AgentStatus,
    AnchorRange,
    Command,
    Message,
    RobotRange,
    SensorFrame,
    SimEvent,
    StateBroadcast,
    Truth,
)


def _state(**kw: object) -> StateBroadcast:
    base: dict[str, object] = dict(
        robot=2,
        seq=7,
        frame=30,
        t=3.0,
        x_bar=(0.01, -0.02),
        v_bar=(0.0, 0.001),
        sigma_x=0.02,
        mode="follower",
        reason="threshold",
    )
    base.update(kw)
    return StateBroadcast(**base)  # type: ignore[arg-type]


def test_every_message_round_trips_through_the_union() -> None:
    msgs = [
        SensorFrame(
            1, 4, 0.4, [RobotRange(0, 2, 1, 3.2)], [AnchorRange(1, 3, 7.5)], (0.1, 0.0), 0.0
        ),
        Command(1, 4, (0.5, -0.5), 3),
        _state(),
        Truth(4, 0.4, [(1.0, 2.0)], [(0.0, 0.0)], [0.0]),
        SimEvent("lost", 4, 0.4, robot=2),
        AgentStatus(1, 4, 0.4, 3, 1, "follower", 0, 0, final=True, sources=["anchors"]),
    ]
    dec = decoder(Message)
    for m in msgs:
        assert dec.decode(encode(m)) == m


def test_state_broadcast_is_small() -> None:
    # The traffic the paper reduces: a state message must stay a few dozen bytes.
    assert len(encode(_state())) < 100


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, 1e9])
def test_nan_inf_and_absurd_values_fail_to_decode(bad: float) -> None:
    payload = encode(_state(x_bar=(bad, 0.0)))
    with pytest.raises(msgspec.ValidationError):
        decoder(AgentMessage).decode(payload)


def test_negative_range_and_robot_id_are_refused() -> None:
    dec = decoder(AgentMessage)
    with pytest.raises(msgspec.ValidationError):
        dec.decode(encode(SensorFrame(1, 0, 0.0, [RobotRange(0, 2, 1, -1.0)], [], (0, 0), 0)))
    with pytest.raises(msgspec.ValidationError):
        dec.decode(encode(_state(robot=-1)))


def test_schema_evolution_by_appending_fields_with_defaults() -> None:
    class StateV0(msgspec.Struct, frozen=True, array_like=True, tag="state"):
        robot: int
        seq: int
        frame: int
        t: float
        x_bar: tuple[float, float]
        v_bar: tuple[float, float]
        sigma_x: float
        mode: str
        reason: str

    class StateV2(StateV0, frozen=True, tag="state"):
        extra: int = 0

    old = msgspec.msgpack.encode(StateV0(1, 1, 0, 0.0, (0, 0), (0, 0), 0.1, "m", "first"))
    # Today's decoder reads yesterday's payload, and tomorrow's reads today's.
    assert decoder(AgentMessage).decode(old).robot == 1
    assert msgspec.msgpack.decode(encode(_state()), type=StateV2).extra == 0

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


def test_a_manoeuvre_acceleration_costs_bytes_only_when_announced() -> None:
    """``u_bar`` (docs/design.md, "Manoeuvres"): None encodes as one byte."""
    plain, manoeuvre = _state(), _state(u_bar=(0.1, -0.2))
    fields = msgspec.msgpack.decode(encode(plain))  # the positional array, tag first
    assert fields[-1] is None
    assert len(encode(plain)) == len(msgspec.msgpack.encode(fields[:-1])) + 1
    assert decoder(AgentMessage).decode(encode(manoeuvre)) == manoeuvre
    assert len(encode(manoeuvre)) <= len(encode(plain)) + 19  # two float64 and a header


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, 1e9])
@pytest.mark.parametrize("field", ["x_bar", "u_bar"])
def test_nan_inf_and_absurd_values_fail_to_decode(bad: float, field: str) -> None:
    payload = encode(_state(**{field: (bad, 0.0)}))
    with pytest.raises(msgspec.ValidationError):
        decoder(AgentMessage).decode(payload)


def test_negative_range_and_robot_id_are_refused() -> None:
    dec = decoder(AgentMessage)
    with pytest.raises(msgspec.ValidationError):
        dec.decode(encode(SensorFrame(1, 0, 0.0, [RobotRange(0, 2, 1, -1.0)], [], (0, 0), 0)))
    with pytest.raises(msgspec.ValidationError):
        dec.decode(encode(_state(robot=-1)))


def test_schema_evolution_by_appending_fields_with_defaults() -> None:
    class StateNext(StateBroadcast, frozen=True, tag="state"):
        """What a later version would send: today's fields plus one appended."""

        later_field: int = 7

    today = _state()
    # Tomorrow's decoder reads today's payload (the new field takes its default) ...
    assert msgspec.msgpack.decode(encode(today), type=StateNext).later_field == 7
    # ... and today's decoder reads tomorrow's payload (the extra field is ignored).
    nxt = StateNext(**msgspec.structs.asdict(today), later_field=3)
    assert decoder(AgentMessage).decode(encode(nxt)) == today

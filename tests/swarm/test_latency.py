"""``swarm bench latency``'s pairing of sensor frames with their commands (swarm/latency.py)."""

import pytest

from protocol.codec import encode
from protocol.keys import Keys
from protocol.messages import Command, SensorFrame
from swarm.latency import latencies_ms

KEYS = Keys("latency-test")


def _frame(robot: int, frame: int) -> bytes:
    return encode(SensorFrame(robot, frame, 0.1 * frame, [], [], (0.0, 0.0), 0.0))


def test_each_frame_is_paired_with_the_first_command_for_it() -> None:
    """Latency = first arrival of the command for (robot, frame) minus the first arrival of
    that frame; frames without a command, commands without a frame, junk and other keys
    are left out."""
    records = [
        (KEYS.sensors(1), 0.000, _frame(1, 1)),
        (KEYS.sensors(1), 0.100, _frame(1, 2)),  # skipped by the agent: no command
        (KEYS.sensors(1), 0.200, _frame(1, 3)),
        (KEYS.sensors(1), 0.250, _frame(1, 3)),  # a duplicate: the first arrival counts
        (KEYS.sensors(2), 0.000, _frame(2, 1)),
        (KEYS.cmd(1), 0.002, encode(Command(1, 1, (0.0, 0.0)))),
        (KEYS.cmd(1), 0.205, encode(Command(1, 3, (0.0, 0.0)))),
        (KEYS.cmd(1), 0.300, encode(Command(1, 3, (0.1, 0.0)))),  # a later one: ignored
        (KEYS.cmd(2), 0.004, encode(Command(2, 1, (0.0, 0.0)))),
        (KEYS.cmd(2), 0.500, encode(Command(2, 9, (0.0, 0.0)))),  # no such frame seen
        (KEYS.cmd(1), 0.600, b"\xc1 junk"),
        (KEYS.clock, 0.700, b"not a robot key"),
    ]
    assert sorted(latencies_ms(records)) == pytest.approx([2.0, 4.0, 5.0])


def test_a_command_seen_before_its_frame_is_not_a_latency() -> None:
    """Observer clocks are one process's; a command stamped before its frame is refused."""
    records = [
        (KEYS.cmd(1), 0.000, encode(Command(1, 1, (0.0, 0.0)))),
        (KEYS.sensors(1), 0.010, _frame(1, 1)),
    ]
    assert latencies_ms(records) == []

"""The frame gate: a lockstep frame steps once its brain holds what it names."""

from __future__ import annotations

from agents.gate import FrameGate, Release
from protocol.messages import SensorFrame


class Held:
    """A brain's :meth:`holds` over the (robot, seq) pairs it was given."""

    def __init__(self) -> None:
        self.got: set[tuple[int, int]] = set()

    def __call__(self, seqs: list[tuple[int, int]]) -> bool:
        return all(s in self.got for s in seqs)


def frame(robot: int, k: int, *names: tuple[int, int]) -> SensorFrame:
    return SensorFrame(robot, k, 0.1 * k, [], [], (0.0, 0.0), 0.0, state_seqs=list(names))


class Stepped(list[tuple[int, int, str, bool]]):
    """What the gate stepped, in order: (robot, frame, stamp, held)."""

    def __call__(self, r: Release[str]) -> None:
        self.append((r.robot, r.frame.frame, r.stamp, r.held))


def test_a_held_frame_steps_at_once_and_an_unheld_one_waits_until_its_broadcast() -> None:
    a, stepped = Held(), Stepped()
    gate: FrameGate[str] = FrameGate({1: a}, stepped)
    gate.offer(1, frame(1, 1), "f1")
    assert stepped == [(1, 1, "f1", True)]
    gate.offer(1, frame(1, 2, (2, 5)), "f2")
    gate.ready()  # (2, 5) not received yet
    assert gate.waiting and len(stepped) == 1
    a.got.add((2, 5))
    gate.ready()
    assert stepped[1:] == [(1, 2, "f2", True)]
    gate.ready()
    gate.force()
    assert not gate.waiting and len(stepped) == 2


def test_a_newer_frame_steps_every_waiting_frame_of_the_process_in_robot_order() -> None:
    a, b, c, stepped = Held(), Held(), Held(), Stepped()
    gate: FrameGate[str] = FrameGate({1: a, 2: b, 3: c}, stepped)
    gate.offer(3, frame(3, 4, (9, 1)), "c4")
    gate.offer(1, frame(1, 4, (9, 1)), "a4")
    # Robot 1's frame 5 comes before (9, 1) reached robots 1 and 3: both step as they are,
    # robot 1 first; then frame 5 waits in its turn.
    gate.offer(1, frame(1, 5, (9, 2)), "a5")
    assert stepped == [(1, 4, "a4", False), (3, 4, "c4", False)]
    assert gate.waiting
    gate.force()
    assert stepped[2:] == [(1, 5, "a5", False)]


def test_the_newer_frame_is_judged_after_the_older_ones_stepped() -> None:
    # Stepping a frame can change what its brain holds (Brain.step drops broadcasts dated
    # too far ahead): the newer frame is asked about only afterwards.
    a = Held()
    stepped = Stepped()

    def step(r: Release[str]) -> None:
        stepped(r)
        a.got.add((0, 2))  # what the old frame's step leaves the brain holding

    gate: FrameGate[str] = FrameGate({1: a}, step)
    gate.offer(1, frame(1, 1, (0, 1)), "f1")
    gate.offer(1, frame(1, 2, (0, 2)), "f2")
    assert stepped == [(1, 1, "f1", False), (1, 2, "f2", True)]
    assert not gate.waiting


def test_a_timeout_steps_every_waiting_frame_held_or_not_and_nothing_twice() -> None:
    a, b, c, stepped = Held(), Held(), Held(), Stepped()
    gate: FrameGate[str] = FrameGate({1: a, 2: b, 3: c}, stepped)
    c.got.add((0, 3))
    gate.offer(3, frame(3, 7, (0, 3)), "c7")  # held: steps at once, never waits
    gate.offer(1, frame(1, 7, (0, 3)), "a7")
    gate.offer(2, frame(2, 7, (0, 3)), "b7")
    b.got.add((0, 3))
    gate.force()
    assert stepped == [(3, 7, "c7", True), (1, 7, "a7", False), (2, 7, "b7", True)]

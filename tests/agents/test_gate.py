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


def steps(out: list[Release[str]]) -> list[tuple[int, int, str, bool]]:
    return [(r.robot, r.frame.frame, r.stamp, r.held) for r in out]


def test_a_held_frame_steps_at_once_and_an_unheld_one_waits_until_its_broadcast() -> None:
    a = Held()
    gate: FrameGate[str] = FrameGate({1: a})
    assert steps(gate.offer(1, frame(1, 1), "f1")) == [(1, 1, "f1", True)]
    assert steps(gate.offer(1, frame(1, 2, (2, 5)), "f2")) == []
    assert gate.waiting
    assert gate.ready() == []  # (2, 5) not received yet
    a.got.add((2, 5))
    assert steps(gate.ready()) == [(1, 2, "f2", True)]
    assert not gate.waiting and gate.ready() == [] and gate.force() == []


def test_a_newer_frame_releases_every_waiting_frame_of_the_process_in_robot_order() -> None:
    a, b, c = Held(), Held(), Held()
    gate: FrameGate[str] = FrameGate({1: a, 2: b, 3: c})
    gate.offer(3, frame(3, 4, (9, 1)), "c4")
    gate.offer(1, frame(1, 4, (9, 1)), "a4")
    b.got.add((9, 1))
    # Robot 1's frame 5 comes before (9, 1) reached robots 1 and 3: both step as they are,
    # robot 1 first; then frame 5 waits in its turn.
    out = gate.offer(1, frame(1, 5, (9, 2)), "a5")
    assert steps(out) == [(1, 4, "a4", False), (3, 4, "c4", False)]
    assert gate.waiting
    assert steps(gate.force()) == [(1, 5, "a5", False)]


def test_a_timeout_forces_only_what_still_waits() -> None:
    a, b = Held(), Held()
    gate: FrameGate[str] = FrameGate({1: a, 2: b})
    gate.offer(1, frame(1, 7, (0, 3)), "a7")
    gate.offer(2, frame(2, 7, (0, 3)), "b7")
    b.got.add((0, 3))
    assert steps(gate.force()) == [(1, 7, "a7", False), (2, 7, "b7", True)]

"""The frame gate: when a hosted robot's lockstep sensor frame may step (sans-IO).

A lockstep frame k names the state broadcasts its robot must hold before it steps
(:attr:`protocol.messages.SensorFrame.state_seqs`): the neighbours' broadcasts of frame
k-1, published before their commands, may still arrive after the sim's frame k, and the
zero-order hold of eq. (14) must hold the same values on every transport. So a frame
waits until its brain holds them (:meth:`agents.brain.Brain.holds`). It cannot wait for
ever: a newer frame of a robot of the process, or the shell's timeout, releases every
waiting frame of the process as it is.

The agents' shell (:func:`agents.shell.run_agents`) and the replay of ``swarm bench
step`` both step frames through this gate, so the replay reproduces the live rule. No
clock, no I/O: the caller decides when time is up (:meth:`FrameGate.force`).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Generic, TypeVar

from protocol.messages import SensorFrame

__all__ = ["FrameGate", "Release"]

T = TypeVar("T")

#: whether a robot's brain holds every (robot, seq) broadcast a frame names
Holds = Callable[[list[tuple[int, int]]], bool]


@dataclass(frozen=True, slots=True)
class Release(Generic[T]):
    """A frame the gate lets step, with what its caller attached when offering it."""

    robot: int
    frame: SensorFrame
    #: the caller's, given back (the shell: the frame's arrival time)
    stamp: T
    #: False if released without every broadcast it names (a newer frame, a timeout)
    held: bool


class FrameGate(Generic[T]):
    """One process's waiting lockstep frames, at most one per hosted robot.

    Parameters
    ----------
    holds : mapping of robot id to its brain's :meth:`~agents.brain.Brain.holds`
        The hosted robots, in the order their frames are released.
    """

    def __init__(self, holds: Mapping[int, Holds]) -> None:
        self._holds = dict(holds)
        self._waiting: dict[int, tuple[SensorFrame, T]] = {}

    @property
    def waiting(self) -> bool:
        """Whether a frame waits for the broadcasts it names."""
        return bool(self._waiting)

    def offer(self, robot: int, frame: SensorFrame, stamp: T) -> list[Release[T]]:
        """A frame of hosted robot ``robot`` arrived: the frames that step now, in order.

        If that robot has a frame waiting already, the newer one means the old cannot
        wait any longer: every waiting frame of the process is released first
        (:meth:`force`). Then this one, if its brain holds what it names; otherwise it
        waits.
        """
        out = self.force() if robot in self._waiting else []
        if self._holds[robot](frame.state_seqs):
            out.append(Release(robot, frame, stamp, True))
        else:
            self._waiting[robot] = (frame, stamp)
        return out

    def ready(self) -> list[Release[T]]:
        """The waiting frames whose brains now hold what they name (after broadcasts)."""
        return self._release(force=False)

    def force(self) -> list[Release[T]]:
        """Every waiting frame, held or not (a newer frame came, or the time is up)."""
        return self._release(force=True)

    def _release(self, force: bool) -> list[Release[T]]:
        out: list[Release[T]] = []
        if not self._waiting:
            return out
        for robot, holds in self._holds.items():
            item = self._waiting.get(robot)
            if item is None:
                continue
            frame, stamp = item
            held = holds(frame.state_seqs)
            if held or force:
                del self._waiting[robot]
                out.append(Release(robot, frame, stamp, held))
        return out

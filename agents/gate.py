"""The frame gate: when a hosted robot's lockstep sensor frame may step (sans-IO).

A lockstep frame k names the state broadcasts its robot must hold before it steps
(:attr:`protocol.messages.SensorFrame.state_seqs`): the neighbours' broadcasts of frame
k-1, published before their commands, may still arrive after the sim's frame k, and the
hold between trigger instants (eq. (14)) must hold the same values on every transport. So a frame
waits until its brain holds them (:meth:`agents.brain.Brain.holds`). It cannot wait for
ever: a newer frame of a robot whose frame is waiting, or the shell's timeout, steps
every waiting frame of the process as it is.

The agents' shell (:func:`agents.shell.run_agents`, one gate a process) and the replay
of ``swarm bench step`` (one gate a robot: a recording does not say which robots shared
a process) both step frames through this gate. No clock, no I/O: the caller decides when
time is up (:meth:`FrameGate.force`), and steps what the gate releases.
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
    step : callable
        Steps one released frame; called at once, in order, so that a later robot's
        :meth:`~agents.brain.Brain.holds` is asked after the earlier ones stepped.
    """

    def __init__(self, holds: Mapping[int, Holds], step: Callable[[Release[T]], None]) -> None:
        self._holds = dict(holds)
        self._step = step
        self._waiting: dict[int, tuple[SensorFrame, T]] = {}

    @property
    def waiting(self) -> bool:
        """Whether a frame waits for the broadcasts it names."""
        return bool(self._waiting)

    def offer(self, robot: int, frame: SensorFrame, stamp: T) -> None:
        """A frame of hosted robot ``robot`` arrived: step it, or let it wait.

        Parameters
        ----------
        robot : int
            A hosted robot (a key of ``holds``).
        frame : SensorFrame
            Its newest frame.
        stamp
            Given back with the frame when it steps.

        Notes
        -----
        If the robot has a frame waiting already, the newer one means the old cannot wait
        any longer: every waiting frame of the process steps first (:meth:`force`). Then
        this one steps if its brain holds what it names, and waits otherwise.
        """
        if robot in self._waiting:
            self.force()
        if self._holds[robot](frame.state_seqs):
            self._step(Release(robot, frame, stamp, True))
        else:
            self._waiting[robot] = (frame, stamp)

    def ready(self) -> None:
        """Step the waiting frames whose brains now hold what they name."""
        self._release(force=False)

    def force(self) -> None:
        """Step every waiting frame, held or not (a newer frame came, or time is up)."""
        self._release(force=True)

    def _release(self, force: bool) -> None:
        if not self._waiting:
            return
        for robot, holds in self._holds.items():
            item = self._waiting.get(robot)
            if item is None:
                continue
            frame, stamp = item
            held = holds(frame.state_seqs)
            if held or force:
                del self._waiting[robot]
                self._step(Release(robot, frame, stamp, held))

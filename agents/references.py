"""Every robot's formation reference at the current frame, shared by the robots of a process.

Each brain needs every robot's reference x_0(t) + x_di (eq. (11)) at every frame: its own
for eq. (15)'s error coordinates, its neighbours' to place them (section 2). The robots
one agent process hosts are at the same frame, so one evaluation serves them all
(:func:`protocol.paths.formation_references`, (N, 2) rows, each robot's to the bit).

Pure: the time comes in as an argument; only the last one's references are kept.
"""

from __future__ import annotations

from protocol.paths import Reference, formation_references, offset_array
from protocol.scenario import Scenario

__all__ = ["FrameReferences", "RowFloats"]

RowFloats = tuple[list[list[float]], list[list[float]]]
"""Every robot's reference position and velocity as floats, ``[robot][axis]``."""


class FrameReferences:
    """:func:`~protocol.paths.formation_references` of one scenario, kept for the last t.

    Parameters
    ----------
    scenario : Scenario

    Notes
    -----
    The arrays handed out are read-only: several brains read the same ones.
    """

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        #: x_di of eq. (11), (N, 2) [m], static
        self.offsets = offset_array(scenario)
        self.offsets.setflags(write=False)
        self._last: tuple[float, Reference] | None = None
        self._last_floats: tuple[float, RowFloats] | None = None

    def at(self, t: float) -> Reference:
        """Every robot's reference at ``t`` [s]: position, velocity, acceleration (N, 2)
        [m, m/s, m/s², world], row i robot i's; heading the path's [rad]."""
        last = self._last
        if last is None or last[0] != t:
            refs = formation_references(self.scenario, t, offsets=self.offsets)
            for a in refs[:3]:
                a.setflags(write=False)
            last = self._last = (t, refs)
        return last[1]

    def floats_at(self, t: float) -> RowFloats:
        """:meth:`at`'s positions and velocities at ``t`` as Python floats, ``(position,
        velocity)``, each [robot][axis] [m, m/s, world].

        Notes
        -----
        Converted once per ``t`` for every robot of the process: a brain reads the rows of
        every neighbour it tracks (section 2), and one conversion of the (N, 2) arrays
        costs less than a conversion per row read, even for one robot's neighbours.
        """
        last = self._last_floats
        if last is None or last[0] != t:
            refs = self.at(t)
            last = self._last_floats = (t, (refs.position.tolist(), refs.velocity.tolist()))
        return last[1]

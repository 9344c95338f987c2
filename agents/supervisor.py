"""The state-switching supervisor: section 3 of the paper.

"When the sensor information and the robot state reach a trigger condition, the state
switching mechanism automatically selects and triggers the corresponding formation
control algorithm." The supervisor of robot i reads a :class:`Situation` (composite
information: lidar obstacle distance, leader liveness, age and distance, formation error,
nearest robot, the neighbours' modes from their broadcasts) and picks a mode:

=====================  ===============================================================
``leader_follower``    nominal. Leader: its task (track the reference path). Followers:
                       the leader-follower law (eq. (11) pinned to the leader, or l-φ,
                       or l-l, ``control.follower_law``).
``behaviour``          behaviour-based. Leader: task + obstacle avoidance (§4), while an
                       obstacle is inside the safety distance. Followers: goal +
                       formation keeping + collision avoidance, while the leader avoids,
                       another robot is too close, or the formation error is large.
``virtual_structure``  leaderless (followers): the leader is lost or silent too long;
                       each robot holds its slot of the reference path.
``new_leader``         leaderless alternative (``supervisor.leaderless``): the lowest
                       id among the robot and its held neighbours becomes the pinning
                       node.
=====================  ===============================================================

Chatter is prevented by hysteresis (separate enter and exit thresholds) and a minimum
dwell time; entries that protect the robot (an obstacle inside the safety distance, a
robot too close, the leader lost) are urgent and skip the dwell. Every switch is counted
and logged with its reason.

Pure: time comes from the situation.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Final

from protocol.scenario import AvoidanceSpec, SupervisorSpec

__all__ = ["LEADERLESS", "MODES", "Situation", "Supervisor", "Switch"]

MODES: Final[tuple[str, ...]] = (
    "leader_follower",
    "behaviour",
    "virtual_structure",
    "new_leader",
)
"""Supervisor modes (see the module docstring)."""

LEADERLESS: Final[frozenset[str]] = frozenset({"virtual_structure", "new_leader"})
"""Modes without the leader."""


@dataclass(frozen=True)
class Situation:
    """Composite information for one decision (§3: sensors + robot state).

    Attributes
    ----------
    t : float [s]
    is_leader : bool
    obstacle_distance : float [m]
        Nearest lidar return; ``inf`` without a lidar or without returns.
    leader_lost : bool
        The leader's liveliness token is gone.
    leader_age : float [s]
        Age of the leader's held broadcast (``inf``: never received).
    leader_distance : float [m]
        Measured UWB distance to the leader this frame (``inf``: not ranged).
    formation_error : float [m]
        |x̄_i - x̄_L|: own error relative to the leader's held state (or |x̄_i|).
    nearest_robot : float [m]
        Smallest measured distance to another robot (``inf``: none).
    neighbour_modes : dict[int, str]
        Modes in the neighbours' held broadcasts (the leader's included, id 0).
    comm_range : float [m]
        Beyond this the leader is out of reach.
    heartbeat_s : float [s]
        The trigger's maximum silence: a leader silent for 1.5 heartbeats while the
        neighbours already went leaderless counts as lost.
    """

    t: float
    is_leader: bool
    obstacle_distance: float = math.inf
    leader_lost: bool = False
    leader_age: float = math.inf
    leader_distance: float = math.inf
    formation_error: float = 0.0
    nearest_robot: float = math.inf
    neighbour_modes: dict[int, str] = field(default_factory=dict)
    comm_range: float = math.inf
    heartbeat_s: float = 10.0


@dataclass(frozen=True)
class Switch:
    """One mode switch: when, from, to, why."""

    t: float
    old: str
    new: str
    reason: str

    def __str__(self) -> str:
        return f"{self.t:.1f} {self.old}->{self.new}: {self.reason}"


class Supervisor:
    """Robot i's state-switching mechanism (§3).

    Parameters
    ----------
    spec : SupervisorSpec
        Dwell time, hysteresis thresholds, leaderless choice.
    avoidance : AvoidanceSpec
        Safety distances (obstacle and robot-robot) the entries and exits use.

    Attributes
    ----------
    mode : str
        Current mode, one of :data:`MODES`.
    switches : int
        Switches so far.
    log : deque of Switch
        The latest ``spec.log_size`` switches (all of them: :attr:`switches`).
    """

    def __init__(self, spec: SupervisorSpec, avoidance: AvoidanceSpec) -> None:
        self.spec = spec
        self.avoidance = avoidance
        self.mode = "leader_follower"
        self.switches = 0
        self.log: deque[Switch] = deque(maxlen=spec.log_size)
        self._since = -math.inf

    def _leader_gone(self, s: Situation) -> str | None:
        if s.leader_lost:
            return "leader's liveliness token lost"
        if s.leader_age > self.spec.leader_timeout_s:
            return f"no leader state for {s.leader_age:.1f} s"
        others = [m for j, m in s.neighbour_modes.items() if j != 0]
        if (
            others
            and sum(m in LEADERLESS for m in others) * 2 > len(others)
            and s.leader_age > 1.5 * s.heartbeat_s
        ):
            return "neighbours leaderless and leader silent"
        return None

    def desired(self, s: Situation) -> tuple[str, str, bool]:
        """The mode the rules ask for, its reason, and whether it is urgent.

        Parameters
        ----------
        s : Situation

        Returns
        -------
        (mode, reason, urgent)
            Urgent entries skip the dwell time.

        Notes
        -----
        The state-switching rules of §3 of the paper on composite information, with
        hysteresis: a condition that entered a mode must clear by a margin
        (``release_factor``, ``error_exit_m``) before the mode is left.
        """
        sp, av = self.spec, self.avoidance
        cur = self.mode
        if s.is_leader:
            ds = av.safety_distance_m
            if s.obstacle_distance < ds:
                return "behaviour", f"obstacle at {s.obstacle_distance:.2f} m < {ds:g} m", True
            if cur == "behaviour" and s.obstacle_distance < ds * sp.release_factor:
                return "behaviour", "obstacle still near", False
            return "leader_follower", f"clear of obstacles ({s.obstacle_distance:.2f} m)", False

        gone = self._leader_gone(s)
        if gone is None and s.leader_distance > s.comm_range and s.leader_age > s.heartbeat_s:
            gone = f"leader out of range ({s.leader_distance:.1f} m)"
        if gone is not None:
            return sp.leaderless, gone, True
        rs = av.robot_safety_m
        if s.nearest_robot < rs:
            return "behaviour", f"robot at {s.nearest_robot:.2f} m < {rs:g} m", True
        if sp.follow_leader_mode and s.neighbour_modes.get(0) == "behaviour":
            return "behaviour", "leader in behaviour-based avoidance", False
        if s.formation_error > sp.error_enter_m:
            return "behaviour", f"formation error {s.formation_error:.2f} m", False
        if cur == "behaviour":
            if s.formation_error > sp.error_exit_m:
                return "behaviour", "formation error not yet recovered", False
            if s.nearest_robot < rs * sp.release_factor:
                return "behaviour", "robot still near", False
        back = "leader back" if cur in LEADERLESS else "formation recovered"
        return "leader_follower", back, False

    def update(self, s: Situation) -> Switch | None:
        """Decide this frame's mode; return the switch if the mode changed.

        Parameters
        ----------
        s : Situation

        Returns
        -------
        Switch or None

        Notes
        -----
        §3 of the paper: the state switching mechanism. A non-urgent switch waits until
        ``min_dwell_s`` has passed since the last one; with ``enabled = False`` the mode
        never changes.
        """
        if not self.spec.enabled:
            return None
        mode, reason, urgent = self.desired(s)
        if mode == self.mode:
            return None
        if not urgent and s.t - self._since < self.spec.min_dwell_s - 1e-9:
            return None
        sw = Switch(s.t, self.mode, mode, reason)
        self.mode = mode
        self._since = s.t
        self.switches += 1
        self.log.append(sw)
        return sw

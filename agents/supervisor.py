"""The state-switching supervisor: section 3 of the paper.

"When the sensor information and the robot state reach a trigger condition, the state
switching mechanism automatically selects and triggers the corresponding formation
control algorithm." The supervisor of robot i reads a :class:`Situation` (composite
information: the quality of its UWB fix of the leader, the leader's visibility, liveness
and age, the formation error, lidar obstacles, the nearest robot, the neighbours' modes
from their broadcasts) and picks a mode:

=====================  ===============================================================
``leader_follower``    the leader's nominal mode: its task (track the reference path).
                       For followers only with ``supervisor.composite = false`` (or
                       pinned by ``fixed_mode``): ``control.follower_law``.
``l-phi``              follower, leader fix good: hold distance and bearing to the
                       leader (l-φ).
``l-l``                follower, the bearing to the leader is poor but distances are
                       good (the leader near the baseline's axis, NLOS-flagged or
                       dropped module ranges): hold the distances to the leader and to
                       the neighbour with the nearest slot (l-l).
``behaviour``          behaviour-based. Leader: task + obstacle avoidance (§4), while an
                       obstacle is inside the safety distance. Followers: goal +
                       formation keeping + collision avoidance, while the leader avoids,
                       another robot is too close, or the formation error is large.
``virtual_structure``  leaderless (followers): the leader is lost, silent too long, or
                       unseen (no UWB range to it); each robot holds its slot of the
                       reference path.
``new_leader``         leaderless alternative (``supervisor.leaderless``): the lowest
                       id among the robot and its held neighbours becomes the pinning
                       node.
=====================  ===============================================================

l-φ versus l-l (a labelled addition: the paper names the composite information but not
the rule). Both laws steer on a fix of robot i relative to others; the choice is the one
whose fix is better. l-φ's error across the line of sight is ``E_lφ = ρ σ_φ`` (ρ the
distance to the leader, σ_φ the bearing's 1-σ from the two-module geometry, eqs. (1)-(7)).
l-l places robot i from two distances, to the leader and to neighbour j, at angle γ
apart seen from i; its worst-direction sensing error is
``sqrt((σ_dL² + σ_dj² + σ_j²) / (2 (1 - |cos γ|)))`` (σ_d the distance 1-σ, σ_j j's own
position 1-σ, which l-l inherits), and its law corrects that direction with only
(1 - |cos γ|) of l-φ's stiffness, so ``E_ll`` is that error over (1 - |cos γ|). l-l is
entered when ``E_lφ > ll_enter_ratio E_ll`` and left when ``E_lφ < ll_exit_ratio E_ll``
(see :func:`ll_sigma`, :class:`FixWindow` and docs/paper.md for the numbers).

Chatter is prevented by hysteresis (separate enter and exit thresholds) and a minimum
dwell time; entries that protect the robot (an obstacle inside the safety distance, a
robot too close, the leader lost or unseen) are urgent and skip the dwell. Every switch is
counted and logged with its reason.

Pure: time comes from the situation.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Final, cast

import msgspec

from agents.uwb import PendingFix, RelativeFix
from protocol.messages import RobotRange
from protocol.scenario import AvoidanceSpec, SupervisorSpec

__all__ = [
    "FOLLOWING",
    "LEADERLESS",
    "MODES",
    "FixQuality",
    "FixWindow",
    "Situation",
    "Supervisor",
    "Switch",
    "fix_quality",
    "ll_sigma",
]

MODES: Final[tuple[str, ...]] = (
    "leader_follower",
    "l-phi",
    "l-l",
    "behaviour",
    "virtual_structure",
    "new_leader",
)
"""Supervisor modes (see the module docstring)."""

FOLLOWING: Final[frozenset[str]] = frozenset({"leader_follower", "l-phi", "l-l"})
"""Nominal modes: following the leader (no avoidance, not leaderless)."""

LEADERLESS: Final[frozenset[str]] = frozenset({"virtual_structure", "new_leader"})
"""Modes without the leader."""


class Situation(msgspec.Struct, frozen=True):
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
    lphi_sigma : float [m]
        E_lφ: l-φ's error across the line of sight to the leader, ρ σ_φ (0: perfect;
        NaN: not known yet, the current law is kept).
    ll_sigma : float [m]
        E_ll: the l-l alternative's worst-direction error (``inf``: l-l unavailable).
    leader_ranges : int
        Module ranges to the leader delivered this frame (of 4).
    leader_flagged : int
        Of them, flagged NLOS by the chip.
    leader_rejected : int
        Of them, rejected as inconsistent (outliers).
    leader_unseen_s : float [s]
        Time since the last UWB range to the leader.
    ll_blocked : str
        Why l-l is unavailable even with a good E_ll ("": it is available), e.g. its
        reference robot holds only distances to this robot: the pair could rotate about
        the leader unobserved.
    """

    t: float
    is_leader: bool
    heartbeat_s: float
    obstacle_distance: float = math.inf
    leader_lost: bool = False
    leader_age: float = math.inf
    leader_distance: float = math.inf
    formation_error: float = 0.0
    nearest_robot: float = math.inf
    neighbour_modes: dict[int, str] = {}  # msgspec copies an empty default per instance
    comm_range: float = math.inf
    lphi_sigma: float = 0.0
    ll_sigma: float = math.inf
    leader_ranges: int = 4
    leader_flagged: int = 0
    leader_rejected: int = 0
    leader_unseen_s: float = 0.0
    ll_blocked: str = ""


class Switch(msgspec.Struct, frozen=True):
    """One mode switch: when, from, to, why."""

    t: float
    old: str
    new: str
    reason: str

    def __str__(self) -> str:
        return f"{self.t:.1f} {self.old}->{self.new}: {self.reason}"


class FixQuality(msgspec.Struct, frozen=True):
    """How well one frame's UWB ranges fix another robot (:func:`fix_quality`).

    Attributes
    ----------
    distance : float [m]
        Centre distance (mean of the usable module ranges); ``inf`` if none.
    distance_info : float [1/m²]
        Information (1/σ²) of the distance this frame; 0 if none.
    bearing_info : float [1/rad²]
        Information of the bearing (eqs. (1)-(7) Jacobian at σ); 0 if none.
    ranges : int
        Module ranges delivered this frame.
    flagged : int
        Of them, flagged NLOS by the chip (not used).
    rejected : int
        Ranges of a fix inconsistent with the baseline beyond 3σ (outliers, not used).
    """

    distance: float = math.inf
    distance_info: float = 0.0
    bearing_info: float = 0.0
    ranges: int = 0
    flagged: int = 0
    rejected: int = 0


def fix_quality(
    fix: RelativeFix | None, ranges: list[RobotRange], peer: int, sigma: float
) -> FixQuality:
    """Quality of this frame's two-module fix of robot ``peer``.

    Parameters
    ----------
    fix : RelativeFix or None
        This frame's fix of ``peer`` (:attr:`agents.brain.Brain.fixes`; None: no fix).
    ranges : list of RobotRange
        This frame's module-to-module ranges (all peers; only ``peer``'s are counted).
    peer : int
    sigma : float [m]
        Range noise 1-σ.

    Returns
    -------
    FixQuality

    Notes
    -----
    Section 2 of the paper, eqs. (1)-(7). The bearing's information (1/σ²) is the fix's,
    from the Jacobian of eqs. (1)-(7) at σ (:func:`agents.uwb.relative_fix`); a fix
    clamped onto the baseline's line (the peer near its axis) gives no bearing. The
    distance needs no pair: every delivered range that is not NLOS-flagged measures the
    centre distance ρ = |DD'| to within l0 (each module sits l0/2 from its robot's
    centre; the triangle inequality), so its information is their count over σ², and a
    single range still counts where no fix can be made. A fix whose ranges violate the
    triangle inequality by more than 3σ is rejected (an outlier) with its ranges.
    """
    n = flagged = 0
    used: list[float] = []
    for r in ranges:
        if r.peer == peer and r.module < 2 and r.peer_module < 2:
            n += 1
            if r.nlos:
                flagged += 1
            else:
                d = r.range_m  # read once: a message's attribute is a generic lookup
                if math.isfinite(d):
                    used.append(d)
    sig2 = max(sigma, 1e-3) ** 2
    rejected, bearing_info = 0, 0.0
    if fix is not None and fix.inconsistency > 3.0 * math.sqrt(sig2):
        rejected = fix.ranges_used
    elif fix is not None and not fix.clamped:
        bearing_info = 1.0 / max(fix.bearing_sigma, 1e-9) ** 2
    usable = len(used) - rejected
    if usable <= 0:
        return FixQuality(ranges=n, flagged=flagged, rejected=rejected)
    return FixQuality(
        distance=fix.distance if fix is not None and not rejected else sum(used) / len(used),
        distance_info=usable / sig2,
        bearing_info=bearing_info,
        ranges=n,
        flagged=flagged,
        rejected=rejected,
    )


class FixWindow:
    """The information of a robot's fixes summed over the last ``frames`` frames.

    Parameters
    ----------
    frames : int
        Window length; Brain uses the formation loop's time constant k2/k1 over h (the
        loop averages its feedback over about that long, so that is the noise it sees).

    Notes
    -----
    σ of the mean of the window's fixes, ``1 / sqrt(Σ info)``: the noise the formation
    loop sees when it averages its feedback over the window. A frame may be added unscored
    (:meth:`add_unscored`): the supervisor reads the windows of two robots a frame out of
    every one ranged, so :func:`fix_quality` runs only on the frames of a window that is
    read, with the same result.
    """

    def __init__(self, frames: int) -> None:
        #: per frame its FixQuality, or the arguments of fix_quality until it is read
        self._q: deque[FixQuality | _Unscored] = deque(maxlen=max(frames, 1))
        #: how many of the newest frames are not scored yet (the others are)
        self._unscored = 0

    def add(self, q: FixQuality) -> None:
        """Add one frame's fix quality (eqs. (1)-(7) information, §3)."""
        if self._unscored:  # the unscored frames stay the newest ones
            self._scored()
        self._q.append(q)

    def add_unscored(
        self, fix: PendingFix | None, ranges: list[RobotRange], peer: int, sigma: float
    ) -> None:
        """Add one frame's fix (eqs. (1)-(7)), resolved and scored by :func:`fix_quality`
        once the window is read (§3)."""
        self._q.append((fix, ranges, peer, sigma))
        self._unscored += 1

    def _scored(self) -> deque[FixQuality]:
        """The window's qualities, oldest first, scoring the frames not scored yet."""
        q = self._q
        for k in range(len(q) - min(self._unscored, len(q)), len(q)):
            fix, ranges, peer, sigma = cast("_Unscored", q[k])
            q[k] = fix_quality(None if fix is None else fix.fix, ranges, peer, sigma)
        self._unscored = 0
        return cast("deque[FixQuality]", q)

    @property
    def full(self) -> bool:
        """The window holds ``frames`` frames: its σ are steady-state figures (§3)."""
        return len(self._q) == self._q.maxlen

    @property
    def distance_sigma(self) -> float:
        """σ of the centre distance ρ = |DD'| over the window [m] (``inf``: no information).

        Section 2 of the paper reads the distance from eq. (4), l, the distance from the
        own baseline's line; the run time uses ρ (:mod:`agents.uwb`).
        """
        total = sum(q.distance_info for q in self._scored())
        return 1.0 / math.sqrt(total) if total > 0.0 else math.inf

    @property
    def bearing_sigma(self) -> float:
        """σ of the bearing φ from the own centre D over the window [rad] (``inf``: none).

        Section 2 of the paper reads the angle θ of eq. (5), seen from module B; the run
        time uses φ from D (:mod:`agents.uwb` gives the relation).
        """
        total = sum(q.bearing_info for q in self._scored())
        return 1.0 / math.sqrt(total) if total > 0.0 else math.inf


#: the arguments of :func:`fix_quality` for a frame not scored yet (:class:`FixWindow`)
_Unscored = tuple[PendingFix | None, list[RobotRange], int, float]


def ll_sigma(
    sigma_dl: float, sigma_dj: float, sigma_j: float, gamma: float, stiffness: bool = True
) -> float:
    """Worst-direction 1-σ of robot i placed from two distances (the l-l alternative).

    Parameters
    ----------
    sigma_dl, sigma_dj : float [m]
        1-σ of the distances to the leader and to neighbour j.
    sigma_j : float [m]
        j's own position 1-σ (l-l inherits it along the line of sight to j).
    gamma : float [rad]
        Angle between the lines of sight to the leader and to j, seen from i.
    stiffness : bool
        Divide by the law's relative stiffness (1 - |cos γ|) (default); False: the
        sensing error alone (``supervisor.ll_stiffness = false``).

    Returns
    -------
    float [m]
        ``sqrt((σ_dL² + σ_dj² + σ_j²) / (2 (1 - |cos γ|))) / (1 - |cos γ|)``; ``inf``
        when collinear.

    Notes
    -----
    Sensing: two range rows u_L, u_j at angle γ; the covariance σ² (HᵀH)⁻¹ has
    eigenvalues σ² / (1 ± cos γ); the worse one, with σ² the mean of the two rows'
    variances. Control: the l-l law descends ½ Σ (|p_j| - d_j)², whose stiffness in that
    same weak direction is (1 - |cos γ|) k1 against l-φ's k1, so a disturbance that l-φ
    holds to δ, l-l holds to δ / (1 - |cos γ|). The sensing error is scaled by that
    factor to compare like with like with l-φ's lateral σ. The l-l alternative of §3
    (composite-information switching, a labelled addition: the paper gives no rule).
    """
    weak = 1.0 - abs(math.cos(gamma))
    if weak <= 1e-9:
        return math.inf
    sensing = math.sqrt((sigma_dl**2 + sigma_dj**2 + sigma_j**2) / (2.0 * weak))
    return sensing / weak if stiffness else sensing


class Supervisor:
    """Robot i's state-switching mechanism (§3).

    Parameters
    ----------
    spec : SupervisorSpec
        Dwell time, hysteresis thresholds, leaderless choice.
    avoidance : AvoidanceSpec
        Safety distances (obstacle and robot-robot) the entries and exits use.
    leader : bool
        The supervisor of the leader (its nominal mode is ``leader_follower``).

    Attributes
    ----------
    mode : str
        Current mode, one of :data:`MODES`.
    switches : int
        Switches so far.
    log : deque of Switch
        The latest ``spec.log_size`` switches (all of them: :attr:`switches`).
    """

    def __init__(
        self, spec: SupervisorSpec, avoidance: AvoidanceSpec, leader: bool = False
    ) -> None:
        self.spec = spec
        self.avoidance = avoidance
        #: followers pinned to one mode (the ablation); the leader keeps its own rules
        self.fixed = spec.fixed_mode if spec.fixed_mode and not leader else ""
        if leader:
            self.mode = "leader_follower"
        elif self.fixed:
            self.mode = self.fixed
        else:
            self.mode = "l-phi" if spec.composite else "leader_follower"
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
        if gone is None and s.leader_unseen_s > sp.leader_unseen_s:
            gone = f"leader unseen: no UWB range for {s.leader_unseen_s:.1f} s"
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
        return self._following(s, cur)

    def _following(self, s: Situation, cur: str) -> tuple[str, str, bool]:
        """The nominal follower mode: l-φ or l-l, on the quality of the leader fix.

        l-l is entered when l-φ's lateral error exceeds ``ll_enter_ratio`` times the l-l
        alternative's and left below ``ll_exit_ratio`` times (hysteresis); from any other
        mode the better of the two is taken (ratio 1).
        """
        sp = self.spec
        back = "leader back; " if cur in LEADERLESS else ""
        back += "formation recovered; " if cur == "behaviour" else ""
        if not sp.composite:
            return "leader_follower", back[:-2] or "nominal", False
        e_ll = s.ll_sigma
        if math.isnan(s.lphi_sigma):  # no steady-state fix quality yet: keep the law
            mode = cur if cur in ("l-phi", "l-l") else "l-phi"
            return mode, f"{back}fix quality not yet known", False
        ratio = s.lphi_sigma / e_ll if math.isfinite(e_ll) and e_ll > 0.0 else 0.0
        if cur == "l-l":
            limit = sp.ll_exit_ratio
        elif cur == "l-phi":
            limit = sp.ll_enter_ratio
        else:
            limit = 1.0
        seen = (
            f"l-phi lateral σ {s.lphi_sigma:.3f} m, l-l σ {e_ll:.3f} m; "
            f"{s.leader_ranges}/4 leader ranges, {s.leader_flagged} NLOS-flagged, "
            f"{s.leader_rejected} rejected"
        )
        if ratio > limit and s.ll_blocked:
            return "l-phi", f"{back}l-l unavailable: {s.ll_blocked} ({seen})", False
        if ratio > limit:
            return "l-l", f"{back}bearing poor: ratio {ratio:.2f} > {limit:g} ({seen})", False
        return "l-phi", f"{back}leader fix good: ratio {ratio:.2f} <= {limit:g} ({seen})", False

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
        if not self.spec.enabled or self.fixed:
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

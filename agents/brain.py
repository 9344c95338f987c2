"""One robot's brain: sensor frame in, command and (sometimes) a state broadcast out.

Pure: it sees only the messages it is given, the scenario and its own history; no clock,
no bus, no random state. The loop of Fig. 2 of the paper, once per UWB frame:

1. ranging → estimation: every ranged neighbour (with a limited N_i(t), every one near
   enough to be read, :meth:`Brain._kept`) is fixed in the body frame from the four
   module-to-module ranges (eqs. (1)-(7), :func:`agents.uwb.relative_fix`, in
   :attr:`Brain.fixes`) and tracked (:class:`agents.relative.RelativeTrack`, in
   :attr:`Brain.tracks`). With ``localisation.followers = "relative"`` (the built-in
   scenarios) a follower ranges no anchor: its laws see the neighbours where its tracks
   put them, and its own position is the leader's broadcast minus the tracked gap. With
   ``"anchors"`` the EKF (:mod:`agents.estimation`) fuses odometry, the anchor ranges and
   the module ranges to each neighbour placed where its last broadcast says (error
   coordinates of eq. (15) plus its scenario reference). The leader uses the anchors
   (``localisation.leader``);
2. topology (eqs. (9)-(10)): the neighbour set N_i(t) from this frame's ranges, the
   liveliness tokens and the held states; a_ij(t) from the measured distance; the
   pinning node (the leader) with c_i0;
3. the supervisor (§3) picks the mode from composite information (lidar, leader
   liveness/age/distance/visibility, the quality of the own UWB fix of the leader and
   of the l-l alternative, formation error, nearest robot, neighbours' modes);
4. the mode's formation algorithm (:mod:`agents.algorithms`: eq. (11) leader-follower,
   l-φ, l-l, behaviour-based with the §4 avoidance, virtual structure) gives u_i, with
   the delay τ <= h of eq. (11) if the scenario asks for one;
5. the trigger (eqs. (12)-(14)) decides whether to broadcast x̄_i, v̄_i (eq. (15)), and
   while the leader avoids an obstacle the acceleration ū_i too (held to second order by
   the neighbours, docs/design.md, "Manoeuvres"); a mode switch a neighbour reads is
   broadcast at once, whatever ``trigger.min_interval_s`` (:meth:`Brain._announces`;
   with ``trigger.switch_broadcast = "all"`` every switch).

Odd but well-formed input never raises: a sensor frame not newer than the last one
processed is dropped (:attr:`Brain.stale_frames`), a broadcast from an unknown robot or
dated beyond ``control.stale_s`` ahead of the own clock is refused
(:attr:`Brain.rejected_states`).

Without anchors the absolute position is not observable: each filter starts from the
robot's deployment slot (the scenario reference at the first frame, σ = the scenario's
initial scatter) and the inter-robot ranges keep the formation's shape while the whole
drifts with the odometry; the meaningful figure is then the formation error relative to
the leader. Hence the leader, which must follow a path in the world, uses the anchors,
and relative followers place themselves through it (docs/paper.md, "Eqs. (1)-(7) at run
time").
"""

from __future__ import annotations

import math
from collections.abc import Callable, KeysView
from typing import NamedTuple

import msgspec
import numpy as np
from numpy.typing import NDArray

from agents.algorithms import (
    Algorithm,
    BehaviourBased,
    ConsensusLaw,
    Context,
    Gains,
    LeaderFollowerLL,
    LeaderFollowerLPhi,
    Output,
    Peer,
    VirtualStructure,
    make_algorithm,
)
from agents.avoidance import Obstacle, lidar_obstacle
from agents.estimation import RangeEkf
from agents.formation import delayed_feedback, saturate
from agents.references import FrameReferences
from agents.relative import RelativeTrack, held_velocity_sigma, range_row, ranges_by_peer
from agents.supervisor import (
    LEADERLESS,
    FixWindow,
    Situation,
    Supervisor,
    Switch,
    fix_quality,
    ll_sigma,
)
from agents.topology import cap_total_weight, edge_weights, nearest_neighbours
from agents.trigger import (
    TriggerInput,
    deadband_per_sigma,
    delta_sigma,
    held_floats,
    hold_decay,
    make_trigger,
    resolve_deadband,
)
from agents.uwb import PendingFix, RelativeFix, measure_fix
from protocol.messages import Command, RobotRange, SensorFrame, StateBroadcast
from protocol.paths import Reference
from protocol.robot import module_offsets
from protocol.scenario import Scenario

__all__ = ["Brain", "Step"]

FloatArray = NDArray[np.float64]

_EYE2 = np.eye(2)
_EYE2.setflags(write=False)

# Stateless algorithms the modes share (the follower law is per brain).
_BEHAVIOUR = BehaviourBased()
_VIRTUAL = VirtualStructure()
_CONSENSUS = ConsensusLaw()
#: the supervisor's leader-following modes (§3) and their laws
_FOLLOWER_LAWS: dict[str, Algorithm] = {"l-phi": LeaderFollowerLPhi(), "l-l": LeaderFollowerLL()}
#: with N_i(t) limited to the k nearest (``control.max_neighbours``), the robots fixed and
#: tracked: the leader and the TRACK_MARGIN k nearest candidates (:meth:`Brain._kept`) ...
TRACK_MARGIN = 2
#: ... and those among them up to this long ago [s]: a frame without a robot's ranges (a
#: dropped exchange) or a noisy rank must not restart its track
TRACK_HOLD_S = 2.0


class Step(msgspec.Struct, frozen=True):
    """What one frame produced.

    Attributes
    ----------
    command : Command
        u_i for this frame (eq. (8), (11)).
    broadcast : StateBroadcast or None
        The state to publish if the trigger fired (eq. (14)).
    x_bar : (2,) [m, world]
        Own error-coordinate position, eq. (15).
    switch : Switch or None
        The supervisor's mode switch at this frame (§3).
    """

    command: Command
    broadcast: StateBroadcast | None
    x_bar: FloatArray
    switch: Switch | None = None


class _Estimate(msgspec.Struct, frozen=True):
    """The own state of this frame in error coordinates (eq. (15)) and its 1-σ."""

    x_bar: FloatArray  #: (2,) [m, world]
    v_bar: FloatArray  #: (2,) [m/s, world]
    sigma_x: float  #: [m]
    sigma_v: float  #: [m/s]


class _Member(NamedTuple):
    """A robot of N_i(t) this frame, as the supervisor and the trigger read it."""

    robot: int
    state: StateBroadcast  #: its fresh held broadcast (:meth:`Brain._fresh`)
    weight: float  #: a_ij(t) of eq. (9), > 0
    distance: float  #: measured centre distance [m]


class _Topology:
    """This frame's neighbourhood (eqs. (9)-(10)).

    Parameters
    ----------
    distances : dict[int, float]
        Measured centre distance to each ranged robot [m].
    members : list of _Member
        N_i(t) with a_ij(t), the leader apart, by robot id.
    leader : Peer or None
        The pinning node's held state (None: lost or stale).
    peers : callable
        Builds the :class:`Peer` of each member (:meth:`Brain._peer`).

    Notes
    -----
    :attr:`neighbours`, N_i(t)'s held states as the laws take them (small arrays), are
    built on first read: the supervisor reads the members' ids and modes only, and the
    l-φ law, the followers' usual one, the leader alone.
    """

    def __init__(
        self,
        distances: dict[int, float],
        members: list[_Member],
        leader: Peer | None,
        peers: Callable[[list[_Member]], list[Peer]],
    ) -> None:
        self.distances, self.members, self.leader = distances, members, leader
        self._peers = peers
        self._neighbours: list[Peer] | None = None

    @property
    def neighbours(self) -> list[Peer]:
        """N_i(t) with a_ij(t) as :class:`Peer` (the leader apart), built once."""
        if self._neighbours is None:
            self._neighbours = self._peers(self.members)
        return self._neighbours


class Brain:
    """The pure decision core of agent ``robot`` (Fig. 2 of the paper).

    Parameters
    ----------
    scenario : Scenario
    robot : int
        0 is the leader; it tracks the reference path. 1..N-1 are followers.
    references : FrameReferences, optional
        Every robot's formation reference by frame time, shared by the robots one
        process hosts (:mod:`agents.references`); by default the brain's own.

    Attributes
    ----------
    trigger : Trigger
        The broadcast rule of eqs. (12)-(14) chosen in the scenario.
    ekf : RangeEkf
        The estimator.
    supervisor : Supervisor
        The state-switching mechanism of §3.
    sources : list of str
        Sensing sources used so far ("anchors", "robots", "odometry", "lidar").
    relative : bool
        A follower on its own two-module fixes (``localisation.followers = "relative"``).
    fixes : dict[int, RelativeFix]
        This frame's fix of each ranged neighbour (eqs. (1)-(7)), made in estimation
        (resolved on reading: :class:`agents.uwb.PendingFix`); with
        ``control.max_neighbours`` set, of those :meth:`_kept` names only.
    tracks : dict[int, RelativeTrack]
        The tracking filter of each neighbour's relative position (world axes); with
        ``control.max_neighbours`` set, of those :meth:`_kept` names only.
    stale_frames : int
        Sensor frames dropped because their frame number or time was not newer than
        the last one processed (a duplicate or reordered frame).
    rejected_states : int
        Broadcasts refused: from a robot id outside the scenario, or dated more than
        ``control.stale_s`` ahead of this robot's clock.

    Raises
    ------
    ValueError
        A robot id outside the scenario (the scenario itself was validated at load,
        e.g. eq. (11)'s 0 <= τ <= h).
    """

    def __init__(
        self, scenario: Scenario, robot: int, references: FrameReferences | None = None
    ) -> None:
        if not 0 <= robot < scenario.robots:
            raise ValueError(f"robot id {robot} is outside 0..{scenario.robots - 1}")
        ctl = scenario.control
        self.scenario = scenario
        self.robot = robot
        trig = resolve_deadband(scenario.trigger, scenario.robots)
        self.trigger = make_trigger(trig, scenario.period_s, hold_decay(trig, robot))
        #: a neighbour's trigger dead-band per unit of its σ_x (:meth:`_law_v_bar`)
        self._band = deadband_per_sigma(trig)
        self.ekf = RangeEkf(
            range_sigma=max(scenario.uwb.sigma_m, 1e-3),
            odom_sigma=max(scenario.odometry.sigma_v, 1e-3),
            accel_sigma=scenario.estimator.process_accel_sigma,
            gate_sigmas=scenario.estimator.gate_sigmas,
        )
        loc = scenario.localisation
        #: a follower on its own two-module fixes of its neighbours (no anchor range)
        self.relative = robot != 0 and loc.followers == "relative"
        use_anchors = loc.leader == "anchors" if robot == 0 else not self.relative
        anchors = scenario.arena.anchors if use_anchors else []
        self.anchors = np.asarray(anchors, dtype=np.float64).reshape(-1, 2)
        #: this frame's two-module fix of each ranged neighbour (eqs. (1)-(7)), by robot
        self._fixes: dict[int, PendingFix] = {}
        #: the tracking filter of each neighbour's relative position, by robot
        self.tracks: dict[int, RelativeTrack] = {}
        self._t_fix: float | None = None
        #: neighbours' last two broadcasts (what :meth:`_held` holds), newest last
        self.held: dict[int, tuple[StateBroadcast | None, StateBroadcast]] = {}
        self.lost: set[int] = set()
        self._resync = False  #: a lost neighbour came back: broadcast at the next frame
        self.seq = 0
        self.supervisor = Supervisor(scenario.supervisor, scenario.avoidance, leader=robot == 0)
        #: per ranged robot: its fixes' information over the loop's time constant k2/k1
        self._fix_frames = max(1, round(ctl.k2 / ctl.k1 / scenario.period_s))
        self._fix_windows: dict[int, FixWindow] = {}
        self._leader_seen_t: float | None = None
        self.law = make_algorithm(ctl.follower_law)
        self.lidar_carrier = robot in scenario.lidar.carriers
        self._u = np.zeros(2)
        self._fb_prev = np.zeros(2)
        self._fb_hold = np.zeros(2)
        self._t: float | None = None
        self._t0: float | None = None
        self._frame: int | None = None
        self._used: set[str] = {"odometry"}
        self.obstacle: Obstacle | None = None
        self.stale_frames = 0
        self.rejected_states = 0
        #: formation references of this frame, by robot (evaluated once per frame)
        self._refs: dict[int, Reference] = {}
        #: every robot's reference by frame time, shared with the robots hosted beside it
        self._references = FrameReferences(scenario) if references is None else references
        #: this frame's robot ranges by ranged robot (grouped once per frame)
        self._groups: dict[int, list[RobotRange]] | None = None
        #: this frame's measured distances and N_i(t) candidates (once per frame)
        self._dist: dict[int, float] | None = None
        self._cands: list[tuple[int, StateBroadcast, float]] | None = None
        #: limited N_i(t): when each robot was last among those to track (:meth:`_kept`)
        self._kept_t: dict[int, float] = {}
        self._kept_now: set[int] | None = None
        #: :meth:`_leader_shrunk` of this frame: (broadcast, frame time, its Peer)
        self._lead_memo: tuple[StateBroadcast, float | None, Peer] | None = None
        #: :meth:`_slot_gap` by robot pair, :meth:`_ll_reference` by robot (both static)
        self._slot_gaps: dict[tuple[int, int], float] = {}
        self._ll_refs: dict[int, int | None] = {}
        #: :meth:`_hold` of this frame, by robot: (the broadcast held, its held floats)
        self._holds: dict[int, tuple[StateBroadcast, tuple[float, float, float, float]]] = {}
        #: what :meth:`_hold` reads of the scenario for every neighbour, looked up once:
        #: the horizon [s] and the decay T [s] of the leader's and the followers' holds
        self._hold_horizon_s = scenario.trigger.hold_horizon_s
        self._hold_decay_s = (hold_decay(scenario.trigger, 0), hold_decay(scenario.trigger, 1))
        #: :meth:`_fresh` of this frame, by robot
        self._fresh_frame: SensorFrame | None = None
        self._fresh_states: dict[int, StateBroadcast | None] = {}
        self._gains = Gains.from_spec(ctl, scenario.avoidance)

    # ------------------------------------------------------------------ shell interface

    @property
    def triggers(self) -> int:
        """State broadcasts fired so far (heartbeats and mode broadcasts included).

        Notes
        -----
        The trigger instants t_k of eq. (14) of the paper.
        """
        return self.seq

    @property
    def heartbeats(self) -> int:
        """Broadcasts fired by the maximum silence (the guarded rule of eq. (14))."""
        return int(self.trigger.counts.get("heartbeat", 0))

    @property
    def mode(self) -> str:
        """The supervisor's current mode (§3)."""
        return self.supervisor.mode

    @property
    def mode_switches(self) -> int:
        """Mode switches so far (§3; Tables 1-3 of the paper count them)."""
        return self.supervisor.switches

    @property
    def switch_log(self) -> list[str]:
        """The latest switches as ``"t old->new: reason"`` strings (§3)."""
        return [str(s) for s in self.supervisor.log]

    @property
    def rejected_ranges(self) -> int:
        """UWB ranges rejected by the estimator's innovation gate (§2, Fig. 2)."""
        return self.ekf.rejected

    @property
    def dropped(self) -> int:
        """Input dropped here: stale sensor frames plus refused broadcasts (Fig. 2 inputs)."""
        return self.stale_frames + self.rejected_states

    @property
    def sources(self) -> list[str]:
        """Sensing sources used so far, in a fixed order (Fig. 2 of the paper)."""
        return [s for s in ("anchors", "robots", "odometry", "lidar") if s in self._used]

    @property
    def fixes(self) -> dict[int, RelativeFix]:
        """This frame's fix of each ranged neighbour (eqs. (1)-(7)), by robot."""
        return {j: pending.fix for j, pending in self._fixes.items()}

    def receive(self, msg: StateBroadcast) -> None:
        """Hold a neighbour's broadcast if it is newer than the one held.

        Parameters
        ----------
        msg : StateBroadcast

        Notes
        -----
        The held state between trigger instants of eq. (14) of the paper, held as
        ``trigger.hold`` holds it (:meth:`_held`: zero-order in the paper, a follower's
        decaying by default). Newer means a higher sequence number *or* a later frame: a
        restarted agent numbers its broadcasts from 1 again, and one broadcast with an
        absurd sequence number must not silence its robot for good. The own broadcasts
        (echoed by the subscription) are ignored; one from a robot outside the scenario,
        or dated more than ``control.stale_s`` ahead of this robot's clock, is refused and
        counted in :attr:`rejected_states`.
        """
        j = msg.robot
        if j == self.robot:
            return
        self._fresh_frame = None
        if j >= self.scenario.robots or self._future(msg):
            self.rejected_states += 1
            return
        old = self.held.get(j)
        if old is None:
            self.held[j] = (None, msg)
        elif msg.seq > old[1].seq or msg.frame > old[1].frame:
            self.held[j] = (old[1], msg)

    def _future(self, msg: StateBroadcast) -> bool:
        return self._t is not None and msg.t > self._t + self.scenario.control.stale_s

    def held_state(self, robot: int, frame: int) -> StateBroadcast | None:
        """Neighbour ``robot``'s newest broadcast from before ``frame``.

        Parameters
        ----------
        robot : int
        frame : int

        Returns
        -------
        StateBroadcast or None

        Notes
        -----
        The held x̄_j(t_k^j) of eqs. (11) and (14). A neighbour's broadcast for frame k
        may arrive before this robot's own frame k (it raced the sim's sensor frame);
        using only broadcasts of earlier frames keeps lockstep runs identical on every
        transport. Of the two broadcasts held, the one of the latest such frame is used
        (the last received on a tie).
        """
        pair = self.held.get(robot)
        if pair is None:
            return None
        best: StateBroadcast | None = None
        for st in pair:
            if st is not None and st.frame < frame and (best is None or st.frame >= best.frame):
                best = st
        return best

    def holds(self, seqs: list[tuple[int, int]]) -> bool:
        """Whether every (robot, seq) broadcast a lockstep frame names has been received.

        Parameters
        ----------
        seqs : list of (robot, seq)
            :attr:`protocol.messages.SensorFrame.state_seqs`.

        Notes
        -----
        The hold of eq. (14) (:meth:`_held`) must hold the same values on every transport: a
        neighbour's broadcast for frame k-1 is published before its command, but may
        arrive after the sim's frame k. Robots outside the scenario, this robot and lost
        robots are not waited for.
        """
        for j, seq in seqs:
            if j == self.robot or j in self.lost or j >= self.scenario.robots:
                continue
            pair = self.held.get(j)
            if pair is None or pair[1].seq < seq:
                return False
        return True

    def mark_lost(self, robot: int) -> None:
        """A neighbour's liveliness token went away: stop using its held state.

        Parameters
        ----------
        robot : int

        Notes
        -----
        Liveness in the neighbour sets N_i(t) of eqs. (9) and (11); the leader's loss is
        composite information for the supervisor (§3).
        """
        self.lost.add(robot)
        self._fresh_frame = None

    def mark_alive(self, robot: int) -> None:
        """A lost neighbour's liveliness token is back: use its broadcasts again.

        Parameters
        ----------
        robot : int

        Notes
        -----
        The neighbour sets N_i(t) of eqs. (9) and (11) are time-varying: a robot may
        rejoin (e.g. its agent restarted; its broadcasts are accepted again by
        :meth:`receive`), and this robot broadcasts its state at its next frame (reason
        "rejoin"), so that the newcomer holds it without waiting for the trigger.
        """
        if robot in self.lost:
            # A rejoining robot holds nothing of ours: broadcast at the next frame.
            self._resync = True
        self.lost.discard(robot)
        self._fresh_frame = None

    # ------------------------------------------------------------------------ the loop

    def _ref(self, robot: int) -> Reference:
        """Robot ``robot``'s formation reference at this frame (cached for the frame)."""
        ref = self._refs.get(robot)
        if ref is None:
            pos, vel, acc, psi = self._every_ref()
            ref = self._refs[robot] = Reference(pos[robot], vel[robot], acc[robot], psi)
        return ref

    def _ref_floats(self, robot: int) -> tuple[float, float, float, float]:
        """Robot ``robot``'s reference position and velocity at this frame as floats,
        ``(x, y, vx, vy)`` (:meth:`agents.references.FrameReferences.floats_at`, converted
        once a frame for the robots of the process)."""
        assert self._t is not None
        pos, vel = self._references.floats_at(self._t)  # kept there for the frame's t
        p, v = pos[robot], vel[robot]  # indexed: compiled, unpacking a list iterates it
        return p[0], p[1], v[0], v[1]

    def _every_ref(self) -> Reference:
        """Every robot's reference at this frame, (N, 2) rows, in one pass (once a frame)."""
        assert self._t is not None
        return self._references.at(self._t)  # kept there for the frame's t

    def _by_peer(self, frame: SensorFrame) -> dict[int, list[RobotRange]]:
        """This frame's robot ranges by ranged robot (grouped once for the frame)."""
        if self._groups is None:
            self._groups = ranges_by_peer(frame.robot_ranges, self.robot)
        return self._groups

    def step(self, frame: SensorFrame) -> Step | None:
        """Process one sensor frame; return the command and, if the trigger fired, a state.

        Parameters
        ----------
        frame : SensorFrame
            This robot's ranges, odometry, heading and (lidar carriers) scan at t_k.

        Returns
        -------
        Step or None
            None: the frame was not newer (frame number and time) than the last one
            processed; it is dropped and counted in :attr:`stale_frames`.

        Notes
        -----
        Fig. 2 of the paper, one pass (see the module docstring), as a pipeline of
        phases that return values: estimation (§2, :meth:`_estimated`), neighbour sets
        (eqs. (9)-(10), :meth:`_topology`), supervisor (§3, :meth:`_situation`),
        formation algorithm (eq. (11), §3, §4, :meth:`_control`), trigger (eqs.
        (12)-(14)) and broadcast in error coordinates (eq. (15), :meth:`_broadcast`),
        command (:meth:`_command`).
        """
        if not self._advance(frame):
            return None
        ref = self._ref(self.robot)
        est = self._estimated(frame, ref)
        topo = self._topology(frame)
        self.obstacle = self._obstacle(frame)
        if not self.ekf.initialised:
            # No fix yet: hold still rather than steer on nothing.
            self._u = np.zeros(2)
            return Step(Command(self.robot, frame.frame, (0.0, 0.0), self.seq), None, est.x_bar)
        switch = self.supervisor.update(self._situation(frame, est.x_bar, topo))
        out = self._control(ref, est, topo)
        fb = out.u - ref.acceleration
        broadcast = self._broadcast(frame, est, topo, out, switch)
        if broadcast is not None:
            self._fb_hold = fb
        return Step(self._command(frame, ref, fb), broadcast, est.x_bar, switch)

    # ------------------------------------------------------------------ the frame's phases

    def _advance(self, frame: SensorFrame) -> bool:
        """Take the frame's time, predict the EKF to it; False for a stale frame."""
        t = frame.t
        if self._t is not None and self._frame is not None:
            if frame.frame <= self._frame or not t > self._t:
                self.stale_frames += 1
                return False
            self.ekf.predict(self._u, t - self._t)
        self._t, self._frame = t, frame.frame
        self._refs = {}
        self._holds = {}
        self._groups = None
        self._dist = None
        self._cands = None
        self._kept_now = None
        if self._t0 is None:
            self._t0 = t
            self._drop_future()
        return True

    def _estimated(self, frame: SensorFrame, ref: Reference) -> _Estimate:
        """1. Estimation (§2): the own state in error coordinates (eq. (15)), with its σ.

        x̄ and v̄ are taken against ``ref``, the scenario's reference path plus the own
        offset (x_0(t) + x_di, v_0(t) + ẋ_di), not against robot 0's state.
        """
        self._estimate(frame, ref)
        ekf = self.ekf
        return _Estimate(
            x_bar=ekf.position - ref.position,
            v_bar=ekf.velocity - ref.velocity,
            sigma_x=ekf.sigma_position,
            sigma_v=ekf.sigma_velocity,
        )

    def _topology(self, frame: SensorFrame) -> _Topology:
        """2. Topology (eqs. (9)-(10)): measured distances, N_i(t) and the pinning node."""
        dist = self._distances(frame)
        members, leader = self._peers(frame, dist)
        return _Topology(dist, members, leader, self._neighbour_peers)

    def _obstacle(self, frame: SensorFrame) -> Obstacle | None:
        """The nearest obstacle in this frame's lidar scan (lidar carriers, §4)."""
        if frame.lidar is None or not self.lidar_carrier:
            return None
        self._used.add("lidar")
        return lidar_obstacle(frame.lidar, frame.heading, self.scenario.avoidance.safety_distance_m)

    def _trigger_input(
        self, frame: SensorFrame, est: _Estimate, topo: _Topology, out: Output
    ) -> TriggerInput:
        """5a. The trigger's signals, with σ of δ (eq. (11)) if the rule reads it (the eq14
        rule's ε; 0 otherwise)."""
        sdx, sdv = (
            self._delta_sigmas(frame, est, topo) if self.trigger.reads_delta_sigma else (0.0, 0.0)
        )
        return TriggerInput(
            t=frame.t,
            delta_x=out.delta_x,
            delta_v=out.delta_v,
            state_x=est.x_bar,
            state_v=est.v_bar,
            sigma_x=est.sigma_x,
            sigma_v=est.sigma_v,
            sigma_delta_x=sdx,
            sigma_delta_v=sdv,
            state_u=self._manoeuvre(out),
        )

    def _delta_sigmas(
        self, frame: SensorFrame, est: _Estimate, topo: _Topology
    ) -> tuple[float, float]:
        """σ of δ_ix and δ_iv (eq. (11), :func:`agents.trigger.delta_sigma`) this frame.

        The broadcasts carry σ_x only: the neighbours' σ_v is taken as the own one.
        """
        nb = topo.members
        weights = [m.weight for m in nb]
        # N_i(t) and a pinning leader hold fresh states (_peers): _fresh's, remembered.
        held_sx = [m.state.sigma_x for m in nb]
        pinned = topo.leader is not None and self.mode != "virtual_structure"
        lead = self._fresh(0, frame) if pinned else None
        pin_sx = 0.0 if lead is None else lead.sigma_x
        pin = self.scenario.control.pinning
        sv = est.sigma_v
        return (
            delta_sigma(est.sigma_x, weights, held_sx, pin, pin_sx),
            delta_sigma(sv, weights, [sv] * len(weights), pin, sv if pinned else 0.0),
        )

    def _manoeuvre(self, out: Output) -> FloatArray | None:
        """ū_i to announce: the own acceleration beyond the reference's, while manoeuvring.

        The leader announces it in behaviour-based avoidance (§4), a follower in
        behaviour-based mode while the leader's held broadcast announces one (it goes with
        the leader's swerve); with ``trigger.hold = "zero"`` nobody does. Neighbours then
        hold the state to second order (:func:`agents.trigger.hold`) and followers feed the
        leader's ū_0 forward. Otherwise None: while a robot tracks its path or slot its
        deviation is mostly estimation noise (:meth:`_shrunk`), and extrapolating it
        costs messages (pinned behaviour-based in `circle`: 159 instead of 79).
        """
        if self.mode != "behaviour" or self.scenario.trigger.hold == "zero":
            return None
        if self.robot != 0 and not self._leader_manoeuvres():
            return None
        return out.u - self._ref(self.robot).acceleration

    def _leader_manoeuvres(self) -> bool:
        """Whether the leader's held broadcast announces a manoeuvre ū_0 (§4)."""
        lead = self.held_state(0, self._frame or 0)
        return lead is not None and lead.u_bar is not None

    def _broadcast(
        self,
        frame: SensorFrame,
        est: _Estimate,
        topo: _Topology,
        out: Output,
        switch: Switch | None,
    ) -> StateBroadcast | None:
        """5. The trigger (eqs. (12)-(14)): the state to broadcast (eq. (15)), or None."""
        inp = self._trigger_input(frame, est, topo, out)
        firing = self.trigger.decide(inp)
        if firing is None and switch is not None and self._announces(switch, inp):
            # At once, whatever min_interval_s: neighbours switch on our mode.
            firing = self.trigger.force(inp, "mode")
        if firing is None and self._resync:
            firing = self.trigger.force(inp, "rejoin")
        if firing is None:
            return None
        self._resync = False
        self.seq += 1
        x_bar, v_bar, u_bar = est.x_bar, est.v_bar, inp.state_u
        return StateBroadcast(
            robot=self.robot,
            seq=self.seq,
            frame=frame.frame,
            t=frame.t,
            x_bar=(float(x_bar[0]), float(x_bar[1])),
            v_bar=(float(v_bar[0]), float(v_bar[1])),
            sigma_x=est.sigma_x,
            mode=self.mode,
            reason=firing.reason,
            heading=float(frame.heading),
            u_bar=None if u_bar is None else (float(u_bar[0]), float(u_bar[1])),
        )

    def _announces(self, switch: Switch, inp: TriggerInput) -> bool:
        """Whether ``switch`` is broadcast at once (``trigger.switch_broadcast``), ``inp``
        the trigger's input of the frame.

        Notes
        -----
        §3: neighbours read a robot's mode in three places only: the followers follow the
        leader's, count their neighbours in a leaderless mode (the supervisor's majority
        rule), and a follower leaves l-l while its l-l peer is in l-l on it
        (:meth:`_fix_quality`): robot k reads robot j's l-l only if j < k and k is j's l-l
        reference (:meth:`_ll_reference`), so a follower whose reference has a higher id
        announces its l-l switches. And they hold a robot's state to second order while
        its broadcast announces a manoeuvre ū (:meth:`_manoeuvre`): a switch into or out
        of behaviour-based mode that starts or ends one is announced, or the neighbours
        would extrapolate an acceleration it no longer makes (`obstacle`, seeds 1-8:
        without this clause a formation error of 0.0771 m, with it 0.0759 m, every switch
        at once 0.0760 m; docs/performance.md, "Announcing a switch"). With ``"read"``
        only those switches go out at once; a follower's others (l-l with a lower-id
        reference, l-φ, behaviour-based mode without a manoeuvre) wait for its next
        broadcast, which carries the mode. From 30 robots up, where followers switch up to
        three times as often as at 10, the switches' broadcasts are what took the messages
        above 0.02 of periodic (README, "Bandwidth").
        """
        if self.scenario.trigger.switch_broadcast == "all" or self.robot == 0:
            return True
        if {switch.old, switch.new} & LEADERLESS:
            return True
        last = self.trigger.last
        if last is not None and (last.state_u is None) != (inp.state_u is None):
            return True
        if "l-l" not in (switch.old, switch.new):
            return False
        k = self._ll_reference(self.robot)
        return k is not None and self.robot < k

    def _command(self, frame: SensorFrame, ref: Reference, fb: FloatArray) -> Command:
        """6. u_i: the feedback sampled (eq. (11)), delayed by τ, saturated (eq. (8))."""
        sc = self.scenario
        ctl = sc.control
        if ctl.sample == "trigger":
            fb = self._fb_hold
        fb_now = delayed_feedback(fb, self._fb_prev, ctl.delay_s, sc.period_s)
        self._fb_prev = fb
        u = saturate(ref.acceleration + fb_now, sc.dynamics.max_accel)
        self._u = u
        return Command(self.robot, frame.frame, (float(u[0]), float(u[1])), self.seq)

    def _drop_future(self) -> None:
        """Refuse broadcasts held from before the first frame that are dated too far ahead."""
        for j, pair in list(self.held.items()):
            kept = [st for st in pair if st is not None and not self._future(st)]
            self.rejected_states += sum(st is not None for st in pair) - len(kept)
            if not kept:
                del self.held[j]
            else:
                self.held[j] = (kept[0] if len(kept) == 2 else None, kept[-1])

    def _estimate(self, frame: SensorFrame, ref: Reference) -> None:
        """Fuse this frame's anchor ranges, odometry and inter-robot ranges (§2, Fig. 2).

        Notes
        -----
        Anchors (if this robot uses them) and odometry: :meth:`RangeEkf.update`; without
        anchors the filter starts from the deployment slot (:meth:`RangeEkf.start_at`).
        Followers then fix and track the ranged neighbours (:meth:`_fix_neighbours`); in
        relative mode they place themselves through the leader (:meth:`_place_by_leader`),
        in anchor mode they fuse the module-to-module ranges to every held neighbour
        (:meth:`RangeEkf.update_peers`). The leader does neither (its information would
        come back to it through the followers).
        """
        sc = self.scenario
        odom = np.asarray(frame.odom_v, dtype=np.float64)
        if not self.ekf.initialised and not len(self.anchors):
            self.ekf.start_at(ref.position, max(sc.formation.initial_error_m, 0.05))
        n_anchors = len(self.anchors)
        # Own module offsets: for anchor ranges and, in anchor mode, inter-robot ranges.
        offs = (
            module_offsets(frame.heading, sc.uwb.baseline_m)
            if n_anchors or not self.relative
            else None
        )
        rows = [
            (r.module, r.anchor, r.range_m)
            for r in (frame.anchor_ranges if n_anchors else ())
            if r.anchor < n_anchors and r.module < 2
        ]
        if rows:
            assert offs is not None
            idx = np.array([(m, a) for m, a, _ in rows], dtype=np.int64)
            rng = np.array([r for _, _, r in rows], dtype=np.float64)
            self.ekf.update(self.anchors[idx[:, 1]], rng, offs[idx[:, 0]], odom)
            self._used.add("anchors")
        else:
            self.ekf.update_odometry(odom)
        if self.robot == 0 or not self.ekf.initialised:
            return
        self._fix_neighbours(frame)
        if self.relative:
            self._place_by_leader(frame)
            return
        if not sc.estimator.use_robot_ranges:
            return
        assert offs is not None  # anchor mode
        peers, rngs, own_o, peer_o, var = [], [], [], [], []
        d2 = sc.trigger.deadband_sigmas**2
        # Each held neighbour once per frame: implied centre, module offsets, variance.
        where: dict[int, tuple[FloatArray, FloatArray, float] | None] = {}
        near = self._nearest(frame)
        for r in frame.robot_ranges:
            if r.module >= 2 or r.peer_module >= 2 or (near is not None and r.peer not in near):
                continue
            if r.nlos:  # flagged by the chip: its bias would pull the fix (as in relative mode)
                continue
            if r.peer not in where:
                where[r.peer] = self._held_peer(r.peer, frame, d2)
            held = where[r.peer]
            if held is None:
                continue
            peers.append(held[0])
            rngs.append(r.range_m)
            own_o.append(offs[r.module])
            peer_o.append(held[1][r.peer_module])
            var.append(held[2])
        if peers and self.ekf.update_peers(
            np.array(peers), np.array(rngs), np.array(own_o), np.array(peer_o), np.array(var)
        ):
            self._used.add("robots")

    def _fresh(self, j: int, frame: SensorFrame) -> StateBroadcast | None:
        """Neighbour j's held broadcast if it is alive and not older than ``stale_s``.

        Remembered for the frame (estimation, topology and trigger each ask it of every
        neighbour); :meth:`receive`, :meth:`mark_lost` and :meth:`mark_alive` forget it.
        """
        if frame is not self._fresh_frame:
            self._fresh_frame, self._fresh_states = frame, {}
        elif j in self._fresh_states:
            return self._fresh_states[j]
        st = None if j in self.lost else self.held_state(j, frame.frame)
        if st is not None and frame.t - st.t > self.scenario.control.stale_s:
            st = None
        self._fresh_states[j] = st
        return st

    def _fix_neighbours(self, frame: SensorFrame) -> None:
        """Fix each ranged neighbour from the own modules and track it (section 2).

        Notes
        -----
        Eqs. (1)-(7) of the paper on the four module ranges (:func:`agents.uwb.relative_fix`),
        the mirror decided by the neighbour's broadcast heading and the track's
        prediction; each fix then updates the neighbour's :class:`RelativeTrack`, which
        predicts with ``v_j - v_i`` (the neighbour's broadcast velocity, eq. (15), as
        :meth:`_track_v_bar` takes it, minus the own estimate). A neighbour not heard from
        moves with the own velocity, at ten times the velocity σ. New tracks start at the
        formation slots' difference. With a limited N_i(t) only the robots :meth:`_kept`
        names are fixed and tracked (the others' tracks and fix windows are dropped): at
        100 robots each follower ranges about 30, of which N_i(t) uses 6.
        """
        h = 0.0 if self._t_fix is None else frame.t - self._t_fix
        self._t_fix = frame.t
        groups = self._by_peer(frame)
        kept = self._kept(frame)
        ranged: set[int] | KeysView[int] = groups.keys()
        if kept is not None:
            self._forget(kept)
            ranged = ranged & kept
        self._predict_tracks(frame, h)
        self._fixes = {}
        sc = self.scenario
        # The same for every neighbour: looked up once a frame.
        l0, sigma, heading = sc.uwb.baseline_m, max(sc.uwb.sigma_m, 1e-3), frame.heading
        for j in sorted(k for k in ranged if k < sc.robots):
            ranges = range_row(groups[j])
            if ranges is None:
                continue
            track = self.tracks.get(j)
            if track is None:
                track = self.tracks[j] = self._new_track(j)
            st = self._fresh(j, frame)
            fix = measure_fix(
                ranges,
                l0,
                sigma,
                prior=track.prior(heading),  # resolved only if the fix is read
                peer_heading=None if st is None else st.heading - heading,
            )
            if fix is None:
                continue
            self._fixes[j] = fix
            if track.update(fix, heading) and self.relative:
                self._used.add("robots")

    def _predict_tracks(self, frame: SensorFrame, h: float) -> None:
        """Move every track over the ``h`` [s] since the last frame (section 2).

        Notes
        -----
        With ``v_j - v_i``: the neighbour's held velocity (:meth:`_track_v_bar`) plus its
        reference velocity, minus the own estimate, at the held velocity's σ for its age
        (:func:`agents.relative.held_velocity_sigma`); a neighbour without a fresh held
        state with the own velocity, at ten times the velocity σ.
        """
        sigma_v = self.scenario.localisation.velocity_sigma_m_s
        vox, voy = self.ekf.velocity.tolist()
        for j, tr in self.tracks.items():
            st = self._fresh(j, frame)
            if st is None:
                tr.predict((0.0, 0.0), h, 10.0 * sigma_v)
            else:
                _, _, rvx, rvy = self._ref_floats(j)
                svx, svy = self._track_v_bar(st)
                v_rel = (svx + rvx - vox, svy + rvy - voy)
                tr.predict(v_rel, h, held_velocity_sigma(sigma_v, self._age(st)))

    def _new_track(self, j: int) -> RelativeTrack:
        """A track of neighbour j from the formation slots' difference (section 2)."""
        loc = self.scenario.localisation
        slot = self._ref(j).position - self._ref(self.robot).position
        spread = 2.0 * self.scenario.formation.initial_error_m + 0.1
        return RelativeTrack(slot, spread, loc.velocity_sigma_m_s, loc.gate_sigmas)

    def _age(self, st: StateBroadcast) -> float:
        """How stale the velocity a track predicts neighbour ``st.robot`` with is [s].

        Notes
        -----
        A follower's: the age of its broadcast (:func:`agents.relative.held_velocity_sigma`
        grows its σ with it). The leader's track predicts with the reference's velocity,
        known at every instant, plus the leader's broadcast deviation soft-thresholded
        (:meth:`_track_v_bar`), which its own trigger keeps within its dead-band of what it
        sent: that does not go stale with silence, so it counts as one frame old. Grown
        with the age instead, its σ reached six times a fresh one's after 10 s of silence,
        the leader's track followed its noisy fixes instead of its prediction, and the
        followers lost a fifth of their accuracy against periodic broadcasting
        (docs/performance.md, "The decaying hold and the leader's track").
        """
        age = self._since(st)
        return min(age, self.scenario.period_s) if st.robot == 0 else age

    def _since(self, st: StateBroadcast) -> float:
        """Time from broadcast ``st`` to this frame [s] (0 before the first frame)."""
        return (st.t if self._t is None else self._t) - st.t

    def _forget(self, kept: set[int]) -> None:
        """Drop the tracks and fix windows of the robots that left :meth:`_kept`.

        Notes
        -----
        A robot coming back starts afresh, at the formation slots' difference
        (:meth:`_fix_neighbours`): a track not updated for a while has drifted with the
        held velocities anyway, and the frames it was not watched must not count in its
        fix window (§3).
        """
        for j in [j for j in self.tracks if j not in kept]:
            del self.tracks[j]
        for j in [j for j in self._fix_windows if j not in kept]:
            del self._fix_windows[j]

    def _place_by_leader(self, frame: SensorFrame) -> None:
        """Relative mode: the own position is the leader's minus the tracked gap to it.

        Notes
        -----
        Needed only by what steers on the own absolute position (the virtual structure,
        the behaviour-based goal, the trigger's x̄_i): the formation laws use the relative
        tracks directly. The leader's broadcast (eq. (15)) is soft-thresholded as in
        :meth:`_shrunk`.
        """
        st = self._fresh(0, frame)
        track = self.tracks.get(0)
        if st is None or track is None or track.updates == 0:
            return
        lead = self._leader_shrunk(st)
        cov = track.P + _EYE2 * st.sigma_x**2
        self.ekf.update_position(lead.position - track.r, cov)

    def _leader_shrunk(self, st: StateBroadcast) -> Peer:
        """The leader's held broadcast ``st``, soft-thresholded (:meth:`_shrunk`).

        Once per frame and broadcast: the track's prediction and the own placement both
        read it.
        """
        memo = self._lead_memo
        if memo is None or memo[0] is not st or memo[1] != self._t:
            peer = self._shrunk(self._peer(st, 0.0, math.inf, relative=False), st.sigma_x)
            memo = self._lead_memo = (st, self._t, peer)
        return memo[2]

    def _track_v_bar(self, st: StateBroadcast) -> tuple[float, float]:
        """v̄_j that neighbour j's track predicts with: held (:meth:`_held`: zero-order,
        decaying or second-order), the leader's soft-thresholded as the pinning term takes
        it (:meth:`_shrunk`).

        Notes
        -----
        A fix measures the distance well and the bearing poorly (section 2; at 2 m its
        bearing is worth ~1 m of lateral error), so a track's lateral position is mostly
        its prediction integrated over tens of seconds. A held v̄_0 is one noisy sample of
        the leader's velocity, kept for seconds while the leader tracks its reference,
        and dead-reckoning it drifted the tracks of the leader by 0.1-0.2 m (`obstacle`,
        seed 4); its soft-thresholded value is the reference's velocity until the leader
        really deviates.
        """
        if st.robot == 0:
            vx, vy = self._leader_shrunk(st).v_bar.tolist()
            return vx, vy
        _, _, vx, vy = self._hold(st)
        return vx, vy

    def _nearest(self, frame: SensorFrame) -> set[int] | None:
        """The ``control.max_neighbours`` nearest ranged robots (None: no limit)."""
        if not self.scenario.control.max_neighbours:
            return None
        dist = self._distances(frame)
        ids = sorted(dist)
        keep = nearest_neighbours([dist[j] for j in ids], self.scenario.control.max_neighbours)
        return {ids[k] for k in keep}

    def _held_peer(
        self, j: int, frame: SensorFrame, d2: float
    ) -> tuple[FloatArray, FloatArray, float] | None:
        """Neighbour j's implied centre, module offsets and position variance, or None.

        Anchor mode only: ranging against a held broadcast is only as good as the hold, so
        only broadcasts younger than ``estimator.peer_max_age_s`` are ranged against.
        """
        st = self._fresh(j, frame)
        if st is None or frame.t - st.t > self.scenario.estimator.peer_max_age_s:
            return None
        centre = self._held(st)[0] + self._ref(j).position
        offs = module_offsets(st.heading, self.scenario.uwb.baseline_m)
        return centre, offs, st.sigma_x**2 * (1.0 + d2 / 4.0)

    def _distances(self, frame: SensorFrame) -> dict[int, float]:
        """Measured centre distance to each ranged robot: the mean of its module ranges.

        Notes
        -----
        Section 2 of the paper: four ranges per robot pair; their mean estimates the
        centre distance ρ = |DD'| (D' the peer's centre) to within O(l0²/ρ), the
        well-determined part of a fix (not the l of eq. (4), the distance from the own
        baseline's line).
        """
        if self._dist is None:  # once per frame: the topology and the estimator read it
            robots = self.scenario.robots
            self._dist = {j: _mean(g) for j, g in self._by_peer(frame).items() if j < robots}
        return self._dist

    def _candidates(self, frame: SensorFrame) -> list[tuple[int, StateBroadcast, float]]:
        """The followers N_i(t) is drawn from: (robot, held state, distance), by robot id.

        Notes
        -----
        Eqs. (9) and (11): a follower ranged this frame within ``control.comm_range_m``,
        alive (liveliness) and with a held state younger than ``control.stale_s``
        (:meth:`_fresh`). Computed once per frame: :meth:`_peers` takes N_i(t) from it,
        and :meth:`_kept` the robots worth fixing and tracking before that.
        """
        if self._cands is None:
            dist = self._distances(frame)
            reach = self.scenario.control.comm_range_m
            cands = []
            # The ranged robots, by id: at hundreds of robots most held ones are not.
            for j in sorted(dist):
                d = dist[j]
                if j == 0 or not d <= reach or j not in self.held:
                    continue
                st = self._fresh(j, frame)
                if st is not None:
                    cands.append((j, st, d))
            self._cands = cands
        return self._cands

    def _kept(self, frame: SensorFrame) -> set[int] | None:
        """The robots whose fixes, tracks and fix quality something reads (None: all).

        Returns
        -------
        set of int or None
            With ``control.max_neighbours`` = k: the leader and the robots among the
            ``TRACK_MARGIN`` k nearest candidates of N_i(t) (:meth:`_candidates`) this
            frame or within the last ``TRACK_HOLD_S``, a superset of N_i(t); None without
            a limit (every ranged robot is fixed and tracked).

        Notes
        -----
        Eqs. (1)-(7) and the tracks of section 2 are needed only where something reads
        them: the laws of eq. (11) and the trigger read N_i(t) (:meth:`_peers`), relative
        followers place themselves through the leader's track (:meth:`_place_by_leader`),
        and the supervisor (§3) reads the fix quality of the leader and of a robot of
        N_i(t) (:meth:`_fix_quality`). A robot at rank k + 1..``TRACK_MARGIN`` k is
        tracked too, and a robot stays tracked for ``TRACK_HOLD_S`` after it last ranked
        there (a frame it was not ranged in, an outlying range), so that one entering
        N_i(t) brings a track and a full fix window rather than the formation slots'
        difference.
        """
        k = self.scenario.control.max_neighbours
        if not k:
            return None
        if self._kept_now is None:  # once per frame
            t, last = frame.t, self._kept_t
            cands = self._candidates(frame)
            for n in nearest_neighbours([d for _, _, d in cands], TRACK_MARGIN * k).tolist():
                last[cands[n][0]] = t
            last[0] = t
            for j in [j for j, tj in last.items() if t - tj > TRACK_HOLD_S]:
                del last[j]
            self._kept_now = set(last)
        return self._kept_now

    def _peers(
        self, frame: SensorFrame, dist: dict[int, float]
    ) -> tuple[list[_Member], Peer | None]:
        """N_i(t) with a_ij(t), and the leader's held state (the pinning node).

        Parameters
        ----------
        frame : SensorFrame
        dist : dict[int, float]
            Measured distances this frame, from :meth:`_distances`.

        Returns
        -------
        (members, leader)
            Followers ranged this frame within ``control.comm_range_m``, alive (liveliness)
            and with a fresh held state, with their weights from
            :func:`agents.topology.edge_weights` (those of weight 0 left out); and robot 0's
            held state if alive and fresh (ranged or not).

        Notes
        -----
        The time-varying neighbour set and weights of eqs. (9) and (11), and the pinning
        c_i0 of eq. (9). The leader (robot 0) follows only its reference (a_0j = 0).
        """
        if self.robot == 0:
            return [], None
        ctl = self.scenario.control
        leader: Peer | None = None
        st0 = self._fresh(0, frame)
        if st0 is not None:
            # The tracks' and the placement's (_leader_shrunk), at the measured distance.
            leader = msgspec.structs.replace(
                self._leader_shrunk(st0), distance=dist.get(0, math.inf)
            )
            if self._tracked(0):
                # Relative mode: its position from the own fixes, not its broadcast.
                leader = msgspec.structs.replace(leader, x_bar=self._tracked_x_bar(0))
        cands = self._candidates(frame)
        if ctl.max_neighbours:
            near = nearest_neighbours([c[2] for c in cands], ctl.max_neighbours)
            cands = [cands[k] for k in near]
        w = cap_total_weight(
            edge_weights(np.array([d for _, _, d in cands]), ctl.comm_range_m, ctl.weighting)
            * ctl.neighbour_weight,
            ctl.max_neighbour_weight,
        )
        members = [
            _Member(j, st, wj, d)
            for (j, st, d), wj in zip(cands, w.tolist(), strict=True)
            if wj > 0.0
        ]
        return members, leader

    def _neighbour_peers(self, members: list[_Member]) -> list[Peer]:
        """The held state of each member of N_i(t) as the laws take it (:meth:`_peer`).

        Notes
        -----
        Read within the frame (:attr:`_Topology.neighbours`): the holds, the tracks and the
        own estimate it places them with are this frame's.
        """
        return [self._peer(m.state, m.weight, m.distance) for m in members]

    def _shrunk(self, leader: Peer, sigma: float) -> Peer:
        """The leader's held state, soft-thresholded by its own uncertainty.

        Notes
        -----
        The pinning term c_i0 (x_i - x_0 - x_di) of eq. (11) needs the leader's position.
        While the leader tracks its reference, the reference itself (x̄_0 = 0) is the
        noise-free estimate of it, and the leader's broadcast deviation x̄_0 is mostly its
        estimation noise; once the leader leaves its reference (obstacle avoidance, §4)
        the deviation is real and the followers must follow it. The soft threshold
        ``x̄_0 max(0, 1 - d σ_0 / |x̄_0|)`` (d = ``trigger.deadband_sigmas``, σ_0 the
        leader's broadcast σ) does both, continuously; v̄_0 and ū_0 are scaled alike.
        """
        n = float(np.hypot(*leader.x_bar))
        thr = self.scenario.trigger.deadband_sigmas * sigma
        scale = max(0.0, 1.0 - thr / n) if n > 0.0 else 0.0
        return Peer(
            robot=leader.robot,
            x_bar=leader.x_bar * scale,
            v_bar=leader.v_bar * scale,
            ref=leader.ref,
            weight=leader.weight,
            distance=leader.distance,
            mode=leader.mode,
            u_bar=None if leader.u_bar is None else leader.u_bar * scale,
        )

    def _tracked(self, j: int) -> bool:
        """Relative mode and neighbour j's track was updated within ``control.stale_s``."""
        track = self.tracks.get(j)
        return (
            self.relative
            and track is not None
            and track.updates > 0
            and track.since_update <= self.scenario.control.stale_s
        )

    def _peer(self, st: StateBroadcast, weight: float, d: float, relative: bool = True) -> Peer:
        """What this robot holds of st.robot; in relative mode placed by its own track.

        Notes
        -----
        Relative mode (section 2 of the paper): ``x̄_j = x̂_i + r̂_ij - (x_0 + x_dj)``, so
        that every law's ``x_i - x_j`` is the tracked relative position ``-r̂_ij`` and the
        own absolute estimate cancels; v̄_j, the mode and the heading still come from
        the broadcast (eq. (15)), which a robot cannot measure, held as
        :meth:`_held` says.
        """
        j = st.robot
        xx, xy, vx, vy = self._hold(st)
        x_bar = self._tracked_x_bar(j) if relative and self._tracked(j) else np.array([xx, xy])
        return Peer(
            robot=j,
            x_bar=x_bar,
            v_bar=self._law_v_bar(st, np.array([vx, vy])),
            ref=self._every_ref().position[j],
            weight=weight,
            distance=d,
            mode=st.mode,
            u_bar=None if st.u_bar is None else np.array(st.u_bar, dtype=np.float64),
        )

    def _law_v_bar(self, st: StateBroadcast, v_held: FloatArray) -> FloatArray:
        """v̄_j the formation laws take of neighbour j's held broadcast ``st``.

        Parameters
        ----------
        st : StateBroadcast
            Neighbour j's held broadcast.
        v_held : (2,) [m/s, world]
            Its v̄_j as :meth:`_held` holds it now.

        Returns
        -------
        (2,) [m/s, world]
            ``v_held`` for the leader (its v̄_0 is :meth:`_shrunk`'s), for a broadcast that
            announced a manoeuvre ū_j, while the leader's held broadcast announces one, and
            with ``control.neighbour_velocity = "held"`` (the default). Otherwise,
            ``"bounded"``: ``v_held`` scaled down to a norm of at most ``b / τ``, τ the age of
            the broadcast and ``b = d σ_j`` the dead-band of j's trigger (d =
            ``trigger.deadband_sigmas``, σ_j its broadcast σ_x, times √2 with the
            ``"hold"`` dead-band); ``"reference"``: 0, the neighbour at its reference
            velocity.

        Notes
        -----
        A labelled engineering addition to eq. (11) of the paper, whose δ_iv =
        Σ_j a_ij (v̄_i - v̄_j) + c_i0 (v̄_i - v̄_0) (and l-l's damping v̄_i - mean v̄_j, §3)
        reads the neighbours' velocities. Between j's trigger instants (eqs. (12)-(14))
        the held v̄_j is one sample of j's velocity estimate, which the guarded rule lets
        drift by β‖δ_jv(t_k)‖ + d σ_v (≈ 0.04 m/s at σ_v ≈ 0.013 m/s) for up to the
        heartbeat; through k2 a held velocity error e_v acts like a position error of
        (k2 / k1) e_v (≈ 0.07 m with the default gains), and in relative mode v̄_j is
        the only held input of a follower neighbour to the law (its position comes from
        the own track, :meth:`_tracked_x_bar`). j's silence itself bounds its motion: its
        x̄_j has stayed within its threshold α‖δ_jx(t_k)‖ + b of x̄_j(t_k), so its mean v̄_j
        over the τ since is at most about b / τ while it tracks (α‖δ‖ is then ≈ 0.003 m,
        docs/paper.md); a held v̄_j beyond that is no longer j's velocity. Fresh (τ = h,
        periodic) it is left as it is (b / h ≈ 0.3 m/s), so periodic runs are unchanged.
        While the leader manoeuvres (§4) δ_j is large, b no longer bounds the threshold,
        and the held v̄_j is kept. The tracks of section 2 still predict with the held
        v̄_j (:meth:`_track_v_bar`): 0 there cost accuracy.

        Measured (`circle`, 10 robots, 60 s, memory, guarded; follower RMSE held →
        bounded, messages alike): seed 1 0.0628 → 0.0577 m, seed 2 0.0516 → 0.0526 m,
        seed 3 0.1035 → 0.0509 m (periodic 0.0454, 0.0458, 0.0489 m either way). An
        in-process oracle giving the laws the neighbours' current velocity estimates
        instead of the held ones brought seed 1 to 0.0578 m, the tracks alone 0.0594 m,
        both 0.0493 m. ``"reference"`` sends fewer messages (seed 1: 272 for 321) but
        costs periodic accuracy (seeds 2, 3: 0.0530, 0.0599 m).
        """
        how = self.scenario.control.neighbour_velocity
        if st.robot == 0 or st.u_bar is not None or how == "held":
            return v_held
        if how == "reference":
            return np.zeros(2)
        if self._leader_manoeuvres():
            return v_held
        tau = self._since(st)
        vx, vy = v_held.tolist()
        n = math.hypot(vx, vy)
        band = self._band * st.sigma_x
        if n * tau <= band:
            return v_held
        k = band / (n * tau)
        return np.array([vx * k, vy * k])

    def _tracked_x_bar(self, j: int) -> FloatArray:
        """Neighbour j's x̄_j placed by the own track: ``x̂_i + r̂_ij - (x_0 + x_dj)``."""
        # In floats (one per neighbour per frame), added in numpy's order: the same bits.
        ex, ey = self.ekf.position.tolist()
        rx, ry = self.tracks[j].xy
        fx, fy, _, _ = self._ref_floats(j)
        return np.array([ex + rx - fx, ey + ry - fy])

    def _held(self, st: StateBroadcast) -> tuple[FloatArray, FloatArray]:
        """(x̄_j, v̄_j) held now of broadcast ``st``: zero-order, decaying (``trigger.hold =
        "decay"``), or second-order if it announced a manoeuvre acceleration ū_j
        (:func:`agents.trigger.hold`)."""
        xx, xy, vx, vy = self._hold(st)
        return np.array([xx, xy]), np.array([vx, vy])

    def _hold(self, st: StateBroadcast) -> tuple[float, float, float, float]:
        """:meth:`_held` as floats (:func:`agents.trigger.held_floats`), once per frame and
        broadcast: a neighbour's track and the laws both read it."""
        j = st.robot
        memo = self._holds.get(j)
        if memo is not None and memo[0] is st:
            return memo[1]
        held = held_floats(
            st.x_bar,
            st.v_bar,
            st.u_bar,
            self._since(st),
            self._hold_horizon_s,
            self._hold_decay_s[j != 0],
            self.scenario.period_s,
        )
        self._holds[j] = (st, held)
        return held

    def _situation(self, frame: SensorFrame, x_bar: FloatArray, topo: _Topology) -> Situation:
        """Composite information for the supervisor (§3).

        Notes
        -----
        Besides the leader's liveness and age, the formation error, the nearest robot and
        the neighbours' modes: the quality of this robot's UWB fix of the leader and of
        the l-l alternative (:meth:`_fix_quality`), and how long the leader has gone
        without a single range (unseen).
        """
        sc = self.scenario
        t = frame.t
        dist, leader, members = topo.distances, topo.leader, topo.members
        held0 = self.held_state(0, frame.frame)
        # Never heard from: count the silence from this robot's first frame.
        since = held0.t if held0 is not None else (self._t0 if self._t0 is not None else t)
        age = t - since
        err = x_bar - leader.x_bar if leader is not None else x_bar
        alive = [d for j, d in dist.items() if j not in self.lost]
        modes = {m.robot: m.state.mode for m in members}
        if leader is not None:
            modes[0] = leader.mode
        quality = self._fix_quality(frame, members) if self.robot != 0 else {}
        return Situation(
            t=t,
            is_leader=self.robot == 0,
            obstacle_distance=self.obstacle.distance if self.obstacle else math.inf,
            leader_lost=0 in self.lost,
            leader_age=max(age, 0.0),
            leader_distance=dist.get(0, math.inf),
            formation_error=float(np.hypot(err[0], err[1])),
            nearest_robot=min(alive, default=math.inf),
            neighbour_modes=modes,
            comm_range=sc.control.comm_range_m,
            heartbeat_s=sc.trigger.heartbeat_s,
            **quality,  # type: ignore[arg-type]
        )

    def _fix_quality(self, frame: SensorFrame, members: list[_Member]) -> dict[str, object]:
        """l-φ's and l-l's errors from this robot's own module ranges (§2-§3).

        Notes
        -----
        E_lφ = ρ σ_φ of the leader fix; E_ll from the distances to the leader and to the
        neighbour with the slot nearest this robot's (the robot l-l steers on besides
        the leader), that neighbour's held σ (its broadcast σ_x grown by the trigger's
        dead-band, ``sqrt(1 + d²/4)``, as for the estimator) and the angle γ between their slots
        seen from this robot's slot (:func:`agents.supervisor.ll_sigma`). σ_φ and σ_d
        are those of this frame's fixes (:attr:`fixes`, :func:`agents.supervisor.fix_quality`)
        over the loop's time constant (:class:`agents.supervisor.FixWindow`).
        """
        sc = self.scenario
        t = frame.t
        groups = self._by_peer(frame)
        kept = self._kept(frame)
        ranged: set[int] | KeysView[int] = groups.keys() if kept is None else groups.keys() & kept
        q0 = None
        windows, fixes, sigma = self._fix_windows, self._fixes, sc.uwb.sigma_m
        for j in sorted(ranged | windows.keys()):
            window = windows.get(j)
            if window is None:
                window = windows[j] = FixWindow(self._fix_frames)
            if j == 0:
                fix = fixes.get(j)
                q0 = fix_quality(None if fix is None else fix.fix, groups.get(j, []), j, sigma)
                window.add(q0)
            else:  # scored only if read: the window of the l-l reference below
                window.add_unscored(fixes.get(j), groups.get(j, []), j, sigma)
        if q0 is not None and q0.ranges > 0:
            self._leader_seen_t = t
        seen = self._leader_seen_t if self._leader_seen_t is not None else self._t0
        w0 = self._fix_windows.get(0)
        rho = float(np.hypot(*(self._ref(0).position - self._ref(self.robot).position)))
        lphi = math.nan if w0 is None or not w0.full else rho * w0.bearing_sigma
        e_ll = math.inf
        blocked = ""
        own = self._ref(self.robot).position
        ref = self._ll_peer(members) if w0 is not None else None
        if w0 is not None and ref is not None:
            j = ref.robot
            if ref.state.mode == "l-l" and j < self.robot and self._ll_reference(j) == self.robot:
                # Two robots holding only distances to each other and the leader can
                # rotate about the leader unobserved; the lower id keeps l-l.
                blocked = f"robot {j}, its l-l reference, is in l-l on this robot"
            held = self.held_state(j, frame.frame)
            u_l = np.asarray(self._ref(0).position) - own
            u_j = np.asarray(self._ref(j).position) - own
            cos = float(u_l.dot(u_j)) / max(float(np.hypot(*u_l) * np.hypot(*u_j)), 1e-12)
            # l-l steers on j's held state: its σ grown by the trigger's dead-band
            # (as the estimator does for a held neighbour, _held_peer).
            d2 = sc.trigger.deadband_sigmas**2
            sigma_j = held.sigma_x * math.sqrt(1.0 + d2 / 4.0) if held is not None else math.inf
            e_ll = ll_sigma(
                w0.distance_sigma,
                self._fix_windows[j].distance_sigma,
                sigma_j,
                math.acos(max(-1.0, min(1.0, cos))),
                sc.supervisor.ll_stiffness,
            )
        return {
            "lphi_sigma": lphi,
            "ll_sigma": e_ll,
            "leader_ranges": q0.ranges if q0 is not None else 0,
            "leader_flagged": q0.flagged if q0 is not None else 0,
            "leader_rejected": q0.rejected if q0 is not None else 0,
            "leader_unseen_s": max(t - (seen if seen is not None else t), 0.0),
            "ll_blocked": blocked,
        }

    def _ll_peer(self, members: list[_Member]) -> _Member | None:
        """The neighbour of N_i(t) with the slot nearest the own slot (l-l's).

        Notes
        -----
        By :meth:`_slot_gap`, ties to the lower id, as in :meth:`_ll_reference`; only
        robots with a fix window (ranged at some frame).
        """
        best: tuple[float, int] | None = None
        found: _Member | None = None
        for p in members:
            if p.robot not in self._fix_windows:
                continue
            key = (self._slot_gap(self.robot, p.robot), p.robot)
            if best is None or key < best:
                best, found = key, p
        return found

    def _ll_reference(self, robot: int) -> int | None:
        """The follower ``robot``'s l-l reference besides the leader: the nearest slot
        (:meth:`_slot_gap`, ties to the lower id)."""
        if robot not in self._ll_refs:
            ids = [j for j in range(1, self.scenario.robots) if j != robot]
            self._ll_refs[robot] = min(
                ids, key=lambda j: (self._slot_gap(robot, j), j), default=None
            )
        return self._ll_refs[robot]

    def _slot_gap(self, i: int, j: int) -> float:
        """Distance between robots i's and j's formation slots [m], to the micrometre.

        Notes
        -----
        ``|x_dj - x_di|``: the same at every instant (a formation turning with the path
        turns every offset alike), so kept once computed, by pair. Rounded so that equal
        slot distances tie by id, not by the float rounding of the offsets.
        """
        key = (i, j) if i < j else (j, i)
        gap = self._slot_gaps.get(key)
        if gap is None:
            offsets = self.scenario.formation.offsets
            (xi, yi), (xj, yj) = offsets[i], offsets[j]
            gap = self._slot_gaps[key] = round(float(np.hypot(xj - xi, yj - yi)), 6)
        return gap

    def _control(self, ref: Reference, est: _Estimate, topo: _Topology) -> Output:
        """Run the formation algorithm(s) of the current mode (§3).

        Notes
        -----
        Leader: ``leader_follower`` is its task (the virtual structure's point at the
        reference, eq. (11) with c_00 = pinning and no neighbours); ``behaviour`` adds
        the §4 obstacle avoidance to it. Followers: ``l-phi`` and ``l-l`` run those
        laws pinned to the leader (the supervisor picks between them on the fix
        quality); ``leader_follower`` runs ``control.follower_law`` (eq. (11), l-φ or
        l-l; ``supervisor.composite = false`` or ``fixed_mode``);
        ``behaviour`` blends goal, formation keeping and collision avoidance;
        ``virtual_structure`` tracks the reference without the leader; ``new_leader``
        pins eq. (11) to the lowest-id robot held (itself: the reference).
        """
        mode = self.mode
        law = self._law(mode)
        # N_i(t)'s held states are built only for a law that reads them (not l-φ).
        neighbours = topo.neighbours if law.reads_neighbours else []
        pin: Peer | None = topo.leader
        nb = neighbours
        if mode == "virtual_structure":
            pin = None
        elif mode == "new_leader":
            ids = [p.robot for p in neighbours]
            new = min([self.robot, *ids])
            pin = next((p for p in neighbours if p.robot == new), None)
            nb = [p for p in neighbours if p.robot != new]
        ctx = Context(
            x_bar=est.x_bar,
            v_bar=est.v_bar,
            ref=np.asarray(ref.position, dtype=np.float64),
            v_ref=np.asarray(ref.velocity, dtype=np.float64),
            a_ref=np.asarray(ref.acceleration, dtype=np.float64),
            heading=float(ref.heading),
            neighbours=tuple(nb),
            pin=pin,
            obstacle=self.obstacle,
            gains=self._gains,
        )
        return law.control(ctx)

    def _law(self, mode: str) -> Algorithm:
        """The formation algorithm that runs in ``mode`` (§3; see :meth:`_control`)."""
        if mode == "behaviour":
            return _BEHAVIOUR
        if self.robot == 0 or mode == "virtual_structure":
            return _VIRTUAL
        if mode == "new_leader":
            return _CONSENSUS
        return _FOLLOWER_LAWS.get(mode, self.law)


def _mean(ranges: list[RobotRange]) -> float:
    """Mean of the ranges' ``range_m``: numpy's mean to the bit (summed in order below 8)."""
    if len(ranges) >= 8:  # numpy sums 8 and more pairwise
        return float(np.mean([r.range_m for r in ranges]))
    total = 0.0
    for r in ranges:
        total += r.range_m
    return total / len(ranges)

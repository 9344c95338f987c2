"""The three traditional formation algorithms of §3, modular, behind one interface.

Section 3 of the paper: "the outer loop control mainly writes into three traditional
formation control algorithms" (leader-follower, behaviour-based, virtual structure), and
the state-switching supervisor (:mod:`agents.supervisor`) selects one or more of them.
Every algorithm here maps one :class:`Context` (robot i's own estimate and what it holds
of the others, in the error coordinates of eq. (15)) to an :class:`Output`: the
acceleration command before saturation and the feedback errors δ_ix, δ_iv that the
trigger of eqs. (12)-(14) watches. Each is usable alone.

=====================  ===============================================================
``ConsensusLaw``       eq. (11): the paper's law, pinned to the leader (leader-follower)
``LeaderFollowerLPhi`` l-φ: distance and bearing to the leader [8]
``LeaderFollowerLL``   l-l: distances to two neighbours [8]
``VirtualStructure``   each robot a point of a rigid body moving along the scenario's
                       reference path, with no leader
``BehaviourBased``     goal + formation keeping + obstacle + collision avoidance, blended
                       by weights
=====================  ===============================================================

Pure numpy; no clock, no I/O.
"""

from __future__ import annotations

from typing import Protocol

import msgspec
import numpy as np
from numpy.typing import NDArray

from agents.avoidance import Obstacle, collision_control, obstacle_control
from agents.formation import consensus_errors, formation_input
from protocol.scenario import AvoidanceSpec, ControlSpec

__all__ = [
    "ALGORITHMS",
    "Algorithm",
    "BehaviourBased",
    "ConsensusLaw",
    "Context",
    "Gains",
    "LeaderFollowerLL",
    "LeaderFollowerLPhi",
    "Peer",
    "VirtualStructure",
    "make_algorithm",
]

FloatArray = NDArray[np.float64]


class Peer(msgspec.Struct, frozen=True):
    """What robot i holds of another robot j (its last broadcast, held by ``trigger.hold``).

    Attributes
    ----------
    robot : int
    x_bar, v_bar : (2,) [m], [m/s], world
        Its broadcast state in error coordinates, eq. (15).
    ref : (2,) [m, world]
        Its formation reference ``x_0(t) + x_dj`` now (from the scenario).
    weight : float
        a_ij(t) of eq. (9) (0 for the leader, which enters through c_i0).
    distance : float [m]
        Measured UWB distance this frame (mean of the module ranges); ``inf`` if not
        ranged.
    mode : str
        Its supervisor mode, from its broadcast.
    u_bar : (2,) [m/s², world] or None
        The manoeuvre acceleration it announced while the leader avoids an obstacle
        (``StateBroadcast.u_bar``); None: none. ``x_bar``, ``v_bar`` are then already held to
        second order (:func:`agents.trigger.hold`).
    """

    robot: int
    x_bar: FloatArray
    v_bar: FloatArray
    ref: FloatArray
    weight: float
    distance: float = float("inf")
    mode: str = ""
    u_bar: FloatArray | None = None

    @property
    def position(self) -> FloatArray:
        """(2,) [m, world]: its implied position ``x̄_j + x_0(t) + x_dj`` (eq. (15))."""
        return np.asarray(self.x_bar + self.ref, dtype=np.float64)


class Gains(msgspec.Struct, frozen=True):
    """The laws' constant parameters, read once from the scenario.

    Attributes
    ----------
    pinning : float
        c_i0 of eq. (9).
    k1, k2 : float
        Gains of eq. (11) [1/s², 1/s].
    safety_distance, avoid_gain, tangential_gain : float
        §4 avoidance parameters [m, m/s², -].
    robot_safety, robot_gain : float
        Robot-robot collision avoidance parameters [m, m/s²].
    weights : (4,)
        Behaviour-based blend: goal, formation, obstacle, collision.
    """

    pinning: float
    k1: float
    k2: float
    safety_distance: float
    avoid_gain: float
    tangential_gain: float
    robot_safety: float
    robot_gain: float
    weights: FloatArray

    @classmethod
    def from_spec(cls, control: ControlSpec, avoidance: AvoidanceSpec) -> Gains:
        """The gains of ``[control]`` and ``[avoidance]`` (the scenario holds the defaults)."""
        return cls(
            pinning=control.pinning,
            k1=control.k1,
            k2=control.k2,
            safety_distance=avoidance.safety_distance_m,
            avoid_gain=avoidance.gain,
            tangential_gain=avoidance.tangential_gain,
            robot_safety=avoidance.robot_safety_m,
            robot_gain=avoidance.robot_gain,
            weights=np.array(
                [
                    control.goal_weight,
                    control.formation_weight,
                    control.obstacle_weight,
                    control.collision_weight,
                ],
                dtype=np.float64,
            ),
        )


class Context(msgspec.Struct, frozen=True):
    """What an algorithm sees of robot i at one frame.

    Attributes
    ----------
    x_bar, v_bar : (2,) [m], [m/s], world
        Own estimate in error coordinates, eq. (15).
    ref, v_ref, a_ref : (2,) world
        Own reference ``x_0(t) + x_di`` and its velocity [m/s] and acceleration [m/s²].
    heading : float [rad, world]
        The reference heading ψ(t) (the leader's direction of travel).
    neighbours : tuple of Peer
        N_i(t) without the pinning node.
    pin : Peer or None
        The pinning node of eq. (11) (the leader, or a new leader); None: pinned to the
        reference itself (x̄_0 = 0).
    obstacle : Obstacle or None
        Lidar summary (lidar carriers only).
    gains : Gains
        The constant parameters.
    """

    x_bar: FloatArray
    v_bar: FloatArray
    ref: FloatArray
    v_ref: FloatArray
    a_ref: FloatArray
    heading: float
    neighbours: tuple[Peer, ...]
    pin: Peer | None
    obstacle: Obstacle | None
    gains: Gains

    @property
    def position(self) -> FloatArray:
        """(2,) [m, world]: own estimated position ``x̄_i + x_0(t) + x_di`` (eq. (15))."""
        return np.asarray(self.x_bar + self.ref, dtype=np.float64)


class Output(msgspec.Struct, frozen=True):
    """An algorithm's result.

    Attributes
    ----------
    u : (2,) [m/s², world]
        Commanded acceleration, before saturation and delay.
    delta_x, delta_v : (2,)
        Its feedback errors (the δ_ix, δ_iv of eq. (11) for the consensus law), for the
        trigger's relative thresholds, eqs. (12)-(13).
    """

    u: FloatArray
    delta_x: FloatArray
    delta_v: FloatArray


class Algorithm(Protocol):
    """One formation algorithm (§3 of the paper, "modular").

    Notes
    -----
    ``name`` identifies it; :meth:`control` maps a :class:`Context` to an :class:`Output`;
    ``reads_neighbours`` says whether it reads :attr:`Context.neighbours` (False: the caller
    may leave them out).
    """

    name: str
    reads_neighbours: bool

    def control(self, ctx: Context) -> Output:
        """Control of robot i at this frame (§3)."""
        ...


def _pin_state(ctx: Context) -> tuple[FloatArray, FloatArray]:
    if ctx.pin is None:
        return np.zeros(2), np.zeros(2)
    return ctx.pin.x_bar, ctx.pin.v_bar


def _eq11(ctx: Context, dx: FloatArray, dv: FloatArray) -> Output:
    """``u = a_ref + ū_0 - k1 δx - k2 δv`` (eq. (11) with the feed-forward), unsaturated.

    ū_0 is the pinning node's announced manoeuvre acceleration (0 if none): while the
    leader swerves round an obstacle its followers accelerate with it rather than wait
    for the error it causes (a labelled addition, docs/design.md, "Manoeuvres").
    Without it the followers lag the swerve by about ``|ū_0| / k1``.
    """
    a = ctx.a_ref
    if ctx.pin is not None and ctx.pin.u_bar is not None:
        a = a + ctx.pin.u_bar
    return Output(formation_input(dx, dv, ctx.gains.k1, ctx.gains.k2, a), dx, dv)


def _consensus(ctx: Context) -> tuple[FloatArray, FloatArray]:
    """δ_ix, δ_iv of eq. (11) relative to the pinning node (in error coordinates)."""
    px, pv = _pin_state(ctx)
    nb = ctx.neighbours
    xs = np.array([p.x_bar for p in nb]).reshape(-1, 2) - px
    vs = np.array([p.v_bar for p in nb]).reshape(-1, 2) - pv
    w = np.array([p.weight for p in nb], dtype=np.float64)
    return consensus_errors(ctx.x_bar - px, ctx.v_bar - pv, xs, vs, w, ctx.gains.pinning)


class ConsensusLaw:
    """Eq. (11): u_i = a_0i - k1 δ_ix - k2 δ_iv, pinned to the leader's held state.

    Notes
    -----
    Implements eq. (11) of the paper with δ_ix = Σ_j a_ij (x̄_i - x̄_j) + c_i0 (x̄_i - x̄_0)
    (eq. (15) coordinates; x̄_0 is the pinning node's held broadcast, 0 when pinned to the
    reference path itself), δ_iv likewise with the typo v_i - x_0 read as v_i - v_0. With
    the leader as the pinning node this is the leader-follower structure: followers keep
    their offsets to where the leader actually is (e.g. while it avoids an obstacle).
    """

    name = "consensus"
    reads_neighbours = True

    def control(self, ctx: Context) -> Output:
        """Eq. (11) with the reference acceleration fed forward (see formation_input)."""
        dx, dv = _consensus(ctx)
        return _eq11(ctx, dx, dv)


class VirtualStructure:
    """Virtual structure [10]: every robot a point of a rigid body on the reference path.

    Notes
    -----
    §1 and §3 of the paper. The structure's own reference is the scenario's path x_0(t)
    (every robot evaluates it, no leader needed): robot i tracks its slot
    x_0(t) + x_di, i.e. eq. (11) with the pinning term taken against the reference
    (x̄_0 = 0), plus the neighbour coupling Σ a_ij (x̄_i - x̄_j) that keeps the body rigid
    while robots are displaced. With no neighbours it is the leader's own task.
    """

    name = "virtual_structure"
    reads_neighbours = True

    def control(self, ctx: Context) -> Output:
        """Track the own slot of the virtual structure (§3)."""
        nb = ctx.neighbours
        xs = np.array([p.x_bar for p in nb]).reshape(-1, 2)
        vs = np.array([p.v_bar for p in nb]).reshape(-1, 2)
        w = np.array([p.weight for p in nb], dtype=np.float64)
        dx, dv = consensus_errors(ctx.x_bar, ctx.v_bar, xs, vs, w, max(ctx.gains.pinning, 1e-9))
        return _eq11(ctx, dx, dv)


def _wrap(a: float) -> float:
    return float((a + np.pi) % (2.0 * np.pi) - np.pi)


class LeaderFollowerLPhi:
    """Leader-follower l-φ [8]: hold the distance l and bearing φ to the leader.

    Notes
    -----
    §1 and §3 of the paper. With p = x_i - x_L (implied positions) and the desired
    p_d = (x_0 + x_di) - (x_0 + x_dL), l = |p|, φ = ∠p - ψ (bearing in the leader's
    frame, ψ the reference heading). The errors e_l = l - l_d and e_φ = φ - φ_d are mapped
    back to a Cartesian correction e = e_l r̂ + l_d e_φ t̂ (r̂, t̂ the radial and tangential
    unit vectors), and u = a_ref - k1 c_i0 e - k2 c_i0 (v̄_i - v̄_L). To first order this
    is eq. (11) with the leader alone; it differs for large errors, where it closes the
    distance and the bearing separately, the two quantities the UWB feedback of §2
    gives. They are the centre distance |p| and the bearing φ of p from the reference
    heading, not the l of eq. (4) (the distance from the baseline's line) or the θ of
    eq. (5) (seen from module B). Without a leader it falls back to the reference
    (x̄_L = 0).
    """

    name = "l-phi"
    reads_neighbours = False  #: the leader (pinning node) alone

    def control(self, ctx: Context) -> Output:
        """l-φ control of robot i (§3)."""
        px, pv = _pin_state(ctx)
        lead_ref = ctx.pin.ref if ctx.pin is not None else ctx.ref
        p = (ctx.x_bar + ctx.ref) - (px + lead_ref)
        pd = ctx.ref - lead_ref
        ld = float(np.hypot(pd[0], pd[1]))
        l_ = float(np.hypot(p[0], p[1]))
        if ld < 1e-6 or l_ < 1e-6:
            e = p - pd
        else:
            phi = _wrap(float(np.arctan2(p[1], p[0])) - ctx.heading)
            phi_d = _wrap(float(np.arctan2(pd[1], pd[0])) - ctx.heading)
            ang = float(np.arctan2(p[1], p[0]))
            r_hat = np.array([np.cos(ang), np.sin(ang)])
            t_hat = np.array([-r_hat[1], r_hat[0]])
            e = (l_ - ld) * r_hat + ld * _wrap(phi - phi_d) * t_hat
        c = max(ctx.gains.pinning, 1e-9)
        dx = c * e
        dv = c * (ctx.v_bar - pv)
        return _eq11(ctx, dx, dv)


class LeaderFollowerLL:
    """Leader-follower l-l [8]: hold the distances to two neighbours.

    Notes
    -----
    §1 and §3 of the paper. The two reference robots are the two held robots (leader
    included) whose formation slots are nearest to robot i's (ties by id). With
    p_j = x_i - x_j and desired distance d_j = |x_di - x_dj|, the law descends the
    potential ½ Σ_j (|p_j| - d_j)²: e = Σ_j (|p_j| - d_j) p̂_j, and
    u = a_ref - k1 e - k2 (v̄_i - mean_j v̄_j). Distances alone leave the mirror image of
    the formation as a second equilibrium; started near its slot (as every robot here
    is) the robot converges to the right one. With fewer than two robots held it falls
    back to :class:`LeaderFollowerLPhi`.
    """

    name = "l-l"
    reads_neighbours = True

    def control(self, ctx: Context) -> Output:
        """l-l control of robot i (§3)."""
        cands = [*([] if ctx.pin is None else [ctx.pin]), *ctx.neighbours]
        if len(cands) < 2:
            return _LPHI.control(ctx)
        rx, ry = ctx.ref.tolist()  # in floats, np.hypot's C hypot all the same: the same order
        cands.sort(key=lambda q: (float(np.hypot(rx - q.ref[0], ry - q.ref[1])), q.robot))
        two = cands[:2]
        own = ctx.x_bar + ctx.ref
        e = np.zeros(2)
        for q in two:
            p = own - q.position
            d = float(np.hypot(p[0], p[1]))
            dd = float(np.hypot(*(ctx.ref - q.ref)))
            if d > 1e-9:
                e += (d - dd) * p / d
        dv = ctx.v_bar - np.mean([q.v_bar for q in two], axis=0)
        return _eq11(ctx, e, dv)


_LPHI = LeaderFollowerLPhi()


class BehaviourBased:
    """Behaviour-based formation [5]: basic behaviours blended by weights.

    Behaviours (accelerations, world frame):

    * goal: go to the own slot, ``-k1 (x̄_i - x̄_0) - k2 (v̄_i - v̄_0)``: beside the
      pinning node while it announces a manoeuvre (the leader swerving round an
      obstacle, :attr:`Peer.u_bar`), else of the reference path (``x̄_0 = 0``; for the
      leader: its given task);
    * formation keeping: the feedback of eq. (11) pinned to the leader
      (:class:`ConsensusLaw` without the feed-forward); absent without neighbours or pin;
    * obstacle avoidance (lidar carriers): :func:`agents.avoidance.obstacle_control`;
    * robot-robot collision avoidance: :func:`agents.avoidance.collision_control`.

    u = a_ref + (w_g u_goal + w_f u_form) / (w_g + w_f) + w_o u_obs + w_c u_coll.

    Notes
    -----
    §1 and §3 of the paper; with only the goal and the obstacle term this is exactly the
    leader's obstacle avoidance of §4 (the task unchanged, a control away from the
    obstacle added). Goal and formation keeping are normalised so that blending them
    keeps the loop gains of eq. (11); the avoidance terms are added on top. While the
    leader leaves its path on purpose to avoid an obstacle (§4), a follower's goal is
    its slot beside the leader: one on the path would hold it back by
    ``w_g / (w_g + w_f)`` of the detour (20 % with the defaults) and break the shape §4
    asks the team to keep. Otherwise the goal stays on the path, where it does not
    carry the leader's estimation noise.
    """

    name = "behaviour"
    reads_neighbours = True

    def control(self, ctx: Context) -> Output:
        """The blended behaviour-based control of robot i (§3, §4)."""
        w_g, w_f, w_o, w_c = (float(w) for w in ctx.gains.weights)
        goal_dx, goal_dv = ctx.x_bar, ctx.v_bar
        if ctx.pin is not None and ctx.pin.u_bar is not None:
            goal_dx, goal_dv = goal_dx - ctx.pin.x_bar, goal_dv - ctx.pin.v_bar
        has_form = ctx.pin is not None or len(ctx.neighbours) > 0
        if has_form:
            f_dx, f_dv = _consensus(ctx)
        else:
            f_dx, f_dv, w_f = np.zeros(2), np.zeros(2), 0.0
        total = w_g + w_f
        if total <= 0.0:
            w_g, total = 1.0, 1.0
        dx = (w_g * goal_dx + w_f * f_dx) / total
        dv = (w_g * goal_dv + w_f * f_dv) / total
        u = _eq11(ctx, dx, dv).u
        if ctx.obstacle is not None and w_o > 0.0:
            u = u + w_o * obstacle_control(
                ctx.obstacle,
                ctx.gains.safety_distance,
                ctx.gains.avoid_gain,
                ctx.gains.tangential_gain,
                ctx.v_ref,
            )
        if w_c > 0.0:
            others = [p for p in (*ctx.neighbours, *([] if ctx.pin is None else [ctx.pin]))]
            if others:
                u = u + w_c * collision_control(
                    ctx.position,
                    np.array([p.position for p in others]),
                    np.array([p.distance for p in others]),
                    ctx.gains.robot_safety,
                    ctx.gains.robot_gain,
                )
        return Output(np.asarray(u, dtype=np.float64), dx, dv)


#: every algorithm by name
ALGORITHMS: dict[str, type] = {
    "consensus": ConsensusLaw,
    "l-phi": LeaderFollowerLPhi,
    "l-l": LeaderFollowerLL,
    "virtual_structure": VirtualStructure,
    "behaviour": BehaviourBased,
}


def make_algorithm(name: str) -> Algorithm:
    """Build an algorithm by name.

    Parameters
    ----------
    name : {"consensus", "l-phi", "l-l", "virtual_structure", "behaviour"}

    Returns
    -------
    Algorithm

    Notes
    -----
    The modular outer loop of §3 of the paper.
    """
    try:
        cls = ALGORITHMS[name]
    except KeyError:
        known = sorted(ALGORITHMS)
        raise ValueError(f"unknown algorithm {name!r}; expected one of {known}") from None
    algo: Algorithm = cls()
    return algo

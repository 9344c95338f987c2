"""Scenario files: the typed schema, loading and validation.

A scenario is a TOML file (or the JSON that ``swarm run`` writes of a resolved one) decoded
with msgspec into the frozen structs below. Unknown fields and bad values are refused
with the file, the field and the reason (:class:`ScenarioError`). Every field, its unit and
default is documented in ``docs/scenario.md``.

Built-in scenarios live in ``protocol/scenarios/<name>.toml``.
"""

from __future__ import annotations

import math
import tomllib
from importlib import resources
from pathlib import Path
from typing import Annotated, Literal

import msgspec

from protocol.stability import worst_spectral_radius

__all__ = [
    "MAX_FRAMES",
    "MAX_ROBOTS",
    "Scenario",
    "ScenarioError",
    "builtin_names",
    "load_scenario",
    "resize",
]


def about(description: str, unit: str = "-") -> msgspec.Meta:
    """A field's meaning and unit, carried by the schema (``msgspec.json.schema``).

    The unit lands in the field's JSON schema as ``"unit"``; docs/scenario.md's tables
    and ``python -m sim --help`` are generated from it (:mod:`sim.params`).
    """
    return msgspec.Meta(description=description, extra_json_schema={"unit": unit})


Pos = Annotated[float, msgspec.Meta(gt=0.0)]
NonNeg = Annotated[float, msgspec.Meta(ge=0.0)]
Prob = Annotated[float, msgspec.Meta(ge=0.0, le=1.0)]
Point = tuple[float, float]
#: the most robots a scenario may have
MAX_ROBOTS = 100_000
#: the most frames a run may have (1e6 s at 0.1 s; the tap keeps every frame's truth)
MAX_FRAMES = 10_000_000


class ScenarioError(ValueError):
    """A scenario file that cannot be used: names the file, the field and the reason."""


class _Spec(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    pass


def _check_finite(spec: msgspec.Struct) -> None:
    """Refuse NaN and infinities in any field (msgspec lets them through plain floats)."""
    for name in spec.__struct_fields__:
        stack: list[object] = [getattr(spec, name)]
        while stack:
            x = stack.pop()
            if isinstance(x, (list, tuple)):
                stack.extend(x)
            elif isinstance(x, float) and not math.isfinite(x):
                raise ValueError(f"{name}: must be finite (no nan or inf)")


class ArenaSpec(_Spec, frozen=True):
    """The arena: bounds and fixed UWB anchors (docs/design.md, "Who knows where the path is?")."""

    bounds: Annotated[
        tuple[float, float, float, float],
        about(
            "x_min y_min x_max y_max [m, world]; frames the plots, robots are not confined",
            "m, world",
        ),
    ] = (-8.0, -8.0, 8.0, 8.0)
    anchors: Annotated[list[Point], about("fixed UWB anchor positions [m, world]", "m, world")] = []

    def __post_init__(self) -> None:
        _check_finite(self)
        x0, y0, x1, y1 = self.bounds
        if not (x1 > x0 and y1 > y0):
            raise ValueError("bounds must be [x_min, y_min, x_max, y_max] with max > min")


class ObstacleSpec(_Spec, frozen=True):
    """A static obstacle: a circle (center, radius) or a simple polygon (points, any order).

    Obstacles block lidar rays and make a UWB range whose line of sight crosses them NLOS.
    """

    kind: Annotated[Literal["circle", "polygon"], about("shape")] = "circle"
    center: Annotated[
        Point, about("circle centre [m, world] (ignored for polygons)", "m, world")
    ] = (0.0, 0.0)
    radius: Annotated[Pos, about("circle radius [m] (ignored for polygons)", "m")] = 0.5
    points: Annotated[
        list[Point],
        about("polygon vertices in order, >= 3 [m, world] (circles: empty)", "m, world"),
    ] = []

    def __post_init__(self) -> None:
        _check_finite(self)
        if self.kind == "polygon":
            if len(self.points) < 3:
                raise ValueError("points: a polygon obstacle needs at least 3 vertices")
            ring = [*self.points, self.points[0]]
            if any(ring[k] == ring[k + 1] for k in range(len(ring) - 1)):
                raise ValueError("points: consecutive polygon vertices must differ")
        elif self.points:
            raise ValueError("points: only a polygon obstacle has points (this is a circle)")


class LidarSpec(_Spec, frozen=True):
    """Planar lidar on the robots that carry one (the leader by default, as in §4).

    Ray k points at ``angle_min + k * angle_step`` in the body frame: a full turn
    (``fov_rad`` = 2π) starts at -π with step 2π/rays; a narrower field of view is centred
    on the body x axis with its first and last rays on its edges. Rays see obstacles only.
    """

    carriers: Annotated[
        list[int], about("robot ids carrying a lidar (each < robots: others are refused)")
    ] = msgspec.field(default_factory=lambda: [0])
    rays: Annotated[int, msgspec.Meta(ge=1, le=4096), about("rays per scan")] = 180
    max_range_m: Annotated[Pos, about("a ray that hits nothing reads this [m]", "m")] = 8.0
    sigma_m: Annotated[NonNeg, about("range noise 1-σ on a hit [m]", "m")] = 0.02
    fov_rad: Annotated[
        float,
        msgspec.Meta(gt=0.0, le=2 * math.pi),
        about("field of view, centred on the body x axis; 2π = a full turn [rad]", "rad"),
    ] = 2 * math.pi
    dropout_probability: Annotated[
        Prob, about("chance a ray returns nothing (reads max_range_m)")
    ] = 0.0

    def __post_init__(self) -> None:
        _check_finite(self)
        if any(c < 0 for c in self.carriers):
            raise ValueError("carriers: robot ids must be >= 0")
        if len(set(self.carriers)) != len(self.carriers):
            raise ValueError("carriers: robot ids must not repeat")


class PathSpec(_Spec, frozen=True):
    """The leader's reference path x_0(t) (see :mod:`protocol.paths` for the formulas)."""

    kind: Annotated[Literal["circle", "sine", "line", "figure8", "waypoints"], about("shape")] = (
        "circle"
    )
    center: Annotated[
        Point, about("circle/figure8 centre; sine/line start point [m, world]", "m, world")
    ] = (0.0, 0.0)
    radius: Annotated[Pos, about("circle radius; figure8 half-width along x [m]", "m")] = 4.0
    speed: Annotated[
        Pos,
        about("circle/line/waypoints: along the path; sine: along x; figure8: mean [m/s]", "m/s"),
    ] = 0.2
    phase: Annotated[
        float, about("circle/figure8 start angle; line heading; sine phase of sin [rad]", "rad")
    ] = 0.0
    ccw: Annotated[bool, about("circle/figure8 direction (counter-clockwise)")] = True
    amplitude: Annotated[NonNeg, about("sine amplitude [m]", "m")] = 1.0
    wavelength: Annotated[
        Pos, about("sine wavelength along x [m] (2π gives the paper's sin x)", "m")
    ] = 6.0
    points: Annotated[list[Point], about("waypoints [m, world]", "m, world")] = []
    loop: Annotated[bool, about("waypoints: return to the first point and repeat")] = False

    def __post_init__(self) -> None:
        _check_finite(self)
        if self.kind == "waypoints":
            if len(self.points) < 2:
                raise ValueError("points: a waypoints path needs at least 2 points")
            pts = [*self.points, self.points[0]] if self.loop else list(self.points)
            if any(pts[k] == pts[k + 1] for k in range(len(pts) - 1)):
                raise ValueError(
                    "points: consecutive waypoints must differ (with loop, the last and first too)"
                )


class FormationSpec(_Spec, frozen=True):
    """Formation offsets x_di of eq. (11): robot i's place relative to the leader."""

    offsets: Annotated[
        list[Point],
        about(
            (
                "x_di of eq. (11): robot i's offset from the leader; offsets[0] must be [0, 0] (the"
                " leader) [m]"
            ),
            "m",
        ),
    ] = msgspec.field(default_factory=lambda: [(0.0, 0.0), (1.2, 0.0), (-0.6, 1.04), (-0.6, -1.04)])
    rotate_with_path: Annotated[bool, about("offsets turn with the reference heading")] = False
    spacing_m: Annotated[
        Pos, about("spacing of offsets generated for extra robots (--robots N)", "m")
    ] = 1.0
    initial_error_m: Annotated[
        NonNeg, about("1-σ scatter of the start positions around the reference", "m")
    ] = 0.2

    def __post_init__(self) -> None:
        _check_finite(self)
        if not self.offsets:
            raise ValueError("at least one offset (the leader's) is needed")
        if self.offsets[0] != (0.0, 0.0):
            raise ValueError("offsets[0] is the leader's and must be [0.0, 0.0]")


class UwbSpec(_Spec, frozen=True):
    """UWB modules and their two-way ranging every h (DW1000-class defaults).

    Each robot carries two modules, A at body (0, +l0/2) and B at (0, -l0/2) (Fig. 1).
    Every module ranges every module of every other robot within ``max_range_m`` and
    every anchor within it. One measured range of a module pair is
    ``|true + N(0, σ²) + NLOS bias|``, or a uniform outlier, or nothing (dropout). NLOS
    comes independently per range (``nlos_probability``), through obstacles, and in
    episodes per robot pair while a body blocks the link (``blockage_fraction``). A
    delivered robot-robot range carries the chip's NLOS flag (first-path vs receive
    power), right for a truly NLOS range with ``nlos_detection_probability`` and wrong
    for a line-of-sight one with ``nlos_false_alarm_probability``.
    """

    sigma_m: Annotated[NonNeg, about("range noise 1-σ [m]", "m")] = 0.10
    baseline_m: Annotated[Pos, about("l0, distance between a robot's modules A and B [m]", "m")] = (
        0.3
    )
    max_range_m: Annotated[Pos, about("no range beyond this (true module distance) [m]", "m")] = (
        30.0
    )
    nlos_probability: Annotated[
        Prob, about("chance a line-of-sight range is NLOS anyway (positive bias)")
    ] = 0.0
    nlos_bias_m: Annotated[NonNeg, about("mean of the exponential NLOS bias [m]", "m")] = 0.3
    obstacle_nlos: Annotated[
        bool, about("a range whose line of sight crosses an obstacle is NLOS")
    ] = True
    outlier_probability: Annotated[
        Prob, about("chance a range is a uniform outlier in [0, max_range_m]")
    ] = 0.0
    dropout_probability: Annotated[Prob, about("chance a range is not delivered")] = 0.0
    nlos_detection_probability: Annotated[
        Prob,
        about("chance the chip flags a truly NLOS range as likely NLOS (first-path power test)"),
    ] = 0.0
    nlos_false_alarm_probability: Annotated[
        Prob, about("chance a line-of-sight range is flagged NLOS")
    ] = 0.0
    blockage_fraction: Annotated[
        float,
        msgspec.Meta(ge=0.0, lt=1.0),
        about(
            "share of the time a robot-robot link is blocked by a body (a person, another "
            "robot): all four module ranges of the pair NLOS at once, in episodes"
        ),
    ] = 0.0
    blockage_mean_s: Annotated[Pos, about("mean length of one blockage episode [s]", "s")] = 1.5

    def __post_init__(self) -> None:
        _check_finite(self)


class OdometrySpec(_Spec, frozen=True):
    """Wheel odometry and heading sensing (the IMU heading rotates odometry into the world)."""

    sigma_v: Annotated[
        NonNeg, about("velocity noise 1-σ per axis, before rotation [m/s, body]", "m/s, body")
    ] = 0.02
    heading_sigma_rad: Annotated[NonNeg, about("heading noise 1-σ [rad]", "rad")] = 0.0

    def __post_init__(self) -> None:
        _check_finite(self)


class DynamicsSpec(_Spec, frozen=True):
    """Robot motion model: the double integrator of eq. (8) or the paper's omni robot (§5).

    Either way the agent commands an acceleration u [m/s², world]. The ``omni`` model is
    the 3-wheel omnidirectional robot: u is integrated into a velocity set-point that its
    wheel controllers track with a first-order lag, wheel speed and acceleration limits.
    """

    model: Annotated[Literal["double_integrator", "omni"], about("motion model")] = (
        "double_integrator"
    )
    max_accel: Annotated[Pos, about("|u| limit [m/s²]", "m/s²")] = 2.0
    max_speed: Annotated[Pos, about("|v| limit [m/s]", "m/s")] = 1.5
    wheel_radius_m: Annotated[Pos, about("omni: wheel radius r [m]", "m")] = 0.03
    wheel_base_m: Annotated[Pos, about("omni: centre-to-wheel distance L [m]", "m")] = 0.10
    wheel_angle_rad: Annotated[
        float, about("omni: body angle of wheel 0; the others at +120°, +240° [rad]", "rad")
    ] = 0.0
    max_wheel_speed_rad_s: Annotated[Pos, about("omni: wheel speed limit [rad/s]", "rad/s")] = 60.0
    max_wheel_accel_rad_s2: Annotated[
        Pos, about("omni: wheel acceleration limit [rad/s²]", "rad/s²")
    ] = 100.0
    motor_time_constant_s: Annotated[Pos, about("omni: first-order motor lag τ [s]", "s")] = 0.05
    heading_mode: Annotated[
        Literal["hold", "travel", "face_leader"],
        about(
            "omni: keep the heading, face travel, or (followers) hold the heading that faces "
            "the leader's slot at t = 0 (the leader broadside to the module baseline)"
        ),
    ] = "hold"
    initial_heading_rad: Annotated[
        float, about("every robot's heading at t = 0 [rad, world]", "rad, world")
    ] = 0.0
    yaw_gain: Annotated[Pos, about("omni: heading controller gain [1/s]", "1/s")] = 2.0
    max_yaw_rate_rad_s: Annotated[Pos, about("omni: yaw-rate set-point limit [rad/s]", "rad/s")] = (
        2.0
    )

    def __post_init__(self) -> None:
        _check_finite(self)


class ControlSpec(_Spec, frozen=True):
    """Gains of the formation law, eq. (11)."""

    k1: Annotated[Pos, about("position gain [1/s²]", "1/s²")] = 1.0
    k2: Annotated[Pos, about("velocity gain [1/s]", "1/s")] = 1.8
    pinning: Annotated[NonNeg, about("c_i0, weight of the reference (pinning) term")] = 1.0
    neighbour_weight: Annotated[NonNeg, about("a_ij for neighbours within comm range")] = 0.25
    max_neighbour_weight: Annotated[
        NonNeg,
        about(
            "cap on Σ_j a_ij: with more neighbours than `max_neighbour_weight / "
            "neighbour_weight` (3 by default) each a_ij shrinks so that held neighbour states "
            "never outweigh the pinning term (see `agents/topology.py: cap_total_weight`)"
        ),
    ] = 0.75
    neighbour_velocity: Annotated[
        Literal["held", "bounded", "reference"],
        about(
            "the followers' v̄_j in the laws' velocity terms (eq. (11)'s δ_iv, l-l's damping), "
            "unless j announced a manoeuvre ū_j or the leader does: held (the default): v̄_j as "
            "`trigger.hold` holds it (decaying by default; the paper's zero-order hold with "
            "zero or manoeuvre); bounded: that v̄_j cut to at most j's dead-band / its age, the "
            "most a silent neighbour can have moved (fresh ones, and periodic runs, unchanged; "
            "with a zero-order hold and 10 or 20 robots closer to periodic accuracy, "
            "docs/performance.md); reference: 0, the neighbour at its reference velocity. The "
            "tracks predict with the held v̄_j either way (`agents/brain.py: Brain._law_v_bar`)"
        ),
    ] = "held"
    comm_range_m: Annotated[
        Pos, about("neighbours N_i(t): robots within this distance [m]", "m")
    ] = 30.0
    max_neighbours: Annotated[
        int,
        msgspec.Meta(ge=0),
        about(
            "N_i(t) limited to the k nearest robots in range, for the control law and for the "
            "inter-robot ranges the estimator fuses (0: every robot in range; "
            "`agents/topology.py: nearest_neighbours`). `swarm run --robots N` and `swarm bench"
            " bandwidth` set 6 beyond 30 robots when the scenario leaves it 0, with UWB and "
            "comm range 4 spacings and an anchor grid"
        ),
    ] = 0
    weighting: Annotated[
        Literal["binary", "distance"], about("a_ij(t): constant, or tapered by range")
    ] = "binary"
    delay_s: Annotated[
        NonNeg, about("τ of eq. (11), 0 <= τ <= period_s: a simulated control delay [s]", "s")
    ] = 0.0
    sample: Annotated[
        Literal["frame", "trigger"], about("δ every frame, or held from t_k (eq. 11)")
    ] = "frame"
    follower_law: Annotated[
        Literal["consensus", "l-phi", "l-l"], about("leader-follower variant")
    ] = "consensus"
    goal_weight: Annotated[NonNeg, about("behaviour-based: go to the own reference slot")] = 0.25
    formation_weight: Annotated[NonNeg, about("behaviour-based: keep the formation (eq. (11))")] = (
        1.0
    )
    obstacle_weight: Annotated[
        NonNeg, about("behaviour-based: obstacle avoidance (lidar carriers)")
    ] = 1.0
    collision_weight: Annotated[
        NonNeg, about("behaviour-based: robot-robot collision avoidance")
    ] = 1.0
    stale_s: Annotated[
        Pos, about("a neighbour's held state older than this is not used [s]", "s")
    ] = 25.0

    def __post_init__(self) -> None:
        _check_finite(self)


class TriggerSpec(_Spec, frozen=True):
    """When a robot broadcasts its state, eqs. (12)-(14).

    Every field is checked whatever the rule (one record can build any rule): the paper's
    rule needs alpha, beta > 0; min_interval_s <= heartbeat_s. heartbeat_s must be finite
    (a resolved scenario travels as JSON, which has no infinity): a long one is "none".
    """

    rule: Annotated[
        Literal["guarded", "eq14", "paper", "dynamic", "periodic"],
        about(
            "which event trigger decides when a robot broadcasts (eqs. (12)-(14)); `eq14`: the "
            "paper's rule on δ plus the noise term `noise_sigmas` σ_δ and the heartbeat"
        ),
    ] = "guarded"
    alpha: Annotated[
        NonNeg, about('eq. (12) relative threshold on δ_ix (> 0 for rule "paper")')
    ] = 0.2
    beta: Annotated[NonNeg, about('eq. (13) relative threshold on δ_iv (> 0 for rule "paper")')] = (
        0.2
    )
    deadband_sigmas: Annotated[NonNeg, about("absolute dead-band, in σ (see `deadband_sigma`)")] = (
        3.0
    )
    deadband_sigma: Annotated[
        Literal["auto", "hold", "estimate"],
        about(
            "guarded and dynamic rules: the σ the dead-band counts in. hold (the default): the σ "
            "of the hold error, √(σ(t)² + σ(t_k)²), which is the difference of two noisy "
            "estimates (a still robot crosses 3 of it on ~1 % of frames); estimate: σ(t) of the "
            "current estimate alone (~10 %); auto: hold in swarms of up to 4 robots, estimate in "
            "larger ones, where with zero-order held velocities (`hold` other than decay) many "
            'neighbours\' held states added up (measured: docs/paper.md, "The dead-band")'
        ),
    ] = "hold"
    heartbeat_s: Annotated[
        Pos, about("maximum silence [s] (finite; a longer one than the run means none)", "s")
    ] = 10.0
    min_interval_s: Annotated[
        NonNeg,
        about(
            "never two broadcasts closer than this [s] (frames bound it by h), <= heartbeat_s; "
            "a mode switch is broadcast at once whatever it says",
            "s",
        ),
    ] = 0.0
    dynamic_lambda: Annotated[Pos, about("dynamic rule: decay rate of η [1/s]", "1/s")] = 1.0
    dynamic_theta: Annotated[Pos, about("dynamic rule: weight of η in the condition")] = 1.0
    noise_sigmas: Annotated[
        NonNeg,
        about("eq14 rule: noise term ε = noise_sigmas × σ of δ (propagated from the estimates' σ)"),
    ] = 3.0
    hold: Annotated[
        Literal["zero", "manoeuvre", "decay"],
        about(
            "zero: every broadcast is held zero-order (the paper's); manoeuvre: the leader in "
            "behaviour-based avoidance, and followers in behaviour-based mode while it is, "
            "also send their acceleration ū, neighbours hold their state to second order, "
            "followers feed the leader's ū forward, and the sender's trigger measures its hold "
            'error against that hold with the dead-band alone (docs/design.md, "Manoeuvres"); '
            "decay (the default): manoeuvre, and every other broadcast of a follower is held as "
            "its return to its slot, v̄_k e^(-s/T) and x̄_k + v̄_k T (1 - e^(-s/T)), T = "
            "`hold_decay_s`, s the time since the broadcast less one frame (periodic runs "
            "unchanged), the tracks and the sender's trigger on the same hold (docs/design.md, "
            '"The decaying hold")'
        ),
    ] = "decay"
    hold_horizon_s: Annotated[
        Pos,
        about(
            "manoeuvre hold: a state is extrapolated at most this long after its broadcast, "
            "then held where the extrapolation ended, so a lost broadcast cannot run the "
            "hold away; longer than the gaps between manoeuvre broadcasts (at most 2.9 s in "
            "`obstacle`, seeds 1-2) [s]",
            "s",
        ),
    ] = 3.0
    hold_decay_s: Annotated[
        Pos,
        about(
            "decay hold: the time constant T [s] of a held velocity's return to the reference, "
            "between the formation loop's closed-loop time constants (0.4-0.5 s and 1.3-1.4 s "
            "with the default gains; docs/performance.md measures 0.5-2 s)",
            "s",
        ),
    ] = 1.0
    switch_broadcast: Annotated[
        Literal["all", "read"],
        about(
            "read (the default): only the switches a neighbour acts on are broadcast at "
            "once, i.e. the leader's, a follower's into or out of a leaderless mode, into or "
            "out of l-l by a follower whose l-l reference has a higher id (l-l's mutual lock "
            "reads it), and one that starts or ends a manoeuvre broadcast (ū, which the "
            "neighbours hold to second order); a follower's other switches go out with its "
            "next broadcast, which carries its mode. all: every mode switch is broadcast at "
            "once. A labelled addition to §3 of the paper, which does not say when a mode is "
            'announced (docs/paper.md and docs/performance.md, "Announcing a switch")'
        ),
    ] = "read"

    def __post_init__(self) -> None:
        _check_finite(self)
        if self.min_interval_s > self.heartbeat_s:
            raise ValueError(
                f"min_interval_s ({self.min_interval_s} s) must not exceed heartbeat_s "
                f"({self.heartbeat_s} s): the heartbeat could never be honoured"
            )
        if self.rule == "paper" and not (self.alpha > 0.0 and self.beta > 0.0):
            raise ValueError(
                f'rule "paper" needs alpha > 0 and beta > 0 (eqs. (12)-(13)), got '
                f"alpha = {self.alpha}, beta = {self.beta}"
            )


class EstimatorSpec(_Spec, frozen=True):
    """The agent's range + odometry filter."""

    process_accel_sigma: Annotated[
        Pos, about("unmodelled acceleration 1-σ [m/s²] (u is known)", "m/s²")
    ] = 0.1
    use_robot_ranges: Annotated[
        bool, about("fuse inter-robot ranges with neighbours' held states")
    ] = True
    peer_max_age_s: Annotated[
        Pos,
        about(
            (
                "fuse a neighbour's ranges only while its held state is at most this old: a held "
                "state is the neighbour's position when it last broadcast, and ranging against it "
                "as if it were current drags every estimate toward the swarm's stale states, the "
                "more the more neighbours (docs/performance.md); a long value (e.g. 25) fuses "
                "every held state, as before"
            ),
            "s",
        ),
    ] = 0.5
    gate_sigmas: Annotated[
        Pos, about("innovation gate: reject ranges beyond this many σ (counted)")
    ] = 5.0

    def __post_init__(self) -> None:
        _check_finite(self)


class LocalisationSpec(_Spec, frozen=True):
    """Where each robot's position information comes from (section 2, Fig. 1-2 of the paper).

    ``followers = "relative"`` is the paper's loop: a follower uses no anchor range; it
    fixes each ranged neighbour in its own body frame from its two modules' ranges
    (eqs. (1)-(7)) and filters those fixes with its odometry and heading. ``"anchors"``:
    followers localise absolutely from the arena's anchors too (and the neighbours'
    broadcasts), a departure kept for comparison. ``leader = "anchors"``: the leader,
    which must follow a path in the world, uses the arena's positioning system (the
    paper's lab had one, §5); ``"odometry"``: dead reckoning from its deployment slot.
    """

    followers: Annotated[
        Literal["relative", "anchors"],
        about(
            "relative: each follower fixes every ranged neighbour in its body frame from its "
            "two modules' ranges (eqs. (1)-(7)) and tracks it with its odometry and the "
            "neighbour's broadcast velocity, using no anchor range; anchors: followers localise"
            " absolutely from the arena's anchors and the neighbours' broadcasts. `swarm run "
            "--localisation` overrides it"
        ),
    ] = "anchors"
    leader: Annotated[
        Literal["anchors", "odometry"],
        about(
            "the leader on the arena's anchors, or on odometry from its deployment slot (then "
            "the whole formation drifts with it)"
        ),
    ] = "anchors"
    velocity_sigma_m_s: Annotated[
        Pos,
        about(
            (
                "relative filter: 1-σ of a neighbour's relative velocity from a fresh broadcast; it"
                " grows by 0.01 m/s per second of the broadcast's age (`agents/relative.py: "
                "HELD_ACCEL_SIGMA`)"
            ),
            "m/s",
        ),
    ] = 0.02
    gate_sigmas: Annotated[
        Pos,
        about(
            "relative filter: reject fixes beyond this many σ (counted); twenty in a row "
            "restart the track from the fix"
        ),
    ] = 4.0

    def __post_init__(self) -> None:
        _check_finite(self)


class SupervisorSpec(_Spec, frozen=True):
    """The state-switching supervisor of §3 (which formation algorithm runs when)."""

    min_dwell_s: Annotated[NonNeg, about("never switch again sooner than this [s]", "s")] = 2.0
    enabled: Annotated[bool, about("False: every robot stays in its nominal mode")] = True
    leaderless: Annotated[
        Literal["virtual_structure", "new_leader"],
        about(
            "what the followers do when the leader is lost: hold the virtual structure, or "
            "promote a new leader"
        ),
    ] = "virtual_structure"
    leader_timeout_s: Annotated[
        Pos, about("leader's held state older than this counts as lost [s]", "s")
    ] = 25.0
    error_enter_m: Annotated[
        Pos, about("formation error above this: behaviour-based recovery [m]", "m")
    ] = 0.6
    error_exit_m: Annotated[
        Pos, about("... and back below this to leave it [m] (must not exceed `error_enter_m`)", "m")
    ] = 0.3
    release_factor: Annotated[
        float,
        msgspec.Meta(ge=1.0),
        about(
            "leave obstacle avoidance once the obstacle is beyond release_factor x "
            "avoidance.safety_distance_m"
        ),
    ] = 1.3
    follow_leader_mode: Annotated[
        bool, about("followers go behaviour-based while the leader avoids")
    ] = True
    log_size: Annotated[int, msgspec.Meta(ge=0, le=1024), about("switches kept in the log")] = 32
    composite: Annotated[
        bool,
        about(
            "followers choose l-φ or l-l from the quality of their leader fix; false: their "
            "nominal mode is `leader_follower`, running `control.follower_law`"
        ),
    ] = True
    ll_enter_ratio: Annotated[
        float,
        msgspec.Meta(ge=1.0),
        about("l-φ → l-l when l-φ's lateral σ exceeds the l-l alternative's σ by this factor"),
    ] = 1.25
    ll_exit_ratio: Annotated[
        float,
        msgspec.Meta(gt=0.0, le=1.0),
        about("... and back to l-φ below this factor"),
    ] = 0.8
    ll_stiffness: Annotated[
        bool,
        about(
            "the l-l alternative's σ counts the l-l law's weaker stiffness 1/(1 − |cos γ|); "
            "false: its sensing error alone"
        ),
    ] = True
    leader_unseen_s: Annotated[
        Pos,
        about(
            "no UWB range to the leader for this long: it is unseen, followers go leaderless [s]",
            "s",
        ),
    ] = 1.0
    fixed_mode: Annotated[
        Literal["", "l-phi", "l-l", "behaviour", "virtual_structure", "leader_follower"],
        about(
            'followers stay in this mode all run ("": the supervisor switches); the leader '
            "keeps its own rules. The ablation (`swarm bench ablation`) uses it"
        ),
    ] = ""

    def __post_init__(self) -> None:
        _check_finite(self)
        if self.error_exit_m > self.error_enter_m:
            raise ValueError(
                f"error_exit_m ({self.error_exit_m} m) must not exceed error_enter_m "
                f"({self.error_enter_m} m): the hysteresis would be inverted"
            )


class AvoidanceSpec(_Spec, frozen=True):
    """The leader's obstacle avoidance of §4."""

    safety_distance_m: Annotated[
        Pos, about("inside this, add a control away from the obstacle [m]", "m")
    ] = 1.5
    gain: Annotated[NonNeg, about("strength of the repulsive control [m/s²]", "m/s²")] = 1.0
    tangential_gain: Annotated[
        NonNeg, about("sideways share of the push (slides round, no dead end)")
    ] = 0.5
    robot_safety_m: Annotated[Pos, about("robot-robot collision avoidance distance [m]", "m")] = 0.6
    robot_gain: Annotated[NonNeg, about("strength of the robot-robot repulsion [m/s²]", "m/s²")] = (
        1.0
    )

    def __post_init__(self) -> None:
        _check_finite(self)


class ClockSpec(_Spec, frozen=True):
    """Time model (docs/design.md, "Time").

    lockstep: the sim waits up to ``deadline_s`` (wall clock) for each frame's commands;
    realtime: frames leave every h on the wall clock and a command later than
    min(``deadline_s``, h) after its frame counts as a miss (it still applies when it
    arrives, even in a later frame, unless a newer one did). Missed robots keep their last
    command for ``command_hold_s``, then brake to rest until a new one comes.
    """

    mode: Annotated[Literal["lockstep", "realtime"], about("time model")] = "lockstep"
    deadline_s: Annotated[
        Pos, about("wall-clock wait for each command before it counts as missed [s]", "s")
    ] = 5.0
    start_timeout_s: Annotated[
        Pos, about("wait for every agent's liveliness token before frame 0 [s]", "s")
    ] = 60.0
    command_hold_s: Annotated[
        Pos,
        about(
            "realtime: a robot whose last command is older than this brakes to rest "
            "rather than coast on it (a cut link, a frozen agent) [s]",
            "s",
        ),
    ] = 0.3

    def __post_init__(self) -> None:
        _check_finite(self)


class Scenario(_Spec, frozen=True):
    """A whole experiment."""

    name: Annotated[str, about("scenario name, shown in reports and the default output directory")]
    description: Annotated[str, about("one line for `swarm scenarios`")] = ""
    robots: Annotated[
        int,
        msgspec.Meta(ge=1, le=MAX_ROBOTS),
        about("number of robots N (robot 0 is the leader)"),
    ] = 4
    duration_s: Annotated[
        float, msgspec.Meta(gt=0.0, le=1e6), about("length of the run [s]", "s")
    ] = 60.0
    period_s: Annotated[float, msgspec.Meta(gt=0.0, le=10.0), about("h, UWB refresh [s]", "s")] = (
        0.1
    )
    warmup_s: Annotated[NonNeg, about("frames before this are left out of RMSE [s]", "s")] = 10.0
    seed: Annotated[
        Annotated[int, msgspec.Meta(ge=0)],
        about("seed of the one random generator of the run (same seed, same run)"),
    ] = 1
    arena: ArenaSpec = ArenaSpec()
    path: PathSpec = PathSpec()
    formation: FormationSpec = FormationSpec()
    uwb: UwbSpec = UwbSpec()
    odometry: OdometrySpec = OdometrySpec()
    dynamics: DynamicsSpec = DynamicsSpec()
    control: ControlSpec = ControlSpec()
    trigger: TriggerSpec = TriggerSpec()
    estimator: EstimatorSpec = EstimatorSpec()
    clock: ClockSpec = ClockSpec()
    obstacles: Annotated[
        list[ObstacleSpec], about("static obstacles: circles and polygons ([[obstacles]] tables)")
    ] = []
    lidar: LidarSpec = LidarSpec()
    supervisor: SupervisorSpec = SupervisorSpec()
    avoidance: AvoidanceSpec = AvoidanceSpec()
    localisation: LocalisationSpec = LocalisationSpec()

    def __post_init__(self) -> None:
        _check_finite(self)
        if len(self.formation.offsets) < self.robots:
            raise ValueError(
                f"formation.offsets has {len(self.formation.offsets)} entries for "
                f"{self.robots} robots (use `swarm run --robots N` to generate more)"
            )
        if self.warmup_s >= self.duration_s:
            raise ValueError("warmup_s must be shorter than duration_s")
        if self.frames < 1:
            raise ValueError(
                f"duration_s = {self.duration_s:g} is shorter than one frame "
                f"(period_s = {self.period_s:g})"
            )
        if self.frames > MAX_FRAMES:
            raise ValueError(
                f"duration_s / period_s = {self.frames:,} frames; at most {MAX_FRAMES:,}"
            )
        if self.control.delay_s > self.period_s:
            raise ValueError(
                f"control.delay_s = {self.control.delay_s} exceeds period_s = {self.period_s}: "
                "eq. (11) assumes 0 <= τ <= h"
            )
        bad = [i for i in self.lidar.carriers if not 0 <= i < self.robots]
        if bad:
            raise ValueError(f"lidar.carriers names robots {bad}, outside 0..{self.robots - 1}")
        _check_stability(self)
        _check_extent(self)

    @property
    def frames(self) -> int:
        """Number of frames of the run."""
        return math.floor(self.duration_s / self.period_s + 1e-9)

    def with_overrides(self, **changes: object) -> Scenario:
        """This scenario with ``changes``, every field validated again as at load.

        Parameters
        ----------
        **changes
            A top-level field takes its new value (``seed=3``); a section takes a dict of
            the fields to change in it (``trigger={"rule": "periodic"}``, the others kept)
            or a whole section struct.

        Returns
        -------
        Scenario
            Decoded again from the merged fields (``msgspec.convert``): the bounds, the
            unknown-field check and every ``__post_init__`` check (eq. (16) included) run,
            which ``msgspec.structs.replace`` would skip. Use this, never ``replace``, to
            change a scenario.

        Raises
        ------
        ScenarioError
            "override: field trigger.heartbeat_s: ...", or an unknown field.
        """
        raw = msgspec.to_builtins(self)
        for key, value in changes.items():
            if key not in raw:
                raise ScenarioError(f"override: unknown scenario field {key!r}")
            new = msgspec.to_builtins(value)
            if isinstance(value, dict) and isinstance(raw[key], dict):
                new = {**raw[key], **new}
            raw[key] = new
        try:
            return msgspec.convert(raw, Scenario)
        except msgspec.ValidationError as exc:
            raise ScenarioError(f"override: {_explain(exc)}") from exc


def _check_stability(sc: Scenario) -> None:
    """Refuse gains whose sampled, delayed error loop (eq. (16)) is unstable.

    The largest total neighbour weight is the cap, or what N - 2 follower neighbours can
    reach below it (:func:`protocol.stability.worst_spectral_radius`).
    """
    ctl = sc.control
    w = min(ctl.max_neighbour_weight, ctl.neighbour_weight * max(sc.robots - 2, 0))
    rho, mu = worst_spectral_radius(ctl.k1, ctl.k2, sc.period_s, ctl.delay_s, ctl.pinning, w)
    if rho > 1.0 + 1e-9:
        raise ValueError(
            f"control: k1 = {ctl.k1}, k2 = {ctl.k2} with h = {sc.period_s} s and "
            f"τ = {ctl.delay_s} s make the sampled error loop of eq. (16) unstable "
            f"(spectral radius {rho:.3f} > 1 at μ = {mu.real:.2f}{mu.imag:+.2f}j of L + C): "
            "lower the gains or the weights"
        )


#: how far from the origin a formation may reach over its run [m]: a tenth of the bound of
#: every coordinate on the wire (protocol.messages.Real); beyond it the tap dropped every
#: truth frame as invalid and a run ended with no error measured
WORLD_LIMIT_M = 1e5


def _check_extent(sc: Scenario) -> None:
    """Refuse a path or formation that leaves :data:`WORLD_LIMIT_M`, or that cannot be
    evaluated over the run (sampled at 1,001 instants: a bound, not a proof)."""
    import numpy as np

    from protocol.paths import path_reference  # it imports this module's types

    t = np.linspace(0.0, sc.duration_s, 1001)
    try:
        with np.errstate(all="ignore"):
            ref = path_reference(sc.path, t)
    except (ArithmeticError, ValueError) as exc:
        raise ValueError(f"path: cannot be evaluated over the run ({exc})") from exc
    # The reference's kinematics feed the laws and the trigger, which refuse non-finite
    # input: a speed of 1e300 gave NaN velocities mid-run.
    kinematics = np.concatenate([ref.position, ref.velocity, ref.acceleration], axis=None)
    if not np.isfinite(kinematics).all():
        raise ValueError("path: its position, velocity or acceleration overflows over the run")
    offsets = max(math.hypot(*d) for d in sc.formation.offsets[: sc.robots])
    reach = float(np.max(np.hypot(ref.position[:, 0], ref.position[:, 1])))
    reach += offsets + sc.formation.initial_error_m
    if reach > WORLD_LIMIT_M:
        raise ValueError(
            f"path and formation: the robots reach {reach:.3g} m from the origin; at most "
            f"{WORLD_LIMIT_M:g} m"
        )


def builtin_names() -> list[str]:
    """Names of the scenarios shipped in ``protocol/scenarios``."""
    files = resources.files("protocol").joinpath("scenarios")
    return sorted(p.name[:-5] for p in files.iterdir() if p.name.endswith(".toml"))


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a built-in scenario by name, or a ``.toml`` / ``.json`` file by path.

    Raises
    ------
    ScenarioError
        Naming the file, the field and the reason.
    """
    text: bytes
    p = Path(name_or_path)
    # A built-in's name is the built-in unless a file of that name is here: `runs/circle` is
    # `swarm run circle`'s own output directory, and from `runs/` it shadowed the scenario.
    builtin = isinstance(name_or_path, str) and name_or_path in builtin_names() and not p.is_file()
    if not builtin and (p.suffix in (".toml", ".json") or p.exists()):
        if not p.is_file():
            raise ScenarioError(f"{p}: no such scenario file")
        label, text = str(p), p.read_bytes()
    else:
        name = str(name_or_path)
        res = resources.files("protocol").joinpath("scenarios", f"{name}.toml")
        if not res.is_file():
            raise ScenarioError(
                f"unknown scenario {name!r}: built-in ones are {', '.join(builtin_names())}, "
                "or give a path to a .toml file"
            )
        label, text = f"<built-in {name}>", res.read_bytes()
    return decode_scenario(text, label, json=p.suffix == ".json")


def decode_scenario(text: bytes, label: str = "<scenario>", *, json: bool = False) -> Scenario:
    """Decode scenario bytes (TOML, or JSON with ``json=True``); see :func:`load_scenario`."""
    try:
        if json:
            return msgspec.json.decode(text, type=Scenario)
        raw = tomllib.loads(text.decode("utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{label}: not valid TOML: {exc}") from exc
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"{label}: not UTF-8 text: {exc}") from exc
    except msgspec.ValidationError as exc:
        raise ScenarioError(f"{label}: {_explain(exc)}") from exc
    except msgspec.DecodeError as exc:
        raise ScenarioError(f"{label}: not valid JSON: {exc}") from exc
    try:
        return msgspec.convert(raw, Scenario)
    except msgspec.ValidationError as exc:
        raise ScenarioError(f"{label}: {_explain(exc)}") from exc


def _explain(exc: msgspec.ValidationError) -> str:
    """Turn msgspec's "reason - at `$.uwb.sigma_m`" into "field uwb.sigma_m: reason"."""
    msg = str(exc)
    reason, sep, where = msg.rpartition(" - at `")
    if not sep:
        return msg
    field = where.rstrip("`").removeprefix("$").removeprefix(".") or "(top level)"
    return f"field {field}: {reason}"


def encode_scenario(scenario: Scenario) -> bytes:
    """The resolved scenario as JSON (what ``swarm run`` hands to every process)."""
    return msgspec.json.format(msgspec.json.encode(scenario), indent=2)


def resize(scenario: Scenario, robots: int) -> Scenario:
    """The scenario with ``robots`` robots, generating offsets beyond the given ones.

    Extra followers are placed on a square grid of pitch ``formation.spacing_m`` around
    the leader, behind it first, on grid points at least ``spacing_m`` from every offset
    already placed (the given ones need not lie on the grid).
    """
    if not 1 <= robots <= MAX_ROBOTS:
        raise ScenarioError(f"--robots must be from 1 to {MAX_ROBOTS:,}, got {robots}")
    given = scenario.formation.offsets
    offsets = list(given)
    s = scenario.formation.spacing_m
    ring = 1
    while len(offsets) < robots:
        cells = [
            (gx, gy)
            for gx in range(-ring, ring + 1)
            for gy in range(-ring, ring + 1)
            if max(abs(gx), abs(gy)) == ring
        ]
        # Behind the leader first (negative x), then sideways, then ahead.
        cells.sort(key=lambda c: (c[0], abs(c[1]), c[1]))
        for gx, gy in cells:
            if len(offsets) >= robots:
                break
            p = (gx * s, gy * s)
            # Against the given offsets only: distinct grid points are s apart already
            # (against all of them, 100,000 robots took half an hour here).
            if all(math.dist(p, q) >= s - 1e-9 for q in given):
                offsets.append(p)
        ring += 1
    return scenario.with_overrides(robots=robots, formation={"offsets": offsets[:robots]})


def limit_neighbourhood(
    scenario: Scenario, max_neighbours: int, range_m: float, anchor_spacing_m: float
) -> Scenario:
    """The scenario with a neighbour-limited topology, for swarms of hundreds or more.

    N_i(t) is limited to the ``max_neighbours`` nearest robots; the UWB and comm ranges to
    ``range_m`` (kept if already shorter), so that each robot's per-frame work and
    sensor frame are bounded by its neighbourhood rather than by N; and, since few of the
    scenario's anchors are then in range, anchors are added on a square grid of pitch
    ``anchor_spacing_m`` over the ground the formation covers along its path.
    """
    xs = [x for x, _ in scenario.formation.offsets]
    ys = [y for _, y in scenario.formation.offsets]
    reach = scenario.path.radius + anchor_spacing_m
    cx, cy = scenario.path.center
    x0, x1 = cx + min(xs) - reach, cx + max(xs) + reach
    y0, y1 = cy + min(ys) - reach, cy + max(ys) + reach
    nx = math.ceil((x1 - x0) / anchor_spacing_m) + 1
    ny = math.ceil((y1 - y0) / anchor_spacing_m) + 1
    grid = [
        (x0 + i * anchor_spacing_m, y0 + j * anchor_spacing_m) for i in range(nx) for j in range(ny)
    ]
    return scenario.with_overrides(
        control={
            "max_neighbours": max_neighbours,
            "comm_range_m": min(scenario.control.comm_range_m, range_m),
        },
        uwb={"max_range_m": min(scenario.uwb.max_range_m, range_m)},
        arena={"anchors": [*scenario.arena.anchors, *grid]},
    )

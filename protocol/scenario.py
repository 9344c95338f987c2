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

__all__ = [
    "Scenario",
    "ScenarioError",
    "builtin_names",
    "load_scenario",
    "resize",
]

Pos = Annotated[float, msgspec.Meta(gt=0.0)]
NonNeg = Annotated[float, msgspec.Meta(ge=0.0)]
Prob = Annotated[float, msgspec.Meta(ge=0.0, le=1.0)]
Point = tuple[float, float]


class ScenarioError(ValueError):
    """A scenario file that cannot be used: names the file, the field and the reason."""


class _Spec(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    pass


class ArenaSpec(_Spec, frozen=True):
    """The arena: bounds and fixed UWB anchors (DESIGN.md "Who knows where the path is?")."""

    bounds: tuple[float, float, float, float] = (
        -8.0,
        -8.0,
        8.0,
        8.0,
    )  #: x_min y_min x_max y_max [m]
    anchors: list[Point] = []  #: fixed UWB anchor positions [m, world]

    def __post_init__(self) -> None:
        x0, y0, x1, y1 = self.bounds
        if not (x1 > x0 and y1 > y0):
            raise ValueError("bounds must be [x_min, y_min, x_max, y_max] with max > min")


class PathSpec(_Spec, frozen=True):
    """The leader's reference path x_0(t)."""

    kind: Literal["circle", "sine", "line", "figure8", "waypoints"] = "circle"
    center: Point = (0.0, 0.0)  #: circle/figure8 centre; sine/line start [m]
    radius: Pos = 4.0  #: circle radius, figure8 half-width [m]
    speed: Pos = 0.2  #: [m/s] along the path (sine: along x)
    phase: float = 0.0  #: circle/figure8 start angle; line heading [rad]
    ccw: bool = True  #: circle direction
    amplitude: NonNeg = 1.0  #: sine amplitude [m]
    wavelength: Pos = 6.0  #: sine wavelength [m]
    points: list[Point] = []  #: waypoints [m]
    loop: bool = False  #: waypoints: return to the first point and repeat

    def __post_init__(self) -> None:
        if self.kind == "waypoints":
            if len(self.points) < 2:
                raise ValueError("a waypoints path needs at least 2 points")
            if any(a == b for a, b in zip(self.points, self.points[1:], strict=False)):
                raise ValueError("consecutive waypoints must differ")


class FormationSpec(_Spec, frozen=True):
    """Formation offsets x_di of eq. (11): robot i's place relative to the leader."""

    offsets: list[Point] = msgspec.field(
        default_factory=lambda: [(0.0, 0.0), (1.2, 0.0), (-0.6, 1.04), (-0.6, -1.04)]
    )  #: [m]
    rotate_with_path: bool = False  #: offsets turn with the reference heading
    spacing_m: Pos = 1.0  #: spacing of offsets generated for extra robots (--robots N)
    initial_error_m: NonNeg = 0.2  #: 1-σ scatter of the start positions around the reference

    def __post_init__(self) -> None:
        if not self.offsets:
            raise ValueError("at least one offset (the leader's) is needed")
        if self.offsets[0] != (0.0, 0.0):
            raise ValueError("offsets[0] is the leader's and must be [0.0, 0.0]")


class UwbSpec(_Spec, frozen=True):
    """UWB modules and their two-way ranging (DW1000-class defaults)."""

    sigma_m: NonNeg = 0.10  #: range noise 1-σ [m]
    baseline_m: Pos = 0.3  #: l0, distance between a robot's modules A and B [m]
    max_range_m: Pos = 30.0  #: no range beyond this [m]
    nlos_probability: Prob = 0.0  #: chance a range is non-line-of-sight (positive bias)
    nlos_bias_m: NonNeg = 0.3  #: mean of the exponential NLOS bias [m]
    outlier_probability: Prob = 0.0  #: chance a range is a uniform outlier in [0, max]
    dropout_probability: Prob = 0.0  #: chance a range is not delivered


class OdometrySpec(_Spec, frozen=True):
    """Wheel odometry and heading sensing."""

    sigma_v: NonNeg = 0.02  #: velocity noise 1-σ per axis [m/s]
    heading_sigma_rad: NonNeg = 0.0  #: heading noise 1-σ [rad]


class DynamicsSpec(_Spec, frozen=True):
    """Robot motion model, eq. (8)."""

    model: Literal["double_integrator"] = "double_integrator"
    max_accel: Pos = 2.0  #: |u| limit [m/s²]
    max_speed: Pos = 1.5  #: |v| limit [m/s]


class ControlSpec(_Spec, frozen=True):
    """Gains of the formation law, eq. (11)."""

    k1: Pos = 1.0  #: position gain [1/s²]
    k2: Pos = 1.8  #: velocity gain [1/s]
    pinning: NonNeg = 1.0  #: c_i0, weight of the reference (pinning) term
    neighbour_weight: NonNeg = 0.25  #: a_ij for neighbours within comm range
    comm_range_m: Pos = 30.0  #: neighbours N_i(t): robots within this distance [m]


class TriggerSpec(_Spec, frozen=True):
    """When a robot broadcasts its state, eqs. (12)-(14)."""

    rule: Literal["guarded", "paper", "dynamic", "periodic"] = "guarded"
    alpha: NonNeg = 0.2  #: eq. (12) relative threshold on δ_ix
    beta: NonNeg = 0.2  #: eq. (13) relative threshold on δ_iv
    deadband_sigmas: NonNeg = 3.0  #: absolute dead-band, in σ of the estimate
    heartbeat_s: Pos = 10.0  #: maximum silence [s]
    min_interval_s: NonNeg = (
        0.0  #: never two broadcasts closer than this [s] (frames bound it by h)
    )
    dynamic_lambda: Pos = 1.0  #: dynamic rule: decay rate of η [1/s]
    dynamic_theta: Pos = 1.0  #: dynamic rule: weight of η in the condition


class EstimatorSpec(_Spec, frozen=True):
    """The agent's range + odometry filter."""

    process_accel_sigma: Pos = 0.5  #: unmodelled acceleration 1-σ [m/s²]
    use_robot_ranges: bool = True  #: fuse inter-robot ranges with neighbours' held states


class ClockSpec(_Spec, frozen=True):
    """Time model (DESIGN.md "Time")."""

    mode: Literal["lockstep", "realtime"] = "lockstep"
    deadline_s: Pos = 5.0  #: wall-clock wait for each command before it counts as missed [s]
    start_timeout_s: Pos = 60.0  #: wait for every agent's liveliness token before frame 0 [s]


class Scenario(_Spec, frozen=True):
    """A whole experiment."""

    name: str
    description: str = ""
    robots: Annotated[int, msgspec.Meta(ge=1, le=100_000)] = 4
    duration_s: Pos = 60.0
    period_s: Annotated[float, msgspec.Meta(gt=0.0, le=10.0)] = 0.1  #: h, UWB refresh [s]
    warmup_s: NonNeg = 10.0  #: frames before this are left out of RMSE [s]
    seed: int = 1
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

    def __post_init__(self) -> None:
        if len(self.formation.offsets) < self.robots:
            raise ValueError(
                f"formation.offsets has {len(self.formation.offsets)} entries for "
                f"{self.robots} robots (use `swarm run --robots N` to generate more)"
            )
        if self.warmup_s >= self.duration_s:
            raise ValueError("warmup_s must be shorter than duration_s")

    @property
    def frames(self) -> int:
        """Number of frames of the run."""
        return math.floor(self.duration_s / self.period_s + 1e-9)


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
    if p.suffix in (".toml", ".json") or p.exists():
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

    Extra followers are placed on a square grid behind the leader at
    ``formation.spacing_m``, skipping places already taken.
    """
    if robots < 1:
        raise ScenarioError(f"--robots must be >= 1, got {robots}")
    offsets = list(scenario.formation.offsets)
    s = scenario.formation.spacing_m
    taken = {(round(x / s), round(y / s)) for x, y in offsets}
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
        for c in cells:
            if len(offsets) >= robots:
                break
            if c not in taken:
                taken.add(c)
                offsets.append((c[0] * s, c[1] * s))
        ring += 1
    formation = msgspec.structs.replace(scenario.formation, offsets=offsets[: max(robots, 1)])
    return msgspec.structs.replace(scenario, robots=robots, formation=formation)

"""Event triggers: when robot i broadcasts its state, eqs. (12)-(14) of the paper.

The agent evaluates its trigger once per frame (every UWB refresh period ``h``) with a
:class:`TriggerInput` and broadcasts its state only when :meth:`Trigger.decide` returns
a :class:`Firing`. Neighbours hold the last broadcast value until the next one, as
``trigger.hold`` holds it (:func:`hold`): zero-order in the paper (``"zero"``), a
follower's decaying back to its slot by default (``"decay"``), and second-order while a
robot announces a manoeuvre acceleration ū. When a trigger fires it has already recorded
the input as the last broadcast ``(t_k, δ(t_k), x̄(t_k), v̄(t_k))``.

Five rules share that interface:

``PaperTrigger``
    eqs. (12)-(14) exactly as written. On noisy estimates it fires on almost every frame
    once ``δ(t_k) ≈ 0`` (its threshold goes to zero: Zeno behaviour, bounded only by
    the frame sampling).
``Eq14Trigger``
    eqs. (12)-(14) as written, on the paper's ``e_ix = δ_ix(t) - δ_ix(t_k)``, plus one
    labelled noise term ``ε`` (the σ of ``δ`` propagated from the estimates'
    uncertainty, :func:`delta_sigma`, times ``noise_sigmas``), a heartbeat and a
    minimum interval.
``GuardedTrigger``
    the paper's relative threshold on the hold error of the broadcast state ``x̄``,
    plus an absolute dead-band from the hold error's uncertainty, a heartbeat (maximum
    silence) and a minimum interval.
``DynamicTrigger``
    Girard's dynamic triggering (IEEE TAC 60(7), 2015) on the guarded rule's quantities:
    an internal budget ``η >= 0`` lets marginal threshold crossings pass.
``PeriodicTrigger``
    fires every frame: the baseline the bandwidth benchmark compares against.

Every rule is built from a :class:`protocol.scenario.TriggerSpec`, which holds the
parameters' defaults and bounds and checks them once, at load; the rules hold neither.
Everything here is pure: time, parameters and signals are arguments.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Final, Literal, Protocol, get_args, get_type_hints

import msgspec
import numpy as np
from numpy.typing import ArrayLike, NDArray

from protocol.scenario import TriggerSpec

__all__ = [
    "AUTO_HOLD_MAX_ROBOTS",
    "RULES",
    "TIME_EPS_S",
    "DynamicTrigger",
    "Eq14Trigger",
    "Firing",
    "FiringReason",
    "GuardedTrigger",
    "PaperTrigger",
    "PeriodicTrigger",
    "Trigger",
    "TriggerInput",
    "deadband_per_sigma",
    "delta_sigma",
    "held_floats",
    "hold",
    "hold_decay",
    "make_trigger",
    "resolve_deadband",
]

TIME_EPS_S: Final[float] = 1e-9
"""[s] Slack in time comparisons, so frames at multiples of ``h`` are not missed by
float rounding (``0.1 * 3 < 0.3``)."""

FiringReason = Literal["first", "threshold", "heartbeat", "periodic", "mode", "rejoin"]
"""Why a trigger fired: the first evaluation, its threshold condition, the maximum
silence, the periodic baseline, or a forced broadcast (:meth:`Trigger.force`) because the
robot's supervisor switched mode (§3: neighbours switch on each other's modes) or a lost
neighbour rejoined (it holds nothing of this robot's state)."""

_REASONS: Final[tuple[str, ...]] = get_args(FiringReason)

RULES: Final[tuple[str, ...]] = get_args(get_type_hints(TriggerSpec)["rule"])
"""Rule names accepted by :func:`make_trigger` (those of ``TriggerSpec.rule``)."""


def _vector(
    value: ArrayLike, name: str, shape: tuple[int, ...] | None = None
) -> NDArray[np.float64]:
    """A read-only copy of ``value``, a finite non-empty 1-D vector (of ``shape`` if given)."""
    arr = np.array(value, dtype=np.float64)  # a private copy: the caller may reuse its buffer
    if arr.ndim != 1 or arr.size == 0:
        raise ValueError(f"{name} must be a non-empty 1-D vector, got shape {arr.shape}")
    if shape is not None and arr.shape != shape:
        raise ValueError(f"{name} has shape {arr.shape}, expected {shape}")
    if not all(map(math.isfinite, arr.tolist())):  # a (2,) vector: np.all costs 10x more
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    arr.setflags(write=False)
    return arr


def _nonneg(value: float, name: str, unit: str) -> float:
    v = float(value)
    if not math.isfinite(v) or v < 0.0:
        raise ValueError(f"{name} must be finite and >= 0 [{unit}], got {value!r}")
    return v


class TriggerInput:
    """What the trigger sees at one frame.

    Parameters
    ----------
    t : float [s]
        Sim time of this frame; strictly increasing from one :meth:`Trigger.decide`
        call to the next.
    delta_x : (2,) [m]
        ``δ_ix(t)``, the formation error of eq. (11), computed with the neighbours' held
        states.
    delta_v : (2,) [m/s]
        ``δ_iv(t)``.
    state_x : (2,) [m, world]
        ``x̄_i(t) = x_i - x_0(t) - x_di(t)``, the error coordinates of eq. (15) taken against
        the reference path x_0(t) (not robot 0's state): what is broadcast.
    state_v : (2,) [m/s, world]
        ``v̄_i(t) = v_i - v_0(t) - ẋ_di(t)`` (ẋ_di = 0 unless
        ``formation.rotate_with_path``).
    sigma_x : float [m]
        1-σ (per axis) uncertainty of the position estimate.
    sigma_v : float [m/s]
        1-σ (per axis) uncertainty of the velocity estimate.
    sigma_delta_x : float [m]
        1-σ (per axis) of ``δ_ix(t)`` due to the estimates' noise (own and held
        neighbours'), :func:`delta_sigma`; sets the noise term of :class:`Eq14Trigger`.
    sigma_delta_v : float [m/s]
        1-σ (per axis) of ``δ_iv(t)`` likewise.
    state_u : (2,) [m/s², world] or None
        ``ū_i``, the manoeuvre acceleration announced with the state (None: none; the
        state is then held zero-order as in the paper, or a follower's decaying with
        ``trigger.hold = "decay"``, the default). A robot that announces it is held to
        second order by its neighbours (:func:`hold`), and the guarded and dynamic rules
        measure its hold error against that same hold.

    Notes
    -----
    The signals of eqs. (11)-(15) of the paper at one sampling instant. Any common
    dimension ``n >= 1`` works (the paper has ``x_i ∈ R^n``); this project uses 2. The
    arrays are copied and made read-only, so a recorded broadcast cannot change under
    the trigger. Raises ``ValueError`` on bad shapes or non-finite values.
    """

    t: Final[float]
    delta_x: Final[NDArray[np.float64]]
    delta_v: Final[NDArray[np.float64]]
    state_x: Final[NDArray[np.float64]]
    state_v: Final[NDArray[np.float64]]
    sigma_x: Final[float]
    sigma_v: Final[float]
    sigma_delta_x: Final[float]
    sigma_delta_v: Final[float]
    state_u: Final[NDArray[np.float64] | None]

    def __init__(
        self,
        t: float,
        delta_x: ArrayLike,
        delta_v: ArrayLike,
        state_x: ArrayLike,
        state_v: ArrayLike,
        sigma_x: float = 0.0,
        sigma_v: float = 0.0,
        sigma_delta_x: float = 0.0,
        sigma_delta_v: float = 0.0,
        state_u: ArrayLike | None = None,
    ) -> None:
        # A plain class, not a frozen dataclass: mypyc compiles this __init__, where a
        # dataclass's is generated Python that sets each field through object.__setattr__
        # (3.9 % of a compiled step's instructions at 4 robots went to it).
        tt = float(t)
        if not math.isfinite(tt):
            raise ValueError(f"t must be finite [s], got {t!r}")
        self.t = tt
        self.delta_x = _vector(delta_x, "delta_x")
        shape = self.delta_x.shape
        self.delta_v = _vector(delta_v, "delta_v", shape)
        self.state_x = _vector(state_x, "state_x", shape)
        self.state_v = _vector(state_v, "state_v", shape)
        self.state_u = None if state_u is None else _vector(state_u, "state_u", shape)
        self.sigma_x = _nonneg(sigma_x, "sigma_x", "m")
        self.sigma_v = _nonneg(sigma_v, "sigma_v", "m/s")
        self.sigma_delta_x = _nonneg(sigma_delta_x, "sigma_delta_x", "m")
        self.sigma_delta_v = _nonneg(sigma_delta_v, "sigma_delta_v", "m/s")


class Firing(msgspec.Struct, frozen=True):
    """A decision to broadcast.

    Parameters
    ----------
    reason : {"first", "threshold", "heartbeat", "periodic"}
        ``"first"``: the first evaluation always broadcasts. ``"threshold"``: the rule's
        condition (eq. (14) for the paper's rule, its guarded or dynamic variant
        otherwise). ``"heartbeat"``: the maximum silence was reached. ``"periodic"``:
        the every-frame baseline.

    Notes
    -----
    A firing is a trigger instant ``t_{k+1}`` of eq. (14) of the paper.
    """

    reason: FiringReason

    def __post_init__(self) -> None:
        if self.reason not in _REASONS:
            raise ValueError(f"unknown firing reason {self.reason!r}; expected one of {_REASONS}")


class Trigger(Protocol):
    """The interface of every rule.

    Attributes
    ----------
    counts : dict[str, int]
        Firings so far by reason; their sum is the number of broadcasts.
    frames : int
        Number of :meth:`decide` calls (frames evaluated).
    last : TriggerInput or None
        The last broadcast ``(t_k, δ(t_k), x̄(t_k), v̄(t_k))``, None before the first.
    reads_delta_sigma : bool
        The rule reads ``TriggerInput.sigma_delta_x``/``_v`` (:class:`Eq14Trigger`'s noise
        term); where False the caller may leave them 0 rather than compute them.

    Notes
    -----
    One trigger per robot; the mechanism of eqs. (12)-(14) of the paper, sampled at
    the UWB frames.
    """

    counts: dict[str, int]
    frames: int
    last: TriggerInput | None
    reads_delta_sigma: bool

    def decide(self, inp: TriggerInput) -> Firing | None:
        """Evaluate the rule at this frame.

        Parameters
        ----------
        inp : TriggerInput
            This frame's signals; ``inp.t`` strictly greater than at the previous call.

        Returns
        -------
        Firing or None
            A Firing means: broadcast ``x̄_i(t), v̄_i(t)`` now; ``inp`` has then been
            recorded as the last broadcast. None: stay silent (neighbours hold).

        Raises
        ------
        ValueError
            If time does not increase or the state dimension changes.

        Notes
        -----
        One sampled evaluation of eq. (14) of the paper (or of its variant).
        """
        ...

    def force(self, inp: TriggerInput, reason: FiringReason = "mode") -> Firing:
        """Record a broadcast the rule did not ask for (a supervisor mode switch).

        Notes
        -----
        An extra trigger instant of eq. (14) of the paper (§3). Not subject to
        ``min_interval_s``: a mode change is always broadcast at once (the supervisor's
        dwell time bounds how often it happens).
        """
        ...


class _Base:
    """Shared bookkeeping: counts, the last broadcast, time checks."""

    _reasons: tuple[FiringReason, ...] = ("first", "threshold")
    reads_delta_sigma: bool = False

    def __init__(self) -> None:
        self.counts: dict[str, int] = dict.fromkeys(self._reasons, 0)
        self.frames: int = 0
        self.last: TriggerInput | None = None
        self._t_prev: float | None = None

    def _step_time(self, inp: TriggerInput) -> float | None:
        """Check monotonic time, count the frame; return the previous frame's time."""
        prev = self._t_prev
        if prev is not None and not inp.t > prev:
            raise ValueError(f"frame time must increase strictly: got t={inp.t!r} after t={prev!r}")
        if self.last is not None and inp.state_x.shape != self.last.state_x.shape:
            raise ValueError(
                f"state dimension changed from {self.last.state_x.shape} to {inp.state_x.shape}"
            )
        self._t_prev = inp.t
        self.frames += 1
        return prev

    def force(self, inp: TriggerInput, reason: FiringReason = "mode") -> Firing:
        """Record a broadcast sent for a reason outside the rule (a mode switch).

        Parameters
        ----------
        inp : TriggerInput
            This frame's signals, already passed to :meth:`decide` at this frame (which
            returned None); they become the last broadcast ``t_k``.
        reason : FiringReason
            Counted under this reason (default ``"mode"``).

        Returns
        -------
        Firing

        Notes
        -----
        A trigger instant of eq. (14) of the paper that the supervisor (§3) adds: the
        hold errors restart from it exactly as after a threshold firing.
        """
        return self._fire(inp, reason)

    def _on_margins(
        self,
        inp: TriggerInput,
        m: tuple[float, float] | None,
        min_interval_s: float,
        heartbeat_s: float,
    ) -> Firing | None:
        """Fire on the first frame, on a positive margin ``m`` (eq. (14): f_ix > 0 or
        f_iv > 0), or on the heartbeat; never within ``min_interval_s`` of the last."""
        last = self.last
        if last is None or m is None:
            return self._fire(inp, "first")
        silence = inp.t - last.t
        if silence < min_interval_s - TIME_EPS_S:
            return None
        if m[0] > 0.0 or m[1] > 0.0:
            return self._fire(inp, "threshold")
        if silence >= heartbeat_s - TIME_EPS_S:
            return self._fire(inp, "heartbeat")
        return None

    def _fire(self, inp: TriggerInput, reason: FiringReason) -> Firing:
        self.last = inp
        self.counts[reason] = self.counts.get(reason, 0) + 1
        return Firing(reason)


#: a (2,) vector as held in a message (tuple, list) or computed (array)
Vector = Sequence[float] | NDArray[np.float64]


def _norm(v: NDArray[np.float64]) -> float:
    """‖v‖₂ as ``np.linalg.norm`` computes it, the root of ``v·v``, without its Python-level
    argument handling (a rule takes up to eight a frame)."""
    x = v.ravel()
    return math.sqrt(float(x.dot(x)))


def hold(
    x: Vector,
    v: Vector,
    u: Vector | None,
    tau: float,
    horizon: float,
    decay_s: float = 0.0,
    fresh_s: float = 0.0,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """What a neighbour holds of a broadcast ``(x̄_k, v̄_k, ū_k)`` ``tau`` seconds after it.

    Parameters
    ----------
    x, v : (2,) [m], [m/s], world
        The broadcast ``x̄_i(t_k)``, ``v̄_i(t_k)`` (eq. (15)).
    u : (2,) [m/s², world] or None
        The manoeuvre acceleration ``ū_i(t_k)`` announced with them; None: none.
    tau : float [s]
        ``t - t_k`` (negative values count as 0).
    horizon : float [s]
        ``trigger.hold_horizon_s``: τ is capped at it, so that a lost broadcast leaves
        the neighbours holding the state where the extrapolation ended, not one that
        runs away quadratically.
    decay_s : float [s]
        ``trigger.hold_decay_s`` with ``trigger.hold = "decay"``, else 0: the time constant
        T of the decaying hold of a broadcast without ``ū``.
    fresh_s : float [s]
        The decay starts this long after the broadcast (the frame period h): a state
        heard at the next frame is taken as sent, so periodic broadcasting is unchanged.

    Returns
    -------
    (x̄, v̄) : (2,), (2,)
        Without ``ū``: ``(x̄_k, v̄_k)`` (the paper's zero-order hold), or with
        ``decay_s = T > 0`` the robot's return to its reference, ``(x̄_k + v̄_k T (1 -
        e^(-s/T)), v̄_k e^(-s/T))`` with ``s = τ - fresh_s`` (nothing before ``s > 0``).
        With ``ū``: the double integrator of eq. (8) run forward, ``(x̄_k + v̄_k τ + ½ ū_k
        τ², v̄_k + ū_k τ)`` with τ at most ``horizon``.

    Notes
    -----
    The zero-order hold is the paper's ("the zero-order retainer will be used to maintain
    its status when not transmitting", after eq. (14)). The second-order hold is a
    labelled addition for a robot that manoeuvres on purpose (the leader avoiding an
    obstacle, §4): a model-based hold in the sense of J. Lunze and D. Lehmann, "A
    state-feedback approach to event-based control", Automatica 46(1):211-215, 2010, with
    the sender's trigger measuring its hold error against the same model
    (docs/design.md, "Manoeuvres").

    The decaying hold is a second labelled addition, a model-based hold of the same kind
    for a robot that tracks its reference: its velocity deviation v̄ is the formation
    loop's transient, which the loop of eq. (11) returns to 0 (``s² + g k2 s + g k1``,
    g = Σ_j a_ij + c_i0 = 1.5-1.75: time constants 0.4-0.5 s and 1.3-1.4 s with the
    default gains), so ``v̄_k e^(-s/T)``, and the position its integral, predict it better
    than ``v̄_k`` held for seconds. The sender's guarded trigger measures its hold error
    against the same hold (docs/design.md, "The decaying hold").
    """
    xx, xy, vx, vy = held_floats(x, v, u, tau, horizon, decay_s, fresh_s)
    return np.array([xx, xy]), np.array([vx, vy])


def held_floats(
    x: Vector,
    v: Vector,
    u: Vector | None,
    tau: float,
    horizon: float,
    decay_s: float = 0.0,
    fresh_s: float = 0.0,
) -> tuple[float, float, float, float]:
    """:func:`hold` as the floats ``(x̄_x, x̄_y, v̄_x, v̄_y)``: the per-neighbour path.

    The held broadcast of eq. (15) between trigger instants (eq. (14)), as :func:`hold`.

    Written out in floats, in the order numpy evaluates :func:`hold`'s array expressions
    elementwise, so the same bits: it runs for every held neighbour every frame, where
    numpy's call overhead would cost more than the arithmetic.
    """
    xx, xy = _pair(x)
    vx, vy = _pair(v)
    if u is None:
        age = float(tau) - fresh_s
        if decay_s <= 0.0 or age <= TIME_EPS_S:
            return xx, xy, vx, vy
        e = math.exp(-age / decay_s)
        c = decay_s * (1.0 - e)
        return xx + vx * c, xy + vy * c, vx * e, vy * e
    tau = min(max(float(tau), 0.0), horizon)
    ux, uy = _pair(u)
    return (
        xx + vx * tau + 0.5 * ux * tau * tau,
        xy + vy * tau + 0.5 * uy * tau * tau,
        vx + ux * tau,
        vy + uy * tau,
    )


def _pair(a: Vector) -> tuple[float, float]:
    """A (2,) vector (array, tuple or list) as two Python floats."""
    if isinstance(a, tuple) and len(a) == 2:  # a message's Vec2: indexed, compiled, not iterated
        return float(a[0]), float(a[1])
    ax, ay = a.tolist() if isinstance(a, np.ndarray) else a
    return float(ax), float(ay)


class _Guarded(_Base):
    """Shared by GuardedTrigger and DynamicTrigger: parameters, thresholds, hold errors."""

    def __init__(self, spec: TriggerSpec, period_s: float, decay_s: float) -> None:
        super().__init__()
        self.alpha = spec.alpha
        self.beta = spec.beta
        self.deadband_sigmas = spec.deadband_sigmas
        self.deadband_sigma = spec.deadband_sigma
        self.heartbeat_s = spec.heartbeat_s
        self.min_interval_s = spec.min_interval_s
        self.hold_horizon_s = spec.hold_horizon_s
        self.hold_decay_s = _nonneg(decay_s, "decay_s", "s")
        self.period_s = _nonneg(period_s, "period_s", "s")

    def _deadbands(self, inp: TriggerInput, last: TriggerInput) -> tuple[float, float]:
        """The dead-bands ``(d σ_x, d σ_v)`` [m, m/s] of this frame, ``t_k`` = ``last``.

        Notes
        -----
        ``deadband_sigma = "hold"`` (and an unresolved ``"auto"``, :func:`resolve_deadband`):
        σ is that of the hold error ``x̄_i(t) - x̄_i(t_k)``, the difference of two
        estimates, ``√(σ(t)² + σ(t_k)²)`` if their errors are independent (a labelled
        addition; docs/design.md, "What to broadcast").
        ``"estimate"``: σ(t) alone; a still robot's noise then crosses the dead-band on
        ``exp(-d²/4)`` of its frames, not ``exp(-d²/2)`` (:class:`GuardedTrigger`).
        """
        d = self.deadband_sigmas
        if self.deadband_sigma == "estimate":
            return d * inp.sigma_x, d * inp.sigma_v
        return d * math.hypot(inp.sigma_x, last.sigma_x), d * math.hypot(inp.sigma_v, last.sigma_v)

    def _limits(self, inp: TriggerInput, last: TriggerInput) -> tuple[float, float]:
        """``(α‖δ_ix(t_k)‖ + d σ_x, β‖δ_iv(t_k)‖ + d σ_v)`` with ``t_k`` = ``last``.

        ``d σ`` is :meth:`_deadbands`. While the last broadcast announced a manoeuvre
        (``state_u``), the dead-band alone: the robot's δ is then the deviation it makes
        on purpose (the leader swerving round an obstacle), and the followers that take
        its state as their reference need that state to the dead-band, not to a fraction
        of the swerve.
        """
        band_x, band_v = self._deadbands(inp, last)
        if last.state_u is not None:
            return band_x, band_v
        return self.alpha * _norm(last.delta_x) + band_x, self.beta * _norm(last.delta_v) + band_v

    def _hold_errors(self, inp: TriggerInput, last: TriggerInput) -> tuple[float, float]:
        """``(‖x̄_i(t) - x̂_i(t)‖, ‖v̄_i(t) - v̂_i(t)‖)``, (x̂, v̂) what the neighbours hold.

        The held state is :func:`hold` of the last broadcast: ``x̄_i(t_k)``, ``v̄_i(t_k)``
        (zero-order), their decaying hold (``trigger.hold = "decay"``), or their
        second-order hold when ``ū`` was announced with them.
        """
        x, v = hold(
            last.state_x,
            last.state_v,
            last.state_u,
            inp.t - last.t,
            self.hold_horizon_s,
            self.hold_decay_s,
            self.period_s,
        )
        return _norm(inp.state_x - x), _norm(inp.state_v - v)


class PaperTrigger(_Base):
    """The paper's trigger, eqs. (12)-(14), exactly as written.

    Parameters
    ----------
    spec : TriggerSpec
        ``alpha``, ``beta``: the relative thresholds ``α, β > 0`` on the position and
        velocity channels (the spec refuses 0 for rule ``"paper"``); nothing else is used.

    Notes
    -----
    Implements eqs. (12)-(14) of the paper. With ``t_k`` the last broadcast,
    ``e_ix(t) = δ_ix(t) - δ_ix(t_k)``, ``f_ix(t) = ‖e_ix(t)‖ - α‖δ_ix(t_k)‖`` (12),
    ``f_iv(t) = ‖e_iv(t)‖ - β‖δ_iv(t_k)‖`` (13), and the robot broadcasts at the first
    frame where ``f_ix > 0`` or ``f_iv > 0`` (14; the infimum over continuous time
    becomes the first sampled frame). No dead-band and no heartbeat: once ``δ(t_k) ≈ 0``
    the threshold is ≈ 0 and any estimation noise fires it, frame after frame (Zeno
    behaviour, only bounded below by the frame period ``h``). Kept for comparison; use
    :class:`GuardedTrigger` on real, noisy estimates. A robot whose ``δ`` never changes
    never broadcasts again.
    """

    _reasons: tuple[FiringReason, ...] = ("first", "threshold")

    def __init__(self, spec: TriggerSpec) -> None:
        super().__init__()
        self.alpha = spec.alpha
        self.beta = spec.beta

    def margins(self, inp: TriggerInput) -> tuple[float, float] | None:
        """The trigger functions against the last broadcast, without recording anything.

        Parameters
        ----------
        inp : TriggerInput
            This frame's signals.

        Returns
        -------
        (f_ix [m], f_iv [m/s]) or None
            None before the first broadcast.

        Notes
        -----
        Implements eqs. (12)-(13) of the paper: ``f_ix = ‖δ_ix(t) - δ_ix(t_k)‖ -
        α‖δ_ix(t_k)‖``, ``f_iv`` likewise with β.
        """
        last = self.last
        if last is None:
            return None
        f_x = _norm(inp.delta_x - last.delta_x) - self.alpha * _norm(last.delta_x)
        f_v = _norm(inp.delta_v - last.delta_v) - self.beta * _norm(last.delta_v)
        return f_x, f_v

    def decide(self, inp: TriggerInput) -> Firing | None:
        """Fire ``"first"`` on the first call, then ``"threshold"`` when f_ix or f_iv > 0.

        Notes
        -----
        Implements eq. (14) of the paper, sampled at this frame; see :meth:`Trigger.decide`.
        """
        self._step_time(inp)
        m = self.margins(inp)
        if m is None:
            return self._fire(inp, "first")
        if m[0] > 0.0 or m[1] > 0.0:
            return self._fire(inp, "threshold")
        return None


def delta_sigma(
    own_sigma: float,
    weights: ArrayLike = (),
    neighbour_sigmas: ArrayLike = (),
    pinning: float = 0.0,
    pin_sigma: float = 0.0,
) -> float:
    """1-σ (per axis) of the consensus error δ_i of eq. (11) due to the estimates' noise.

    Parameters
    ----------
    own_sigma : float [m] or [m/s]
        σ_i, robot i's own estimate (per axis).
    weights : (K,)
        a_ij(t) of the neighbours in N_i(t), ``>= 0``.
    neighbour_sigmas : (K,) [m] or [m/s]
        σ_j of the neighbours' held (broadcast) estimates, same order as ``weights``.
    pinning : float
        c_i0(t), ``>= 0``.
    pin_sigma : float [m] or [m/s]
        σ_0 of the pinning node's held estimate (0 when pinned to the reference path).

    Returns
    -------
    float
        ``sqrt((Σ_j a_ij + c_i0)² σ_i² + Σ_j a_ij² σ_j² + c_i0² σ_0²)``.

    Raises
    ------
    ValueError
        Negative or non-finite values, or ``weights`` and ``neighbour_sigmas`` of
        different lengths.

    Notes
    -----
    Eq. (11) of the paper, ``δ_ix = Σ_j a_ij (x̄_i - x̄_j) + c_i0 (x̄_i - x̄_0)``, is linear
    in the estimates: ``∂δ/∂x̄_i = (Σ_j a_ij + c_i0) I``, ``∂δ/∂x̄_j = -a_ij I``,
    ``∂δ/∂x̄_0 = -c_i0 I``. With independent, zero-mean errors of σ per axis, the
    variance of each axis of δ is the sum of the squared gains times the variances. The
    same holds for ``δ_iv`` with the velocity σ's. Estimates that share ranges are in
    fact positively correlated, which makes this an upper bound of the δ noise for the
    own/neighbour terms of opposite sign.
    """
    w = np.asarray(weights, dtype=np.float64).reshape(-1)
    s = np.asarray(neighbour_sigmas, dtype=np.float64).reshape(-1)
    if w.shape != s.shape:
        raise ValueError(f"{w.size} weights but {s.size} neighbour sigmas")
    if not (
        np.all(np.isfinite(w)) and np.all(w >= 0) and np.all(np.isfinite(s)) and np.all(s >= 0)
    ):
        raise ValueError("weights and neighbour sigmas must be finite and >= 0")
    own = _nonneg(own_sigma, "own_sigma", "σ")
    c = _nonneg(pinning, "pinning", "1")
    s0 = _nonneg(pin_sigma, "pin_sigma", "σ")
    gain = float(w.sum()) + c
    var = (gain * own) ** 2 + float(np.sum((w * s) ** 2)) + (c * s0) ** 2
    return math.sqrt(var)


class Eq14Trigger(_Base):
    """Eqs. (12)-(14) as written, plus one labelled noise term ε and a heartbeat.

    At each frame ``t`` with last broadcast ``t_k`` and silence ``s = t - t_k``, with the
    paper's ``e_ix(t) = δ_ix(t) - δ_ix(t_k)`` and ``e_iv(t) = δ_iv(t) - δ_iv(t_k)``:

    ``f_ix(t) = ‖e_ix(t)‖ - α‖δ_ix(t_k)‖ - ε_x``,  ``ε_x = d·σ_δx(t)``  [m],
    ``f_iv(t) = ‖e_iv(t)‖ - β‖δ_iv(t_k)‖ - ε_v``,  ``ε_v = d·σ_δv(t)``  [m/s],

    (``d = noise_sigmas``, ``σ_δ`` = ``TriggerInput.sigma_delta_x``/``_v`` of this
    frame, :func:`delta_sigma`) and

    * nothing if ``s < min_interval_s`` (heartbeat included);
    * ``"threshold"`` if ``f_ix > 0`` or ``f_iv > 0`` (eq. (14), sampled at the frame);
    * otherwise ``"heartbeat"`` if ``s >= heartbeat_s``.

    Parameters
    ----------
    spec : TriggerSpec
        ``alpha``, ``beta``: the paper's relative thresholds α, β of eqs. (12)-(13);
        ``noise_sigmas``: the stated factor d of the noise term (0: the paper's rule plus
        the heartbeat); ``heartbeat_s``: maximum silence, so that a quiet robot is not
        taken for a dead one and what its neighbours hold has a bounded age;
        ``min_interval_s``: minimum time between two broadcasts.

    Notes
    -----
    Implements eqs. (12)-(14) of the paper; the one addition is ε. Where ε comes from:
    ``δ_i`` is linear in the own estimate and the held neighbour (and pinning)
    estimates, so its noise has per-axis σ ``σ_δ`` given the weights and those
    estimates' σ (:func:`delta_sigma`). ``e_i`` is the difference of two samples of δ;
    if their errors were independent, each axis of ``e_i`` would have σ ``√2 σ_δ`` and
    the 2-D norm ``‖e_i‖`` of pure noise would exceed ``d σ_δ`` on a fraction
    ``exp(-d²/4)`` of the frames: 10.5 % at d = 3 (the default), 1.8 % at d = 4. The
    filtered estimates are correlated from frame to frame, and held neighbour states do
    not change between their broadcasts, so fewer frames fire in practice. Without ε the
    threshold ``α‖δ_ix(t_k)‖`` goes to 0 with δ and noise fires it every frame
    (:class:`PaperTrigger`). Unlike :class:`GuardedTrigger`, ``e_i`` also moves when a
    neighbour broadcasts (by ``a_ij Δx̄_j``): as in the paper, robot i then re-broadcasts
    if that change exceeds its threshold.

    In the runtime (``Brain.step``) σ_i is the own filter's largest per-axis σ, σ_j and
    σ_0 the σ the neighbours and the leader broadcast (their velocity σ is not broadcast
    and is taken as the own), and the weights are those of the consensus law of eq. (11)
    whatever the follower law; for l-φ, which ignores the neighbours, that overstates σ_δ.
    """

    _reasons: tuple[FiringReason, ...] = ("first", "threshold", "heartbeat")

    reads_delta_sigma = True

    def __init__(self, spec: TriggerSpec) -> None:
        super().__init__()
        self.alpha = spec.alpha
        self.beta = spec.beta
        self.noise_sigmas = spec.noise_sigmas
        self.heartbeat_s = spec.heartbeat_s
        self.min_interval_s = spec.min_interval_s

    def noise(self, inp: TriggerInput) -> tuple[float, float]:
        """The noise terms ``(ε_x [m], ε_v [m/s]) = (d σ_δx, d σ_δv)`` of this frame.

        Notes
        -----
        The labelled addition to eqs. (12)-(13) of the paper (see the class docstring).
        """
        d = self.noise_sigmas
        return d * inp.sigma_delta_x, d * inp.sigma_delta_v

    def margins(self, inp: TriggerInput) -> tuple[float, float] | None:
        """``(f_ix [m], f_iv [m/s])`` against the last broadcast, recording nothing.

        Parameters
        ----------
        inp : TriggerInput
            This frame's signals.

        Returns
        -------
        (f_ix, f_iv) or None
            ``‖δ_ix(t) - δ_ix(t_k)‖ - α‖δ_ix(t_k)‖ - ε_x`` and the same for v; a
            positive value fires (heartbeat and minimum interval aside). None before the
            first broadcast.

        Notes
        -----
        Implements eqs. (12)-(13) of the paper minus the noise term ε.
        """
        last = self.last
        if last is None:
            return None
        eps_x, eps_v = self.noise(inp)
        f_x = _norm(inp.delta_x - last.delta_x) - self.alpha * _norm(last.delta_x) - eps_x
        f_v = _norm(inp.delta_v - last.delta_v) - self.beta * _norm(last.delta_v) - eps_v
        return f_x, f_v

    def decide(self, inp: TriggerInput) -> Firing | None:
        """Apply the rule at this frame (see the class docstring).

        Notes
        -----
        Eq. (14) of the paper sampled at this frame, with ε and the heartbeat; see
        :meth:`Trigger.decide`.
        """
        self._step_time(inp)
        return self._on_margins(inp, self.margins(inp), self.min_interval_s, self.heartbeat_s)


class GuardedTrigger(_Guarded):
    """The paper's relative threshold on the broadcast state, with dead-band and heartbeat.

    At each frame ``t`` with last broadcast ``t_k`` and silence ``s = t - t_k``:

    * nothing if ``s < min_interval_s`` (heartbeat included);
    * ``"threshold"`` if ``‖x̄_i(t) - x̄_i(t_k)‖ > α‖δ_ix(t_k)‖ + d·σ_x`` or
      ``‖v̄_i(t) - v̄_i(t_k)‖ > β‖δ_iv(t_k)‖ + d·σ_v`` (``d = deadband_sigmas``; σ that of
      the hold error, ``√(σ(t)² + σ(t_k)²)``, or with ``deadband_sigma = "estimate"`` σ(t)
      of the current frame);
    * otherwise ``"heartbeat"`` if ``s >= heartbeat_s``.

    A broadcast that announced a manoeuvre acceleration (``TriggerInput.state_u``) is
    held to second order, and with ``trigger.hold = "decay"`` any other one decays
    towards the reference (:func:`hold`): ``x̄_i(t_k)``, ``v̄_i(t_k)`` above then stand
    for what the neighbours hold at t, not for the values sent.

    Time comparisons allow :data:`TIME_EPS_S` of slack. Called once per frame, so two
    firings are always at least one frame apart, and the longest silence is
    ``heartbeat_s`` rounded up to a whole frame.

    Parameters
    ----------
    spec : TriggerSpec
        ``alpha``, ``beta``: the relative thresholds α, β on the position and velocity
        channels (the paper's); ``deadband_sigmas``: the absolute dead-band d in units of
        ``deadband_sigma``'s 1-σ. If successive estimates had independent Gaussian errors
        of σ per axis (2-D), the hold error of a still robot would have σ√2 per axis and
        exceed ``d·σ√2`` (``"hold"``) on a fraction ``exp(-d²/2)`` of the frames: 13.5 %
        for d = 2, 1.1 % for d = 3; ``d·σ`` (``"estimate"``) on ``exp(-d²/4)``: 37 % for
        d = 2, 10.5 % for d = 3. Filtered estimates are correlated from frame to frame
        and fire less.
        ``heartbeat_s``: maximum silence, which lets neighbours tell a quiet robot from a
        dead one and bounds the age of what they hold; ``min_interval_s``: minimum time
        between two broadcasts.
    period_s : float [s]
        The frame period h, after which the decaying hold starts (:func:`hold`).
    decay_s : float [s]
        T of the decaying hold this robot's broadcasts are held with (:func:`hold_decay`;
        0: zero-order).

    Notes
    -----
    Implements eqs. (12)-(14) of the paper, adapted to noisy estimates. Why the hold
    error of ``x̄`` and not the paper's ``e_ix``: what the neighbours hold is
    ``x̄_i(t_k)`` (and ``v̄_i(t_k)``), and the error robot i's silence causes in a
    neighbour j's ``δ_jx`` is exactly ``a_ji (x̄_i(t) - x̄_i(t_k))``. In error
    coordinates (eq. (15)) a held ``x̄_i`` stays accurate while robot i tracks, so the
    hold error stays small and broadcasts are needed only when something actually
    changes (docs/design.md, "What to broadcast"). The paper's ``e_ix`` also moves when a
    *neighbour* broadcasts, which tells the others nothing new about robot i. With the
    neighbours' held states fixed, ``δ_ix`` changes by ``(deg_i + c_i0) Δx̄_i``
    (``deg_i = Σ_j a_ij``), so the paper's condition ``‖e_ix‖ > α‖δ_ix(t_k)‖`` is this
    rule's ``‖Δx̄_i‖ > α'‖δ_ix(t_k)‖`` with ``α' = α / (deg_i + c_i0)``: the same α is
    a looser threshold here by the factor ``deg_i + c_i0``. The dead-band keeps the
    threshold away from zero as ``δ(t_k) → 0`` (no Zeno chatter on noise), the heartbeat
    bounds the silence, and frame sampling bounds the inter-event time below by ``h``.
    """

    _reasons: tuple[FiringReason, ...] = ("first", "threshold", "heartbeat")

    def margins(self, inp: TriggerInput) -> tuple[float, float] | None:
        """Hold errors minus their thresholds, without recording anything.

        Parameters
        ----------
        inp : TriggerInput
            This frame's signals.

        Returns
        -------
        (m_x [m], m_v [m/s]) or None
            ``‖x̄_i(t) - x̄_i(t_k)‖ - thr_x`` and ``‖v̄_i(t) - v̄_i(t_k)‖ - thr_v`` with
            ``(thr_x, thr_v) = (α‖δ_ix(t_k)‖ + d σ_x, β‖δ_iv(t_k)‖ + d σ_v)``; a
            positive value fires (heartbeat and minimum interval aside). None before the
            first broadcast.

        Notes
        -----
        The guarded counterpart of ``f_ix``, ``f_iv`` of eqs. (12)-(13) of the paper.
        """
        last = self.last
        if last is None:
            return None
        thr = self._limits(inp, last)
        err = self._hold_errors(inp, last)
        return err[0] - thr[0], err[1] - thr[1]

    def decide(self, inp: TriggerInput) -> Firing | None:
        """Apply the rule at this frame (see the class docstring).

        Notes
        -----
        Eq. (14) of the paper, guarded; see :meth:`Trigger.decide`.
        """
        self._step_time(inp)
        return self._on_margins(inp, self.margins(inp), self.min_interval_s, self.heartbeat_s)


class DynamicTrigger(_Guarded):
    """Girard's dynamic event trigger on the guarded rule's quantities.

    Per channel, with the hold error of the broadcast state and the guarded rule's
    threshold (:meth:`GuardedTrigger.margins`),

    ``W_x = (α‖δ_ix(t_k)‖ + d σ_x)² - ‖x̄_i(t) - x̄_i(t_k)‖²``  [m²],
    ``W_v = (β‖δ_iv(t_k)‖ + d σ_v)² - ‖v̄_i(t) - v̄_i(t_k)‖²``  [m²/s²],

    an internal variable ``η_c >= 0`` integrates ``dη_c/dt = -λ η_c + W_c`` (forward Euler
    over the frame step ``h = t - t_prev``, with ``W_c`` of the previous frame, after its
    reset if it fired) and the rule fires ``"threshold"`` when
    ``η_c + θ W_c < 0`` for either channel. The dead-band, heartbeat and minimum interval
    act exactly as in :class:`GuardedTrigger`.

    Parameters
    ----------
    spec : TriggerSpec
        As for :class:`GuardedTrigger` (``α²`` and ``β²`` play the role of Girard's σ in
        ``σ‖δ‖² - ‖e‖²``), and ``dynamic_lambda``: the decay rate ``λ`` of η [1/s], how
        fast the budget saved during quiet periods is forgotten (its memory is about
        ``1/λ`` seconds); ``dynamic_theta``: the weight ``θ`` of the instantaneous
        condition [s]. ``θ → ∞`` gives back the static (guarded) rule; small θ lets η
        absorb longer or larger threshold violations.
    period_s, decay_s : float [s]
        As for :class:`GuardedTrigger`: the frame period and the decaying hold's T.
    eta0 : float
        Initial ``η_x = η_v >= 0`` [m², m²/s²] (a state, not a setting: 0 at the start).

    Notes
    -----
    Implements eqs. (12)-(14) of the paper with the dynamic triggering mechanism of
    A. Girard, "Dynamic triggering mechanisms for event-triggered control", IEEE TAC
    60(7):1992-1997, 2015: ``dη/dt = -β(η) + σα(|x|) - γ(|e|)``, fire when
    ``η + θ(σα(|x|) - γ(|e|)) < 0``, here with ``β(η) = λη``, quadratic α and γ, and
    the paper's ``δ(t_k)`` in place of the state. Since ``η >= 0``, the rule can only
    fire ``"threshold"`` where the static condition ``W_c < 0`` holds, i.e. where the
    guarded rule would; it lets through crossings the budget η can pay for. One η per
    channel because ``W_x`` and ``W_v`` have different units. In continuous time
    ``η`` stays >= 0 by construction; the Euler step could overshoot below zero when
    ``h(λ + 1/θ) > 1``, so η is projected back onto ``η >= 0`` after each step.
    """

    _reasons: tuple[FiringReason, ...] = ("first", "threshold", "heartbeat")

    def __init__(
        self, spec: TriggerSpec, period_s: float, decay_s: float, eta0: float = 0.0
    ) -> None:
        super().__init__(spec, period_s, decay_s)
        self.dynamic_lambda = spec.dynamic_lambda
        self.dynamic_theta = spec.dynamic_theta
        e0 = _nonneg(eta0, "eta0", "m²")
        self._eta = np.array([e0, e0], dtype=np.float64)
        self._w_prev = np.zeros(2, dtype=np.float64)

    @property
    def eta(self) -> tuple[float, float]:
        """Current ``(η_x [m²], η_v [m²/s²])``, both >= 0.

        Notes
        -----
        Girard's internal variable, one per channel of eqs. (12)-(13) of the paper.
        """
        return float(self._eta[0]), float(self._eta[1])

    def _w(self, inp: TriggerInput, last: TriggerInput) -> NDArray[np.float64]:
        thr_x, thr_v = self._limits(inp, last)
        ex, ev = self._hold_errors(inp, last)
        return np.array([thr_x * thr_x - ex * ex, thr_v * thr_v - ev * ev], dtype=np.float64)

    def force(self, inp: TriggerInput, reason: FiringReason = "mode") -> Firing:
        """Record a forced broadcast (see :meth:`Trigger.force`); η's input restarts too.

        Notes
        -----
        A trigger instant of eq. (14) of the paper added by the supervisor (§3).
        """
        fired = self._fire(inp, reason)
        self._w_prev = self._w(inp, inp)
        return fired

    def decide(self, inp: TriggerInput) -> Firing | None:
        """Update η over the frame step and apply the rule (see the class docstring).

        Notes
        -----
        Eq. (14) of the paper with Girard's dynamic condition; see :meth:`Trigger.decide`.
        """
        t_prev = self._step_time(inp)
        last = self.last
        if t_prev is None or last is None:
            first = self._fire(inp, "first")
            self._w_prev = self._w(inp, inp)
            return first
        h = inp.t - t_prev
        eta = self._eta + h * (-self.dynamic_lambda * self._eta + self._w_prev)
        self._eta = np.maximum(eta, 0.0)
        w = self._w(inp, last)
        silence = inp.t - last.t
        fired: Firing | None = None
        if silence >= self.min_interval_s - TIME_EPS_S:
            if np.any(self._eta + self.dynamic_theta * w < 0.0):
                fired = self._fire(inp, "threshold")
            elif silence >= self.heartbeat_s - TIME_EPS_S:
                fired = self._fire(inp, "heartbeat")
        self._w_prev = self._w(inp, inp) if fired is not None else w
        return fired


class PeriodicTrigger(_Base):
    """Broadcast every frame: the baseline.

    Notes
    -----
    The time-triggered counterpart of eqs. (12)-(14) of the paper: every sampling
    instant is a trigger instant. The first call fires ``"first"``, the others
    ``"periodic"``; ``sum(counts.values()) == frames``.
    """

    _reasons: tuple[FiringReason, ...] = ("first", "periodic")

    def decide(self, inp: TriggerInput) -> Firing | None:
        """Always fire.

        Notes
        -----
        Every frame is a trigger instant of eq. (14) of the paper.
        """
        self._step_time(inp)
        return self._fire(inp, "first" if self.last is None else "periodic")


#: ``deadband_sigma = "auto"``: the dead-band counts in the hold error's σ in swarms of up
#: to this many robots, in the estimate's σ in larger ones (docs/paper.md, "The dead-band":
#: with 4 robots the former halves the messages at the same formation error; with 10-20 it
#: costs 34-67 % of follower RMSE, and with 12 on the anchors it nearly doubles it)
AUTO_HOLD_MAX_ROBOTS = 4


def resolve_deadband(spec: TriggerSpec, robots: int) -> TriggerSpec:
    """``spec`` with ``deadband_sigma = "auto"`` resolved for a swarm of ``robots``.

    Parameters
    ----------
    spec : TriggerSpec
    robots : int
        The swarm's size (``Scenario.robots``).

    Returns
    -------
    TriggerSpec
        ``deadband_sigma`` is "hold" or "estimate" (:data:`AUTO_HOLD_MAX_ROBOTS`).

    Notes
    -----
    Chooses the dead-band of the guarded form of eqs. (12)-(14) of the paper
    (:class:`GuardedTrigger`), a labelled addition; the paper's rule has none.
    """
    if spec.deadband_sigma != "auto":
        return spec
    kind = "hold" if robots <= AUTO_HOLD_MAX_ROBOTS else "estimate"
    return msgspec.structs.replace(spec, deadband_sigma=kind)


def deadband_per_sigma(spec: TriggerSpec) -> float:
    """The guarded rules' dead-band per unit of a steady σ: ``d``, or ``d √2`` for "hold".

    Parameters
    ----------
    spec : TriggerSpec
        Resolved (:func:`resolve_deadband`); an unresolved "auto" counts as "hold", as in
        :meth:`_Guarded._deadbands`.

    Returns
    -------
    float
        ``b / σ`` for a robot whose σ is the same at ``t`` and ``t_k``: what its hold error
        may reach without its trigger firing, apart from the relative term.

    Notes
    -----
    The dead-band of the guarded form of eqs. (12)-(14) of the paper (a labelled
    addition), :meth:`_Guarded._deadbands` with ``σ(t) = σ(t_k)``: ``d √(σ² + σ²) = d √2 σ``.
    For a neighbour's dead-band, whose σ at its last trigger instant is the one it broadcast.
    """
    d = spec.deadband_sigmas
    return d if spec.deadband_sigma == "estimate" else d * math.sqrt(2.0)


def hold_decay(spec: TriggerSpec, robot: int) -> float:
    """The time constant T [s] robot ``robot``'s broadcasts are held with (:func:`hold`).

    Returns
    -------
    float
        ``spec.hold_decay_s`` for a follower with ``spec.hold = "decay"``; 0 (zero-order
        without ū) otherwise and for the leader, robot 0.

    Notes
    -----
    The decaying hold models a follower's velocity deviation as the formation loop of
    eq. (11) of the paper returning it to its slot. The leader is not in that loop: it
    tracks its path, and its deviation is mostly estimation noise, which the followers
    soft-threshold (``Brain._shrunk``); decaying its hold as well cost accuracy (`circle`,
    10 robots, seeds 1-8, dead-band in the estimate's σ: mean follower RMSE 0.0628 m
    against 0.0545 m).
    """
    return spec.hold_decay_s if spec.hold == "decay" and robot != 0 else 0.0


def make_trigger(spec: TriggerSpec, period_s: float, decay_s: float) -> Trigger:
    """Build the trigger of ``spec.rule``.

    Parameters
    ----------
    spec : TriggerSpec
        The rule and its parameters, validated at load (``protocol.scenario``: bounds,
        ``min_interval_s <= heartbeat_s``, α, β > 0 for "paper"); parameters the rule does
        not use are ignored, so one record can build any rule.
    period_s : float [s]
        The frame period h: the decaying hold starts one frame after a broadcast
        (:func:`hold`'s ``fresh_s``).
    decay_s : float [s]
        The decaying hold's T for this robot's broadcasts (:func:`hold_decay`; 0: none).
        The guarded and dynamic rules measure their hold errors against that hold; the
        others do not use it.

    Returns
    -------
    Trigger
        A fresh trigger (one per robot).

    Notes
    -----
    Selects among eqs. (12)-(14) of the paper as written ("paper"), with the noise term
    (:class:`Eq14Trigger`) and the variants documented in :class:`GuardedTrigger` and
    :class:`DynamicTrigger`.
    """
    rules: dict[str, Callable[[TriggerSpec], Trigger]] = {
        "paper": PaperTrigger,
        "eq14": Eq14Trigger,
        "guarded": lambda s: GuardedTrigger(s, period_s, decay_s),
        "dynamic": lambda s: DynamicTrigger(s, period_s, decay_s),
        "periodic": lambda _spec: PeriodicTrigger(),
    }
    return rules[spec.rule](spec)

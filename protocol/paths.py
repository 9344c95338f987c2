"""Reference paths x_0(t) and the formation reference of each robot.

Every process evaluates the same reference from the scenario: the leader tracks it, the
followers need it to put their state in error coordinates (eq. (15)), and the metrics
measure against it. So it is part of the wire contract and lives here.

All functions are pure and vectorised over ``t``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from protocol.scenario import PathSpec, Scenario

__all__ = [
    "PathSample",
    "Reference",
    "formation_reference",
    "formation_references",
    "offset_array",
    "path_reference",
    "sample_path",
]

FloatArray = NDArray[np.float64]

#: length of Gerono's lemniscate x = sin φ, y = sin φ cos φ over one loop (a = 1)
_GERONO_LENGTH = 6.097223470104916


class Reference(NamedTuple):
    """A reference trajectory sampled at times ``t`` (shape ``(T,)`` or scalar).

    position : (..., 2) [m, world]; velocity : (..., 2) [m/s]; acceleration : (..., 2)
    [m/s²]; heading : (...,) [rad], direction of travel.
    """

    position: FloatArray
    velocity: FloatArray
    acceleration: FloatArray
    heading: FloatArray


def _scalar(x: object) -> bool:
    """``np.ndim(x) == 0`` for a number or an array, without np.ndim's Python-level call."""
    return not isinstance(x, np.ndarray) or x.ndim == 0


def _stack(x: FloatArray, y: FloatArray) -> FloatArray:
    if _scalar(x) and _scalar(y):  # one t (every frame): np.stack costs 3x more
        return np.array([x, y], dtype=np.float64)
    return np.stack([x, y], axis=-1)


def path_reference(path: PathSpec, t: float | FloatArray) -> Reference:
    """Evaluate the leader's reference x_0(t), v_0(t), a_0(t) of the scenario's path.

    Parameters
    ----------
    path : PathSpec
        ``kind`` is one of "circle", "sine", "line", "figure8", "waypoints".
    t : float or (T,) array [s]

    Notes
    -----
    x_0(t) is the leader's trajectory of eq. (8); v_0 and a_0 are its exact derivatives
    (a feed-forward for the formation law, eq. (11), whose error dynamics eq. (16) assume
    the reference is tracked). With c = ``center``, s = ``speed``, φ = ``phase``:

    - circle: c + R (cos θ, sin θ), θ = φ ± (s/R) t (+ when ``ccw``); experiment 1 of §5.
    - sine: c + (s t, A (sin(k s t + φ) - sin φ)), k = 2π/λ: the paper's sin x
      (experiment 2), starting at c and advancing at s along x (faster on the slopes).
    - line: c + s t (cos φ, sin φ).
    - figure8: Gerono's lemniscate c + a (sin θ, sin θ cos θ), θ = φ ± ω t, with ω chosen
      so that the mean speed over a loop is s (the speed varies along the loop).
    - waypoints: straight segments at constant speed s; velocity jumps at the corners
      (acceleration 0 on the segments); without ``loop`` the robot stops at the last
      point, keeping the last segment's heading.
    """
    tt = np.asarray(t, dtype=np.float64)
    cx, cy = path.center
    if path.kind == "circle":
        r = path.radius
        w = path.speed / r * (1.0 if path.ccw else -1.0)
        ph = w * tt + path.phase
        c, s = np.cos(ph), np.sin(ph)
        pos = _stack(cx + r * c, cy + r * s)
        vel = _stack(-r * w * s, r * w * c)
        acc = _stack(-r * w * w * c, -r * w * w * s)
    elif path.kind == "sine":
        # The paper's sin(x): y = A sin(2π x / λ + φ), advancing at a constant speed along x
        # (wavelength 2π and amplitude 1 give y = sin x exactly).
        k = 2.0 * np.pi / path.wavelength
        zero = np.zeros_like(tt)
        x = path.speed * tt
        arg = k * x + path.phase
        pos = _stack(cx + x, cy + path.amplitude * (np.sin(arg) - np.sin(path.phase)))
        vel = _stack(zero + path.speed, path.amplitude * k * path.speed * np.cos(arg))
        acc = _stack(zero, -path.amplitude * (k * path.speed) ** 2 * np.sin(arg))
    elif path.kind == "line":
        d = np.array([np.cos(path.phase), np.sin(path.phase)])
        pos = np.asarray(path.center) + (path.speed * tt)[..., None] * d
        vel = np.broadcast_to(path.speed * d, pos.shape).copy()
        acc = np.zeros_like(pos)
    elif path.kind == "figure8":
        # Lemniscate of Gerono, x = a sin φ, y = a sin φ cos φ, one loop every 2π/ω. Its
        # length is a ∫₀^2π sqrt(cos²φ + cos²2φ) dφ = 6.0972 a, so the mean speed over a
        # loop is ω · 6.0972 a / 2π = 0.97040 a ω: ω follows from path.speed.
        a = path.radius
        w = path.speed / (_GERONO_LENGTH / (2.0 * np.pi) * a) * (1.0 if path.ccw else -1.0)
        ph = w * tt + path.phase
        pos = _stack(cx + a * np.sin(ph), cy + a * np.sin(ph) * np.cos(ph))
        vel = _stack(a * w * np.cos(ph), a * w * np.cos(2 * ph))
        acc = _stack(-a * w * w * np.sin(ph), -2 * a * w * w * np.sin(2 * ph))
    elif path.kind == "waypoints":
        pos, vel, heading = _waypoints(path, tt)
        return Reference(pos, vel, np.zeros_like(pos), heading)
    else:  # pragma: no cover - the scenario decoder refuses other kinds
        raise ValueError(f"unknown path kind {path.kind!r}")
    return Reference(pos, vel, acc, np.arctan2(vel[..., 1], vel[..., 0]))


def _waypoints(path: PathSpec, tt: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Position, velocity and heading on the waypoint segments at times ``tt``.

    The heading is the current segment's direction (the last one's once a path without
    loop has ended and the velocity is zero).
    """
    pts = np.asarray(path.points, dtype=np.float64)
    if path.loop:
        pts = np.vstack([pts, pts[:1]])
    seg = np.diff(pts, axis=0)
    lengths = np.linalg.norm(seg, axis=1)
    cum = np.concatenate([[0.0], np.cumsum(lengths)])
    total = cum[-1]
    s = path.speed * tt
    s = np.mod(s, total) if path.loop else np.clip(s, 0.0, total)
    idx = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1)
    frac = (s - cum[idx]) / lengths[idx]
    pos = pts[idx] + frac[..., None] * seg[idx]
    vel = seg[idx] / lengths[idx][..., None] * path.speed
    if not path.loop:
        vel = np.where((path.speed * tt >= total)[..., None], 0.0, vel)
    heading = np.asarray(np.arctan2(seg[idx, 1], seg[idx, 0]), dtype=np.float64)
    return pos, vel, heading


def _turn_rate(v: FloatArray, a: FloatArray) -> FloatArray:
    """ψ' of the direction of travel: (v × a) / |v|² (0 where the reference stands still)."""
    speed2 = np.maximum(np.sum(v * v, axis=-1), 1e-12)
    return np.asarray((v[..., 0] * a[..., 1] - v[..., 1] * a[..., 0]) / speed2)


class PathSample(NamedTuple):
    """The leader's reference at ``t`` and what every robot's offset needs of it.

    ref : the path's :class:`Reference` at ``t``; turn : ``(ψ', ψ'')`` of its heading, or
    None when the formation does not rotate with the path.
    """

    ref: Reference
    turn: tuple[FloatArray, FloatArray] | None


def sample_path(scenario: Scenario, t: float | FloatArray) -> PathSample:
    """The path at ``t`` once, for :func:`formation_reference` of every robot at ``t``."""
    ref = path_reference(scenario.path, t)
    if not scenario.formation.rotate_with_path:
        return PathSample(ref, None)
    dpsi = _turn_rate(ref.velocity, ref.acceleration)
    # ψ'' by a central difference of ψ': exact enough for the smooth built-in paths.
    eps = 1e-3
    plus = path_reference(scenario.path, np.asarray(t) + eps)
    minus = path_reference(scenario.path, np.asarray(t) - eps)
    dpsi_p = _turn_rate(plus.velocity, plus.acceleration)
    dpsi_m = _turn_rate(minus.velocity, minus.acceleration)
    return PathSample(ref, (dpsi, (dpsi_p - dpsi_m) / (2 * eps)))


def formation_reference(
    scenario: Scenario, robot: int, t: float | FloatArray, sample: PathSample | None = None
) -> Reference:
    """Robot ``robot``'s reference: the leader's x_0(t) plus its formation offset x_di.

    Parameters
    ----------
    scenario : Scenario
    robot : int
        0 is the leader (offset zero).
    t : float or (T,) array [s]
    sample : PathSample, optional
        :func:`sample_path` at ``t``, when several robots' references are needed at the
        same ``t`` (the path is then evaluated once); the result is the same.

    Notes
    -----
    The expected position of docs/design.md "Metrics" and the origin of the error coordinates
    of eq. (15): x̄_i = x_i - x_0(t) - x_di. With ``formation.rotate_with_path`` the offset
    turns with the reference heading ψ(t): x_di(t) = R(ψ) d_i, whose derivatives
    ψ' J R d_i and (ψ'' J - ψ'²) R d_i are added to v and a.
    """
    d = np.asarray(scenario.formation.offsets[robot], dtype=np.float64)
    return _offset(sample_path(scenario, t) if sample is None else sample, d)


def formation_references(
    scenario: Scenario,
    t: float,
    sample: PathSample | None = None,
    offsets: FloatArray | None = None,
) -> Reference:
    """Every robot's :func:`formation_reference` at one ``t``, in one pass.

    Parameters
    ----------
    scenario : Scenario
    t : float [s]
    sample : PathSample, optional
        :func:`sample_path` at ``t``.
    offsets : (N, 2) [m], optional
        ``scenario.formation.offsets`` as an array, where the caller keeps one (at 1,000
        robots converting them costs more than the rest).

    Returns
    -------
    Reference
        ``position``, ``velocity``, ``acceleration`` (N, 2) [m, m/s, m/s², world], row i
        robot i's; ``heading`` the path's, scalar [rad].

    Notes
    -----
    Row i is :func:`formation_reference` of robot i to the bit: the same elementwise
    operations, on an (N, 2) array of offsets. An agent needs every neighbour's reference
    every frame.
    """
    d = offset_array(scenario) if offsets is None else offsets
    pos, vel, acc, psi = _offset(sample_path(scenario, t) if sample is None else sample, d)
    if vel.ndim == 1:  # a formation that does not turn: every robot has the path's v and a
        n = len(d)
        vel, acc = vel[None, :].repeat(n, axis=0), acc[None, :].repeat(n, axis=0)
    return Reference(pos, vel, acc, psi)


def offset_array(scenario: Scenario) -> FloatArray:
    """The formation offsets x_di of eq. (11), (N, 2) [m], row i robot i's."""
    return np.asarray(scenario.formation.offsets, dtype=np.float64).reshape(-1, 2)


def _offset(sample: PathSample, d: FloatArray) -> Reference:
    """The path ``sample`` plus the formation offset(s) ``d`` [m], (2,) or (N, 2)."""
    ref, turn = sample
    if turn is None:
        return Reference(ref.position + d, ref.velocity, ref.acceleration, ref.heading)
    psi = ref.heading
    c, s = np.cos(psi), np.sin(psi)
    rd = _stack(c * d[..., 0] - s * d[..., 1], s * d[..., 0] + c * d[..., 1])
    jrd = _stack(-rd[..., 1], rd[..., 0])
    v, a = ref.velocity, ref.acceleration
    dpsi, ddpsi = turn
    pos = ref.position + rd
    vel = v + dpsi[..., None] * jrd
    acc = a + ddpsi[..., None] * jrd - (dpsi**2)[..., None] * rd
    return Reference(pos, vel, acc, psi)

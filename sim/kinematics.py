"""Robot motion models, vectorised over all robots.

Two models, chosen by ``dynamics.model``:

* ``double_integrator``: eq. (8) of the paper, ẋ = v, v̇ = u, integrated exactly with a
  zero-order-held input; the heading stays at ``dynamics.initial_heading_rad``.
* ``omni``: the paper's 3-wheel omnidirectional robot (§5). The agent still commands an
  acceleration u [m/s², world]; the robot's low-level controller integrates it into a
  velocity set-point (the "inner loop" of §3), converts that into wheel-speed targets by
  the inverse kinematics below, and its motors follow those targets with a first-order
  lag, limited in wheel speed and wheel acceleration.

Wheel kinematics. Wheel k (k = 0, 1, 2) sits at body angle θ_k = θ_0 + 2πk/3, at distance
L (``wheel_base_m``) from the centre, and rolls along the tangent (-sin θ_k, cos θ_k); its
rim speed is r φ̇_k (``wheel_radius_m``)::

    r φ̇_k = -sin θ_k v_bx + cos θ_k v_by + L ω        i.e.  φ̇ = J [v_bx, v_by, ω]

with ``J = (1/r) [[-sin θ_k, cos θ_k, L]]_k``. J is invertible for three wheels 120° apart
(det J = 3√3 L / (2 r³)), so the forward kinematics is ``[v_b, ω] = J⁻¹ φ̇``.

Pure: no clocks, no global state; every function takes and returns arrays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from protocol.scenario import DynamicsSpec

__all__ = [
    "OmniState",
    "body_to_wheels",
    "clip_norm",
    "double_integrator_step",
    "omni_step",
    "wheel_matrix",
    "wheels_to_body",
]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

#: below this set-point speed [m/s] the "travel" heading mode keeps the current heading
_TRAVEL_MIN_SPEED = 0.02


def wheel_matrix(wheel_radius: float, wheel_base: float, wheel_angle: float) -> FloatArray:
    """The inverse-kinematics matrix J of a 3-wheel omni robot.

    Parameters
    ----------
    wheel_radius : float [m]
        r.
    wheel_base : float [m]
        L, centre-to-wheel distance.
    wheel_angle : float [rad, body]
        θ_0, angle of wheel 0; wheels 1 and 2 at θ_0 + 120°, θ_0 + 240°.

    Returns
    -------
    (3, 3) [rad/m, rad/m, rad]
        ``φ̇ = J @ [v_bx, v_by, ω]``: wheel speeds [rad/s] from body velocity [m/s, body]
        and yaw rate [rad/s].
    """
    th = wheel_angle + 2.0 * np.pi * np.arange(3) / 3.0
    jac = np.stack([-np.sin(th), np.cos(th), np.full(3, wheel_base)], axis=1) / wheel_radius
    return np.asarray(jac, dtype=np.float64)


def body_to_wheels(twist: FloatArray, jac: FloatArray) -> FloatArray:
    """Wheel speeds from body twists.

    Parameters
    ----------
    twist : (N, 3) [m/s, m/s, rad/s]
        Body velocity (v_bx, v_by) [body frame] and yaw rate ω.
    jac : (3, 3)
        :func:`wheel_matrix`.

    Returns
    -------
    (N, 3) [rad/s]
    """
    return np.asarray(twist @ jac.T, dtype=np.float64)


def wheels_to_body(wheels: FloatArray, jac_inv: FloatArray) -> FloatArray:
    """Body twists from wheel speeds (forward kinematics, ``J⁻¹``).

    Parameters
    ----------
    wheels : (N, 3) [rad/s]
    jac_inv : (3, 3)
        ``np.linalg.inv(wheel_matrix(...))``.

    Returns
    -------
    (N, 3) [m/s, m/s, rad/s], body frame.
    """
    return np.asarray(wheels @ jac_inv.T, dtype=np.float64)


def clip_norm(x: FloatArray, limit: float) -> FloatArray:
    """Scale each row of ``x`` (…, 2) down so that its Euclidean norm is at most ``limit``."""
    n2 = x[..., 0] * x[..., 0] + x[..., 1] * x[..., 1]
    scale = np.minimum(1.0, limit / np.sqrt(np.maximum(n2, 1e-24)))
    return np.asarray(x * scale[..., None], dtype=np.float64)


def double_integrator_step(
    p: FloatArray, v: FloatArray, u: FloatArray, h: float, dyn: DynamicsSpec
) -> None:
    """Integrate eq. (8) over one period, in place.

    Parameters
    ----------
    p : (N, 2) [m, world]
    v : (N, 2) [m/s, world]
    u : (N, 2) [m/s², world]
        Already clipped and zeroed for inactive robots.
    h : float [s]
    dyn : DynamicsSpec
        ``max_speed`` limits |v| after the step.

    Notes
    -----
    Exact zero-order-hold discretisation: p += v h + u h²/2, v += u h.
    """
    p += v * h + (0.5 * h * h) * u
    v[:] = clip_norm(v + u * h, dyn.max_speed)


@dataclass
class OmniState:
    """The internal state of the omni robots beyond p, v, heading.

    wheels : (N, 3) [rad/s]
        Wheel speeds φ̇.
    setpoint : (N, 2) [m/s, world]
        Velocity set-point the inner loop tracks (the integral of the commanded u).
    """

    wheels: FloatArray
    setpoint: FloatArray
    target_heading: FloatArray  #: (N,) [rad, world], what the "hold" mode keeps

    @classmethod
    def zeros(cls, n: int, heading: FloatArray) -> OmniState:
        return cls(np.zeros((n, 3)), np.zeros((n, 2)), heading.copy())


def _wrap(a: FloatArray) -> FloatArray:
    return np.asarray((a + np.pi) % (2.0 * np.pi) - np.pi, dtype=np.float64)


def omni_step(
    p: FloatArray,
    v: FloatArray,
    heading: FloatArray,
    state: OmniState,
    u: FloatArray,
    h: float,
    dyn: DynamicsSpec,
    jac: FloatArray,
    jac_inv: FloatArray,
) -> None:
    """Advance the omni robots over ``h`` with commanded acceleration ``u``, in place.

    Parameters
    ----------
    p : (N, 2) [m, world]
    v : (N, 2) [m/s, world]
        Overwritten with the velocity the wheels give at the end of the step.
    heading : (N,) [rad, world]
    state : OmniState
    u : (N, 2) [m/s², world]
        Commanded accelerations, already clipped to ``max_accel``.
    h : float [s]
    dyn : DynamicsSpec
    jac, jac_inv : (3, 3)
        :func:`wheel_matrix` and its inverse.

    Notes
    -----
    1. Set-point: ``s ← clip(s + u h, max_speed)``, kept within ``max_accel (h + τ)`` of the
       actual velocity (anti-windup while the wheels saturate).
    2. Yaw set-point: ``ω* = yaw_gain · wrap(ψ* − ψ)``, limited to ``max_yaw_rate_rad_s``;
       ψ* is the initial heading ("hold", "face_leader") or the set-point direction ("travel").
    3. Wheel targets ``φ̇* = J [Rᵀ(ψ) s, ω*]``, scaled down together (the direction of
       motion is kept) to ``max_wheel_speed_rad_s``.
    4. Motors: ``φ̇ ← φ̇ + Δ``, ``Δ = (φ̇* − φ̇)(1 − e^{−h/τ})``, scaled down together so that
       no wheel accelerates faster than ``max_wheel_accel_rad_s2``.
    5. Pose: position and heading advance with the step's mean twist (exact for the
       unsaturated exponential, the midpoint for a saturated ramp), rotated by the
       mid-step heading.
    """
    if h <= 0.0:
        return
    tau = dyn.motor_time_constant_s
    sp = clip_norm(state.setpoint + u * h, dyn.max_speed)
    sp = v + clip_norm(sp - v, dyn.max_accel * (h + tau))
    state.setpoint = sp

    if dyn.heading_mode == "travel":
        fast = sp[:, 0] * sp[:, 0] + sp[:, 1] * sp[:, 1] > _TRAVEL_MIN_SPEED**2
        state.target_heading = np.where(fast, np.arctan2(sp[:, 1], sp[:, 0]), state.target_heading)
    omega_sp = np.clip(
        dyn.yaw_gain * _wrap(state.target_heading - heading),
        -dyn.max_yaw_rate_rad_s,
        dyn.max_yaw_rate_rad_s,
    )
    c, s = np.cos(heading), np.sin(heading)
    twist = np.empty((p.shape[0], 3))
    twist[:, 0] = c * sp[:, 0] + s * sp[:, 1]
    twist[:, 1] = -s * sp[:, 0] + c * sp[:, 1]
    twist[:, 2] = omega_sp
    target = body_to_wheels(twist, jac)
    peak = np.max(np.abs(target), axis=1)
    target *= np.minimum(1.0, dyn.max_wheel_speed_rad_s / np.maximum(peak, 1e-12))[:, None]

    decay = 1.0 - math.exp(-h / tau)
    delta = (target - state.wheels) * decay
    peak = np.max(np.abs(delta), axis=1)
    limit = dyn.max_wheel_accel_rad_s2 * h
    scale = np.minimum(1.0, limit / np.maximum(peak, 1e-12))
    delta *= scale[:, None]
    # Mean of the wheel speed over the step, as a fraction of the change: for the
    # exponential 1 - τ/h (1 - e^{-h/τ}) of the full gap, i.e. mean/decay of Δ; for a ramp 1/2.
    exp_frac = 0.5 if h < 1e-3 * tau else (1.0 - tau / h * decay) / decay
    mean_frac = np.where(scale < 1.0, 0.5, exp_frac)
    mean_wheels = state.wheels + delta * mean_frac[:, None]
    state.wheels = state.wheels + delta

    mean_twist = wheels_to_body(mean_wheels, jac_inv)
    end_twist = wheels_to_body(state.wheels, jac_inv)
    psi_mid = heading + 0.5 * h * mean_twist[:, 2]
    cm, sm = np.cos(psi_mid), np.sin(psi_mid)
    p[:, 0] += h * (cm * mean_twist[:, 0] - sm * mean_twist[:, 1])
    p[:, 1] += h * (sm * mean_twist[:, 0] + cm * mean_twist[:, 1])
    heading += h * mean_twist[:, 2]
    heading[:] = _wrap(heading)
    ce, se = np.cos(heading), np.sin(heading)
    v[:, 0] = ce * end_twist[:, 0] - se * end_twist[:, 1]
    v[:, 1] = se * end_twist[:, 0] + ce * end_twist[:, 1]

"""The omni robot's kinematics and dynamics, and the double integrator (eq. (8))."""

from __future__ import annotations

import math

import msgspec
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.scenario import DynamicsSpec, Scenario
from sim.kinematics import (
    OmniState,
    body_to_wheels,
    double_integrator_step,
    omni_step,
    wheel_matrix,
    wheels_to_body,
)
from sim.world import World


def scenario(**kw: object) -> Scenario:
    return msgspec.convert({"name": "t", **kw}, Scenario)


finite = st.floats(-5.0, 5.0, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(
    vx=finite,
    vy=finite,
    w=finite,
    r=st.floats(0.01, 0.2),
    base=st.floats(0.05, 0.5),
    angle=st.floats(-math.pi, math.pi),
)
def test_wheel_kinematics_round_trip(
    vx: float, vy: float, w: float, r: float, base: float, angle: float
) -> None:
    jac = wheel_matrix(r, base, angle)
    twist = np.array([[vx, vy, w]])
    wheels = body_to_wheels(twist, jac)
    back = wheels_to_body(wheels, np.linalg.inv(jac))
    np.testing.assert_allclose(back, twist, atol=1e-9)
    # And the other way round.
    np.testing.assert_allclose(body_to_wheels(back, jac), wheels, atol=1e-7)


def test_wheel_matrix_geometry() -> None:
    r, base = 0.03, 0.1
    jac = wheel_matrix(r, base, 0.0)
    # Pure rotation: every wheel turns at L ω / r.
    np.testing.assert_allclose(body_to_wheels(np.array([[0.0, 0.0, 1.0]]), jac), [[base / r] * 3])
    # Wheel 0 sits on the body x axis and rolls along +y: forward x motion does not turn it.
    w = body_to_wheels(np.array([[1.0, 0.0, 0.0]]), jac)[0]
    assert abs(w[0]) < 1e-12
    np.testing.assert_allclose(
        w[1:], [-math.sin(2 * math.pi / 3) / r, -math.sin(4 * math.pi / 3) / r]
    )
    assert abs(np.linalg.det(jac) - 3 * math.sqrt(3) * base / (2 * r**3)) < 1e-6 * np.linalg.det(
        jac
    )


def _omni(n: int = 1, **kw: float | str) -> tuple[DynamicsSpec, np.ndarray, np.ndarray]:
    dyn = DynamicsSpec(model="omni", **kw)  # type: ignore[arg-type]
    jac = wheel_matrix(dyn.wheel_radius_m, dyn.wheel_base_m, dyn.wheel_angle_rad)
    return dyn, jac, np.linalg.inv(jac)


def test_motor_lag_is_first_order() -> None:
    """With generous limits, a velocity step is followed as 1 - exp(-t/τ)."""
    dyn, jac, inv = _omni(max_wheel_accel_rad_s2=1e6, motor_time_constant_s=0.2, max_accel=1e3)
    p, v, psi = np.zeros((1, 2)), np.zeros((1, 2)), np.zeros(1)
    st_ = OmniState.zeros(1, psi)
    h = 0.01
    # One impulse of acceleration puts the set-point at 0.5 m/s; then u = 0 holds it.
    omni_step(p, v, psi, st_, np.array([[0.5 / h, 0.0]]), h, dyn, jac, inv)
    speeds = [v[0, 0]]
    for _ in range(99):
        omni_step(p, v, psi, st_, np.zeros((1, 2)), h, dyn, jac, inv)
        speeds.append(v[0, 0])
    t = h * np.arange(1, 101)
    np.testing.assert_allclose(speeds, 0.5 * (1 - np.exp(-t / 0.2)), atol=2e-3)
    # The position is the integral of that velocity.
    expect_x = 0.5 * (t[-1] - 0.2 * (1 - math.exp(-t[-1] / 0.2)))
    assert abs(p[0, 0] - expect_x) < 2e-3
    assert abs(v[0, 1]) < 1e-9 and abs(psi[0]) < 1e-9


def test_wheel_speed_and_acceleration_limits() -> None:
    dyn, jac, inv = _omni(
        max_wheel_speed_rad_s=20.0, max_wheel_accel_rad_s2=50.0, max_speed=5.0, max_accel=50.0
    )
    p, v, psi = np.zeros((3, 2)), np.zeros((3, 2)), np.zeros(3)
    st_ = OmniState.zeros(3, psi)
    u = np.array([[50.0, 0.0], [0.0, 50.0], [30.0, -30.0]])
    h = 0.02
    prev = st_.wheels.copy()
    for _ in range(200):
        omni_step(p, v, psi, st_, u, h, dyn, jac, inv)
        assert np.all(np.abs(st_.wheels) <= 20.0 + 1e-9)
        assert np.all(np.abs(st_.wheels - prev) <= 50.0 * h + 1e-9)
        prev = st_.wheels.copy()
    # Saturated wheels still drive in the commanded direction (scaled together).
    np.testing.assert_allclose(v[0, 1], 0.0, atol=1e-9)
    np.testing.assert_allclose(v[1, 0], 0.0, atol=1e-9)
    np.testing.assert_allclose(v[2, 0], -v[2, 1], atol=1e-9)
    assert v[0, 0] > 0.3


def test_heading_hold_and_travel() -> None:
    dyn, jac, inv = _omni()
    p, v, psi = np.zeros((1, 2)), np.zeros((1, 2)), np.array([0.5])
    st_ = OmniState.zeros(1, np.array([0.0]))  # hold heading 0: turns back from 0.5
    for _ in range(100):
        omni_step(p, v, psi, st_, np.zeros((1, 2)), 0.05, dyn, jac, inv)
    assert abs(psi[0]) < 0.01
    travel = DynamicsSpec(**{**msgspec.structs.asdict(dyn), "heading_mode": "travel"})
    for _ in range(200):
        omni_step(p, v, psi, st_, np.array([[0.0, 0.2]]), 0.05, travel, jac, inv)
    assert abs(psi[0] - math.pi / 2) < 0.02  # faces +y, the direction of travel


def test_double_integrator_is_exact_zoh() -> None:
    dyn = DynamicsSpec(max_speed=100.0)
    p, v = np.array([[1.0, 2.0]]), np.array([[0.5, -0.5]])
    u = np.array([[0.2, 0.4]])
    double_integrator_step(p, v, u, 0.5, dyn)
    np.testing.assert_allclose(p, [[1.0 + 0.25 + 0.5 * 0.2 * 0.25, 2.0 - 0.25 + 0.5 * 0.4 * 0.25]])
    np.testing.assert_allclose(v, [[0.6, -0.3]])


def test_world_step_models_track_a_command() -> None:
    """Both models reach the velocity a constant acceleration builds, within the lag."""
    for model in ("double_integrator", "omni"):
        sc = scenario(
            robots=2,
            formation={"offsets": [(0.0, 0.0), (1.0, 0.0)], "initial_error_m": 0.0},
            dynamics={"model": model},
        )
        w = World(sc, np.random.default_rng(0))
        u = np.array([[0.5, 0.0], [0.0, -0.5]])
        for _ in range(20):
            w.step(u, 0.1)
        np.testing.assert_allclose(w.v, [[1.0, 0.0], [0.0, -1.0]], atol=0.05)
        w.deactivate(1)
        p1 = w.p[1].copy()
        w.step(u, 0.1)
        np.testing.assert_array_equal(w.p[1], p1)
        assert np.all(w.v[1] == 0.0)


def test_world_step_ignores_nan_commands() -> None:
    sc = scenario(robots=1, formation={"offsets": [(0.0, 0.0)]}, dynamics={"model": "omni"})
    w = World(sc, np.random.default_rng(0))
    w.step(np.array([[np.nan, np.inf]]), 0.1)
    assert np.all(np.isfinite(w.p)) and np.all(w.v == 0.0)

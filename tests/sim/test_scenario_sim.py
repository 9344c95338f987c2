"""The simulator's scenario sections: bad input is refused naming the field."""

from __future__ import annotations

import msgspec
import numpy as np
import pytest

from protocol.paths import path_reference
from protocol.scenario import (
    ObstacleSpec,
    Scenario,
    ScenarioError,
    builtin_names,
    decode_scenario,
    load_scenario,
)
from sim.world import World

BASE = 'name = "t"\n'


def _refused(toml: str) -> str:
    with pytest.raises(ScenarioError) as info:
        decode_scenario((BASE + toml).encode(), "t.toml")
    return str(info.value)


@pytest.mark.parametrize(
    ("toml", "names"),
    [
        ("[arena]\nbound = [0, 0, 1, 1]\n", ["arena", "bound"]),
        ("[arena]\nbounds = [1, 0, 0, 1]\n", ["arena", "bounds"]),
        ("[arena]\nanchors = [[0.0, nan]]\n", ["arena", "anchors"]),
        ('[[obstacles]]\nkind = "box"\n', ["obstacles[0].kind"]),
        (
            '[[obstacles]]\nkind = "polygon"\npoints = [[0, 0], [1, 0]]\n',
            ["obstacles[0]", "points"],
        ),
        ("[[obstacles]]\nradius = -1.0\n", ["obstacles[0].radius"]),
        ("[[obstacles]]\ncentre = [0, 0]\n", ["obstacles[0]", "centre"]),
        (
            '[[obstacles]]\nkind = "circle"\npoints = [[0, 0], [1, 0], [0, 1]]\n',
            ["obstacles[0]", "points"],
        ),
        ("[lidar]\nrays = 0\n", ["lidar.rays"]),
        ("[lidar]\ncarriers = [0, 0]\n", ["lidar", "carriers"]),
        ("[lidar]\ncarriers = [-1]\n", ["lidar", "carriers"]),
        ("[lidar]\nfov_rad = 7.0\n", ["lidar.fov_rad"]),
        ("[lidar]\nrange = 3.0\n", ["lidar", "range"]),
        ('[path]\nkind = "spiral"\n', ["path.kind"]),
        ('[path]\nkind = "waypoints"\npoints = [[0, 0]]\n', ["path", "points"]),
        (
            '[path]\nkind = "waypoints"\nloop = true\npoints = [[0, 0], [1, 0], [0, 0]]\n',
            ["path", "points"],
        ),
        ("[path]\nspeed = 0.0\n", ["path.speed"]),
        ("[path]\nphase = inf\n", ["path", "phase"]),
        ("[uwb]\nsigma_m = -0.1\n", ["uwb.sigma_m"]),
        ("[uwb]\nnlos_probability = 1.5\n", ["uwb.nlos_probability"]),
        ("[uwb]\nmodules = 3\n", ["uwb", "modules"]),
        ("[uwb]\nmax_range_m = inf\n", ["uwb", "max_range_m"]),
        ("[odometry]\nsigma_v = nan\n", ["odometry.sigma_v"]),
        ('[dynamics]\nmodel = "unicycle"\n', ["dynamics.model"]),
        ("[dynamics]\nwheel_radius_m = 0\n", ["dynamics.wheel_radius_m"]),
        ("[dynamics]\nmotor_time_constant_s = -0.1\n", ["dynamics.motor_time_constant_s"]),
        ('[dynamics]\nheading_mode = "spin"\n', ["dynamics.heading_mode"]),
        ("[dynamics]\ninitial_heading_rad = nan\n", ["dynamics", "initial_heading_rad"]),
        ("[dynamics]\nwheels = 4\n", ["dynamics", "wheels"]),
        ('[clock]\nmode = "fast"\n', ["clock.mode"]),
        ("[clock]\ndeadline_s = 0\n", ["clock.deadline_s"]),
        ("[clock]\ndeadline = 1.0\n", ["clock", "deadline"]),
    ],
)
def test_bad_sim_fields_are_refused_by_name(toml: str, names: list[str]) -> None:
    msg = _refused(toml)
    assert msg.startswith("t.toml: ")
    for name in names:
        assert name in msg, msg


def test_builtin_experiments_exist_and_load() -> None:
    assert {"circle", "sine", "obstacle"} <= set(builtin_names())
    for name in ("circle", "sine", "obstacle"):
        sc = load_scenario(name)
        assert sc.name == name and sc.robots == 4 and len(sc.arena.anchors) == 4
        assert sc.dynamics.model == "omni" and sc.lidar.carriers == [0]
    assert load_scenario("sine").path.kind == "sine"


def test_obstacle_is_on_the_leaders_path_and_its_lidar_sees_it() -> None:
    """Riding its reference, the leader's lidar sees the obstacle inside the safety distance."""
    sc = load_scenario("obstacle")
    assert len(sc.obstacles) == 1
    t = np.arange(0.0, sc.duration_s, sc.period_s)
    ref = path_reference(sc.path, t).position
    ob = sc.obstacles[0]
    gap = np.linalg.norm(ref - np.asarray(ob.center), axis=1) - ob.radius
    assert gap.min() < 0.0  # the reference runs into it: the leader must avoid
    w = World(sc, np.random.default_rng(0))
    seen = []
    for k in range(0, len(t), 10):
        w.p[0] = ref[k]
        scan = w.sense(t[k]).lidar[0]
        seen.append(scan.min())
    safety = sc.avoidance.safety_distance_m
    first = next(k for k, d in enumerate(seen) if d < safety)
    assert 10.0 < first * 10 * sc.period_s < sc.duration_s / 2  # after the warm-up
    assert min(seen) < 0.5 * safety


def test_builtin_sine_is_y_equals_sin_x_in_world_coordinates() -> None:
    sc = load_scenario("sine")
    t = np.arange(0.0, sc.duration_s, sc.period_s)
    ref = path_reference(sc.path, t)
    x, y = ref.position[:, 0], ref.position[:, 1]
    np.testing.assert_allclose(y, np.sin(x), atol=1e-12)
    np.testing.assert_allclose(ref.velocity[:, 0], sc.path.speed)
    np.testing.assert_allclose(ref.velocity[:, 1], sc.path.speed * np.cos(x), atol=1e-12)
    lo_x, _, hi_x, _ = sc.arena.bounds
    assert lo_x < x.min() and x.max() < hi_x


def _bad_value(value: object, bad: float) -> object:
    """``value`` with its first float replaced by ``bad`` (None if it holds no float)."""
    if isinstance(value, float):
        return bad
    if isinstance(value, tuple) and value and isinstance(value[0], float):
        return (bad, *value[1:])
    return None


def _toml(value: object) -> str:
    if isinstance(value, float):
        return "nan" if value != value else ("inf" if value > 0 else "-inf")
    if isinstance(value, (tuple, list)):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    return repr(value)


#: the sections owned by the simulator, with what a field needs to be read at all
SIM_SECTIONS = {
    "arena": "",
    "obstacles": 'kind = "polygon"\n',
    "lidar": "",
    "path": 'kind = "waypoints"\n',
    "uwb": "",
    "odometry": "",
    "dynamics": "",
    "clock": "",
}


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), float("-inf")])
@pytest.mark.parametrize("section", sorted(SIM_SECTIONS))
def test_sim_sections_refuse_nan_and_infinity_everywhere(section: str, bad: float) -> None:
    field = next(f for f in msgspec.structs.fields(Scenario) if f.name == section)
    spec_type = ObstacleSpec if section == "obstacles" else field.type  # a list of them
    default = spec_type()
    checked = 0
    for f in msgspec.structs.fields(spec_type):
        value = getattr(default, f.name)
        if f.name in ("points", "anchors"):  # a list of points: one bad coordinate in it
            value, pre = [(bad, 0.0), (1.0, 0.0), (0.0, 1.0)], SIM_SECTIONS[section]
        else:
            value, pre = _bad_value(value, bad), ""
        if value is None:
            continue
        head = f"[[{section}]]" if section == "obstacles" else f"[{section}]"
        msg = _refused(f"{head}\n{pre}{f.name} = {_toml(value)}\n")
        assert section in msg and f.name in msg, msg
        checked += 1
    assert checked >= 2

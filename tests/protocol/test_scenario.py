import math
import re
from pathlib import Path

import msgspec
import pytest

from protocol.scenario import (
    MAX_ROBOTS,
    Scenario,
    ScenarioError,
    UwbSpec,
    builtin_names,
    decode_scenario,
    encode_scenario,
    load_scenario,
    resize,
)


def test_builtin_circle_is_the_issue_s_experiment() -> None:
    sc = load_scenario("circle")
    assert "circle" in builtin_names()
    assert sc.robots == 4 and sc.period_s == 0.1 and sc.duration_s == 60.0
    assert sc.uwb.sigma_m == 0.10
    assert len(sc.arena.anchors) == 4
    assert sc.path.kind == "circle"
    assert sc.frames == 600


def test_every_builtin_loads() -> None:
    for name in builtin_names():
        assert load_scenario(name).name == name


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "s.toml"
    p.write_text(text)
    return p


def test_unknown_field_is_refused_with_file_and_field(tmp_path: Path) -> None:
    p = _write(tmp_path, 'name = "x"\n[uwb]\nsigma_m = 0.1\nsigmaa = 3\n')
    with pytest.raises(ScenarioError) as err:
        load_scenario(p)
    msg = str(err.value)
    assert str(p) in msg and "uwb" in msg and "sigmaa" in msg


@pytest.mark.parametrize(
    ("text", "field"),
    [
        ('name = "x"\n[uwb]\nsigma_m = -0.1\n', "uwb.sigma_m"),
        ('name = "x"\nperiod_s = 0\n', "period_s"),
        ('name = "x"\n[trigger]\nrule = "sometimes"\n', "trigger.rule"),
        ('name = "x"\nrobots = 9\n', "formation.offsets"),
        ('name = "x"\n[path]\nkind = "waypoints"\npoints = [[0.0, 0.0]]\n', "waypoints"),
        ('name = "x"\n[arena]\nbounds = [1.0, 1.0, 0.0, 0.0]\n', "bounds"),
        ('name = "x"\n[control]\ndelay_s = 0.5\n', "control.delay_s"),
        ('name = "x"\n[lidar]\ncarriers = [0, 4]\n', "lidar.carriers"),
        ('name = "x"\n[localisation]\nfollowers = "gps"\n', "localisation.followers"),
        ('name = "x"\n[localisation]\nvelocity_sigma_m_s = 0\n', "localisation.velocity"),
    ],
)
def test_bad_values_are_refused_naming_the_field(tmp_path: Path, text: str, field: str) -> None:
    with pytest.raises(ScenarioError, match=field.replace(".", r"\.")):
        load_scenario(_write(tmp_path, text))


def test_not_toml_and_unknown_names(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario(_write(tmp_path, "name = \n"))
    with pytest.raises(ScenarioError, match="unknown scenario 'nope'"):
        load_scenario("nope")
    with pytest.raises(ScenarioError, match="no such scenario file"):
        load_scenario(tmp_path / "missing.toml")


def test_resolved_json_round_trips() -> None:
    sc = load_scenario("circle")
    assert decode_scenario(encode_scenario(sc), json=True) == sc


def test_resize_generates_distinct_offsets_and_keeps_the_given_ones() -> None:
    sc = load_scenario("circle")
    big = resize(sc, 30)
    assert big.robots == 30 and len(big.formation.offsets) == 30
    assert big.formation.offsets[:4] == sc.formation.offsets
    assert len(set(big.formation.offsets)) == 30
    # Every generated place keeps the spacing from every other, given ones included.
    pts = big.formation.offsets
    gaps = [
        math.dist(p, q)
        for i, p in enumerate(pts)
        for q in pts[i + 1 :]
        if i >= 4 or pts.index(q) >= 4
    ]
    assert min(gaps) >= sc.formation.spacing_m - 1e-9
    # Still a valid scenario.
    assert msgspec.convert(msgspec.to_builtins(big), type(sc)) == big
    assert resize(sc, 2).formation.offsets == sc.formation.offsets[:2]
    # Refused before the grid is built (100,001 robots once took half an hour to refuse).
    with pytest.raises(ScenarioError, match="from 1 to 100,000"):
        resize(sc, MAX_ROBOTS + 1)


def _resize_against_every_offset(sc: Scenario, robots: int) -> list[tuple[float, float]]:
    """resize's placement as it was: each grid point checked against every offset placed."""
    offsets, s, ring = list(sc.formation.offsets), sc.formation.spacing_m, 1
    while len(offsets) < robots:
        cells = sorted(
            ((gx, gy) for gx in range(-ring, ring + 1) for gy in range(-ring, ring + 1)
             if max(abs(gx), abs(gy)) == ring),
            key=lambda c: (c[0], abs(c[1]), c[1]),
        )  # fmt: skip
        for gx, gy in cells:
            p = (gx * s, gy * s)
            if len(offsets) < robots and all(math.dist(p, q) >= s - 1e-9 for q in offsets):
                offsets.append(p)
        ring += 1
    return offsets[:robots]


def test_resize_places_as_checking_every_offset_did() -> None:
    # Off the grid, given offsets block some grid points: the same ones either way.
    sc = load_scenario("circle").with_overrides(
        robots=4, formation={"offsets": [(0.0, 0.0), (0.7, 0.3), (-1.9, 1.1), (2.5, -2.4)]}
    )
    assert resize(sc, 500).formation.offsets == _resize_against_every_offset(sc, 500)


@pytest.mark.parametrize(
    ("changes", "says"),
    [
        ({"duration_s": 0.05, "warmup_s": 0.0}, "shorter than one frame"),
        ({"duration_s": 100.0, "period_s": 1e-6}, "at most 10,000,000"),
    ],
)
def test_a_run_has_one_frame_at_least_and_a_bounded_number(
    changes: dict[str, float], says: str
) -> None:
    with pytest.raises(ScenarioError, match=says):
        load_scenario("circle").with_overrides(**changes)


def test_with_overrides_merges_sections_and_keeps_the_rest() -> None:
    sc = load_scenario("circle")
    out = sc.with_overrides(seed=7, trigger={"rule": "periodic"}, uwb=UwbSpec(sigma_m=0.2))
    assert (out.seed, out.trigger.rule, out.uwb.sigma_m) == (7, "periodic", 0.2)
    assert out.trigger.heartbeat_s == sc.trigger.heartbeat_s  # the section's other fields
    assert sc.uwb.nlos_probability > 0.0 == out.uwb.nlos_probability  # a whole new section
    assert out.with_overrides() == out
    assert out.with_overrides(seed=sc.seed, trigger=sc.trigger, uwb=sc.uwb) == sc


@pytest.mark.parametrize(
    ("changes", "reason"),
    [
        ({"trigger": {"heartbeat_s": -1.0}}, r"field trigger.heartbeat_s: Expected `float` > 0"),
        ({"trigger": {"min_interval_s": 20.0}}, "must not exceed heartbeat_s"),
        ({"trigger": {"rulez": "paper"}}, "unknown field `rulez`"),
        ({"duration_s": 5.0}, "warmup_s must be shorter than duration_s"),
        ({"control": {"delay_s": 0.5}}, "exceeds period_s"),
        ({"control": {"k1": 100.0}}, r"eq\. \(16\) unstable"),
        ({"robots": 2, "lidar": {"carriers": [3]}}, "lidar.carriers names robots"),
        ({"uwb": {"sigma_m": math.nan}}, r"field uwb.sigma_m: Expected `float` >= 0"),
        ({"uwb": {"max_range_m": math.inf}}, "must be finite"),
        ({"seeds": 3}, "unknown scenario field 'seeds'"),
    ],
)
def test_with_overrides_validates_every_change(changes: dict[str, object], reason: str) -> None:
    """An override is checked as a file is: bounds, unknown fields, cross-field checks."""
    with pytest.raises(ScenarioError, match=rf"override: .*{reason}"):
        load_scenario("circle").with_overrides(**changes)


def test_a_built_in_name_is_the_built_in_whatever_the_working_directory_holds(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # `swarm run circle` writes runs/circle/: from runs/, "circle" named that directory.
    (tmp_path / "circle").mkdir()
    (tmp_path / "sine").write_text("not a scenario")
    monkeypatch.chdir(tmp_path)
    assert load_scenario("circle").name == "circle"
    with pytest.raises(ScenarioError, match="sine"):
        load_scenario("sine")  # a file of that name is the user's: read, and refused
    with pytest.raises(ScenarioError, match="no such scenario file"):
        load_scenario("./circle")  # a path says so


@pytest.mark.parametrize(
    ("changes", "says"),
    [
        # Each once ran with the tap dropping every truth frame (no error measured, exit 0)
        # or crashed mid-run with a traceback.
        ({"path": {"center": (2e6, 0.0)}}, "reach 2e+06 m from the origin"),
        ({"path": {"radius": 1e10}}, "reach 1e+10 m"),
        ({"formation": {"initial_error_m": 1e6}}, "at most 100000 m"),
        ({"path": {"speed": 1e300}}, "overflows over the run"),
        ({"path": {"kind": "sine", "wavelength": 1e-300}}, "cannot be evaluated"),
    ],
)
def test_a_path_or_formation_beyond_the_world_is_refused(
    changes: dict[str, object], says: str
) -> None:
    with pytest.raises(ScenarioError, match=re.escape(says)):
        load_scenario("circle").with_overrides(**changes)

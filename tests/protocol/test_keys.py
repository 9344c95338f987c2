import pytest

from protocol.keys import Keys, intersects, robot_of, validate_swarm_id


def test_layout_is_versioned_and_complete() -> None:
    k = Keys("lab")
    assert k.state(3) == "swarm/v1/lab/robot/3/state"
    assert k.cmd(3) == "swarm/v1/lab/robot/3/cmd"
    assert k.sensors(3) == "swarm/v1/lab/robot/3/sensors"
    assert k.alive(3) == "swarm/v1/lab/robot/3/alive"
    assert k.status(3) == "swarm/v1/lab/robot/3/status"
    assert k.truth == "swarm/v1/lab/sim/truth"
    assert k.clock == "swarm/v1/lab/sim/clock"
    assert k.sim_alive == "swarm/v1/lab/sim/alive"
    assert k.state() == "swarm/v1/lab/robot/*/state"


@pytest.mark.parametrize("bad", ["", "a/b", "a*", "x" * 65, "sp ace", "**"])
def test_swarm_id_must_be_one_safe_chunk(bad: str) -> None:
    with pytest.raises(ValueError, match="swarm id"):
        validate_swarm_id(bad)


@pytest.mark.parametrize(
    ("expr", "key", "expected"),
    [
        ("a/*/c", "a/b/c", True),
        ("a/*/c", "a/b/x/c", False),
        ("a/**", "a", True),
        ("a/**", "a/b/c", True),
        ("a/**/c", "a/c", True),
        ("a/**/c", "a/b/d/c", True),
        ("a/**/c", "a/b/d", False),
        ("a/*", "a/@admin", False),
        ("a/b", "a/b", True),
        ("a/b", "a/bb", False),
    ],
)
def test_key_expression_matching_follows_zenoh(expr: str, key: str, expected: bool) -> None:
    assert intersects(expr, key) is expected


def test_robot_of() -> None:
    assert robot_of("swarm/v1/x/robot/12/state") == 12
    assert robot_of("swarm/v1/x/sim/truth") is None
    assert robot_of("swarm/v1/x/robot/abc/state") is None
    assert robot_of("swarm/v1/robot/robot/3/alive") == 3  # a swarm id named "robot"
    assert robot_of("swarm/v1/x/robot/-1/state") is None

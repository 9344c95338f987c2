import json
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from protocol.bus import BusError
from protocol.exitcode import ExitCode
from swarm.cli import build_parser, main, resolve_scenario, run_command
from swarm.schemas import FILES


def _resolve(*argv: str):  # type: ignore[no-untyped-def]
    return resolve_scenario(build_parser().parse_args(["run", *argv]))


def test_overrides_apply_and_revalidate() -> None:
    sc = _resolve(
        "circle", "--robots", "7", "--duration", "12", "--seed", "5", "--clock", "realtime"
    )
    assert sc.robots == 7 and len(sc.formation.offsets) == 7
    assert sc.duration_s == 12 and sc.warmup_s <= 6 and sc.seed == 5
    assert sc.clock.mode == "realtime"


def test_trigger_choice() -> None:
    assert _resolve("--trigger", "periodic").trigger.rule == "periodic"
    assert _resolve().trigger.rule == "guarded"
    assert _resolve("--rule", "paper").trigger.rule == "paper"


def test_localisation_override() -> None:
    for name in ("circle", "sine", "obstacle"):
        sc = _resolve(name)
        assert (sc.localisation.followers, sc.localisation.leader) == ("relative", "anchors")
        assert sc.arena.anchors  # the anchors stay in the arena, for the leader
    sc = _resolve("circle", "--localisation", "anchors")
    assert (sc.localisation.followers, sc.localisation.leader) == ("anchors", "anchors")
    with pytest.raises(SystemExit):
        build_parser().parse_args(["run", "--localisation", "gps"])


def test_hold_override() -> None:
    """docs/design.md, "Manoeuvres" and "The decaying hold": the decaying and second-order
    holds by default, the second-order alone and the paper's zero-order hold one flag
    away; the rule is kept."""
    assert _resolve("obstacle").trigger.hold == "decay"
    assert _resolve("obstacle", "--hold", "manoeuvre").trigger.hold == "manoeuvre"
    sc = _resolve("obstacle", "--hold", "zero", "--rule", "eq14")
    assert (sc.trigger.hold, sc.trigger.rule) == ("zero", "eq14")
    assert _resolve("--paper-literal").trigger.hold == "zero"
    with pytest.raises(SystemExit):
        build_parser().parse_args(["run", "--hold", "first"])


def test_deadband_override() -> None:
    """The dead-band in σ of the hold error by default, in σ of the estimate one flag away."""
    assert _resolve("circle").trigger.deadband_sigma == "hold"
    sc = _resolve("circle", "--deadband", "estimate", "--rule", "dynamic")
    assert (sc.trigger.deadband_sigma, sc.trigger.rule) == ("estimate", "dynamic")
    with pytest.raises(SystemExit):
        build_parser().parse_args(["run", "--deadband", "wide"])


def test_neighbour_velocity_override() -> None:
    """The laws take the held v̄_j by default; bounded or reference one flag away."""
    assert _resolve("circle").control.neighbour_velocity == "held"
    sc = _resolve("circle", "--neighbour-velocity", "bounded", "--paper-literal")
    assert (sc.control.neighbour_velocity, sc.control.sample) == ("bounded", "trigger")
    with pytest.raises(SystemExit):
        build_parser().parse_args(["run", "--neighbour-velocity", "fresh"])


def test_bad_input_is_a_clear_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", "no-such-scenario"]) == ExitCode.SCENARIO
    assert "unknown scenario" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        build_parser().parse_args(["run", "--robots", "0"])
    assert main(["run", "--transport", "memory", "--connect", "tcp/127.0.0.1:1"]) == 2
    assert main(["run", "--trigger", "periodic", "--rule", "paper"]) == 2
    for bad in ("inf", "nan", "-1"):
        with pytest.raises(SystemExit):
            build_parser().parse_args(["run", "--duration", bad])
    capsys.readouterr()
    # A negative seed is refused by the scenario's bounds, in one line (numpy's generator
    # raised a traceback from inside the run); 0 is a seed like any other.
    assert main(["run", "--seed", "-1", "--transport", "memory"]) == ExitCode.SCENARIO
    err = capsys.readouterr().err.strip()
    assert err == "error: override: field seed: Expected `int` >= 0", err
    assert build_parser().parse_args(["bench", "bandwidth", "--seeds", "0,1"]).seeds == [0, 1]
    sizes = build_parser().parse_args(["bench", "bandwidth", "--robots", "4, 10,4"]).robots
    assert sizes == [4, 10]  # once each, in order
    capsys.readouterr()
    assert main(["bench", "bandwidth", "circle", "--scenario", "sine"]) == ExitCode.USAGE
    assert "two scenarios" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        build_parser().parse_args(["bench", "bandwidth", "--seeds", "-1"])
    # The sim process alike, before it opens a session (nothing listens on the endpoint).
    argv = ["--scenario", "circle", "--seed", "-1", "--connect", "tcp/127.0.0.1:1"]
    sim = subprocess.run(
        [sys.executable, "-m", "sim", *argv],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert sim.returncode == ExitCode.SCENARIO, sim.stderr
    assert sim.stderr.strip() == "error: override: field seed: Expected `int` >= 0"


def test_a_bad_swarm_id_or_output_path_is_one_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # Both were tracebacks: Keys' ValueError, and OSError from making --out.
    with pytest.raises(SystemExit) as exc:
        main(["run", "--swarm-id", "a/b*c"])
    assert exc.value.code == ExitCode.USAGE
    assert "swarm id 'a/b*c' must be" in capsys.readouterr().err
    taken = tmp_path / "a-file"
    taken.write_text("")
    run = ["run", "--transport", "memory", "--duration", "1", "--quiet"]
    for out in (taken, taken / "sub"):
        assert main([*run, "--out", str(out)]) == ExitCode.USAGE
        err = capsys.readouterr().err.strip().splitlines()
        assert err[-1].startswith(f"error: {out}: ") and "Traceback" not in err, err
    # A credentials directory that is not there: bad input (2), not a failed run (1).
    away = ["run", "--connect", "tcp/127.0.0.1:9", "--credentials", str(tmp_path / "none")]
    assert main(away) == ExitCode.USAGE
    assert "no such directory" in capsys.readouterr().err


def test_exported_credentials_are_for_a_router_elsewhere_only(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    # Exported for a deployment, $SWARM_CREDENTIALS refused every local run.
    monkeypatch.setenv("SWARM_CREDENTIALS", str(tmp_path / "none"))
    local = ["run", "--transport", "memory", "--duration", "1", "--quiet", "--no-record"]
    assert main([*local, "--out", str(tmp_path / "run")]) == ExitCode.OK
    capsys.readouterr()
    assert main(["run", "--connect", "tcp/127.0.0.1:9"]) == ExitCode.USAGE
    assert "$SWARM_CREDENTIALS" in capsys.readouterr().err


def test_options_that_do_nothing_together_are_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # Each was accepted and ignored: the run went on without what the user asked for.
    hosted = ["run", "--transport", "memory", "--hosts-per-process", "2"]
    assert main(hosted) == ExitCode.USAGE
    assert "--hosts-per-process" in capsys.readouterr().err
    assert main(["router", "--root", str(tmp_path)]) == ExitCode.USAGE
    assert "--root resolves the paths of a --config file" in capsys.readouterr().err
    # A config that is not there: a usage error naming the flag, not zenoh's Rust source line.
    with pytest.raises(SystemExit) as exc:
        main(["router", "--config", str(tmp_path / "none.json5")])
    assert exc.value.code == ExitCode.USAGE
    assert "argument --config: " in capsys.readouterr().err
    agent = [sys.executable, "-m", "agents", "--id", "1", "--scenario", "circle"]
    agent += ["--connect", "tcp/127.0.0.1:1"]
    for extra, says in (
        (["--zenoh-config", str(tmp_path / "none.json5")], "argument --zenoh-config: "),
        (["--loss-window", "1:2"], "--loss-window limits the loss of --loss P"),
    ):
        done = subprocess.run([*agent, *extra], capture_output=True, text=True, timeout=60)
        assert done.returncode == ExitCode.USAGE and says in done.stderr, done.stderr


def test_a_runs_first_line_names_its_warm_up_and_every_setting_changed(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = ["run", "--transport", "memory", "--duration", "3", "--quiet", "--no-record"]
    assert main([*run, "--out", str(tmp_path / "a"), "--localisation", "anchors"]) == 0
    first = capsys.readouterr().err.splitlines()[0]
    assert "3 s (RMSE after 1.5 s)" in first and first.endswith(
        "; set: localisation.followers=anchors"
    ), first
    assert main([*run, "--out", str(tmp_path / "b"), "--paper-literal"]) == 0
    first = capsys.readouterr().err.splitlines()[0]
    assert first.endswith(
        "; set: control.delay_s=0.05, control.sample=trigger, trigger.hold=zero"
    ), first
    # A second run into the same directory says that it replaces the first, and the
    # first's replay goes with it.
    (tmp_path / "a" / "replay").mkdir()
    assert main([*run, "--out", str(tmp_path / "a")]) == 0
    err = capsys.readouterr().err
    assert f"swarm: replacing the earlier run in {tmp_path / 'a'}" in err
    assert not (tmp_path / "a" / "replay").exists() and "; set:" not in err
    assert "no arena anchors" not in err  # circle has them
    # Only what `swarm replay` wrote goes: a file of the user's by that name stays.
    (tmp_path / "a" / "replay").write_text("mine")
    assert main([*run, "--out", str(tmp_path / "a")]) == 0
    assert (tmp_path / "a" / "replay").read_text() == "mine"


def test_a_scenario_without_anchors_says_what_its_rmse_then_measures(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bare = tmp_path / "bare.toml"
    bare.write_text('name = "bare"\nduration_s = 2.0\nwarmup_s = 1.0\n')
    run = ["run", str(bare), "--transport", "memory", "--quiet", "--no-record"]
    assert main([*run, "--out", str(tmp_path / "run")]) == 0
    assert "warning: no arena anchors: absolute positions are unobservable" in (
        capsys.readouterr().err
    )


def test_scenarios_lists_the_builtins(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["scenarios"]) == 0
    assert "circle" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv",
    [
        ["run", "circle", "--connect", "bogus"],
        ["run", "circle", "--connect", "tcp/"],
        ["router", "--listen", "bogus"],
    ],
)
def test_a_malformed_endpoint_is_one_line_and_exit_2(
    argv: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "is not a zenoh endpoint" in err and "Traceback" not in err
    assert build_parser().parse_args(["run", "--connect", "tls/router:7447"]).connect == [
        "tls/router:7447"
    ]


def test_every_command_has_its_function() -> None:
    parser = build_parser()
    for argv in (
        ["run"],
        ["scenarios"],
        ["bench", "sim"],
        ["bench", "comm"],
        ["bench", "step"],
        *(["schema", name] for name in FILES),
    ):
        assert callable(parser.parse_args(argv).func), argv


def test_schema_prints_the_summary_schema(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["schema", "summary"]) == ExitCode.OK
    schema = json.loads(capsys.readouterr().out)
    assert schema["$defs"]["Summary"]["properties"]["schema"] == {"enum": ["swarm.summary/1"]}


@pytest.mark.parametrize("name", list(FILES))
def test_every_file_swarm_writes_has_a_schema_that_names_it_and_documents_its_fields(
    name: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["schema", name]) == ExitCode.OK
    schema = json.loads(capsys.readouterr().out)
    top = schema["$defs"][FILES[name].type]
    if FILES[name].tagged:
        (tag,) = top["properties"]["schema"]["enum"]
        assert re.fullmatch(r"swarm\.[a-z-]+/[0-9]+", tag), tag
    defs = schema["$defs"]

    def documented(prop: dict[str, Any]) -> bool:
        # its own description, or its type's (a section: the class's docstring)
        ref = prop.get("$ref", "").removeprefix("#/$defs/")
        return (
            "description" in prop
            or "description" in defs.get(ref, {})
            or any(documented(alt) for alt in prop.get("anyOf", []))
        )

    undocumented = [
        f"{t}.{field}"
        for t, d in defs.items()
        for field, prop in d.get("properties", {}).items()
        if field != "schema" and not documented(prop)
    ]
    assert undocumented == []


def test_a_bus_failure_has_its_own_code(capsys: pytest.CaptureFixture[str]) -> None:
    def broken(args: object) -> int:
        raise BusError("cannot open a zenoh session: test")

    parser = build_parser()
    args = parser.parse_args(["scenarios"])
    args.func = broken
    assert run_command(args) == ExitCode.BUS
    assert capsys.readouterr().err.strip() == "error: cannot open a zenoh session: test"


def test_the_default_output_directory_stays_in_runs() -> None:
    from swarm.cli import _runs_dir

    assert _runs_dir("circle") == Path("runs/circle")
    assert _runs_dir("../../etc/x") == Path("runs/_etc_x")
    assert _runs_dir("", "ablation-") == Path("runs/ablation-scenario")
    assert _runs_dir("my lab run") == Path("runs/my_lab_run")

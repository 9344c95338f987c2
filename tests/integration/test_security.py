"""The secured bus over real zenoh: `swarm router --config deploy/router.json5` in its own
process, clients with the credentials `swarm secure credentials` writes (fresh, per test).

What the access control promises (swarm/secure.py): no session without a valid password;
a robot cannot speak for another (its put is dropped: the neighbours and the tap never
see it); no agent reads ground truth; the tap publishes nothing; the TLS variant refuses
a client without a certificate.
"""

from __future__ import annotations

import asyncio
import json
import shutil
import signal
import subprocess
from collections.abc import AsyncIterator, Iterator
from pathlib import Path
from typing import Any

import msgspec
import pytest
import pytest_asyncio
from harness import SWARM, new_swarm_id, processes_with, run_swarm, start_run, stop, wait_until

from protocol.bus import BusError, Sample, Subscription
from protocol.codec import encode
from protocol.keys import Keys
from protocol.messages import StateBroadcast, Truth
from protocol.runtime import CONFIG_ENV
from protocol.zenoh_bus import ZenohBus, free_endpoint
from swarm.secure import client_config, render_json5, write_credentials
from swarm.tap import Tap

DEPLOY = Path(__file__).resolve().parents[2] / "deploy"
KEYS = Keys("sec-test")
#: a refused client fails after this instead of retrying for the default 10 s
QUICK = {"connect/timeout_ms": 1000}


def _start_router(config: Path, root: Path, endpoint: str) -> subprocess.Popen[str]:
    proc = subprocess.Popen(
        [*SWARM, "router", "--config", str(config), "--root", str(root), "--listen", endpoint],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stderr is not None
    line = proc.stderr.readline()  # printed once the router session is open
    assert "listening" in line, line + proc.stderr.read()
    return proc


def _stop_router(proc: subprocess.Popen[str]) -> None:
    proc.send_signal(signal.SIGINT)
    try:
        proc.communicate(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()


@pytest.fixture
def secured(tmp_path: Path) -> Iterator[tuple[str, dict[str, Path]]]:
    """The committed router config, this test's own passwords; (endpoint, {user: file})."""
    files = write_credentials(tmp_path / "secrets", 4)
    endpoint = free_endpoint()
    router = _start_router(DEPLOY / "router.json5", tmp_path, endpoint)
    try:
        yield endpoint, files
    finally:
        _stop_router(router)


@pytest_asyncio.fixture
async def buses(
    secured: tuple[str, dict[str, Path]],
) -> AsyncIterator[dict[str, ZenohBus]]:
    """One client session per service, each with its own credentials."""
    endpoint, files = secured
    opened: dict[str, ZenohBus] = {}
    try:
        for user in ("tap", "sim", "robot0", "robot1", "robot2", "robot3"):
            opened[user] = await ZenohBus.open(
                "client", connect=[endpoint], config_file=files[user]
            )
        yield opened
    finally:
        for bus in opened.values():
            await bus.close()


async def _received(sub: Subscription[Any], quiet_s: float = 0.4) -> list[Any]:
    """Everything the subscription delivers until it has been quiet for ``quiet_s``."""
    got: list[Any] = []
    while True:
        try:
            got += await asyncio.wait_for(sub.batch(), quiet_s)
        except TimeoutError:
            return got


async def _until_seen(
    sub: Subscription[Sample], publish: Any, payload: bytes, timeout: float = 10.0
) -> list[Sample]:
    """Publish ``payload`` (every 0.1 s) until ``sub`` receives it: routes are up."""
    got: list[Sample] = []
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout
    while not any(s.payload == payload for s in got):
        assert loop.time() < deadline, "the legitimate message never arrived"
        publish(payload)
        got += await _received(sub, 0.1)
    return got


def _state(robot: int, seq: int) -> bytes:
    return encode(
        StateBroadcast(robot, seq, seq, 0.1 * seq, (0.0, 0.0), (0.0, 0.0), 0.1, "x", "threshold")
    )


def _password(files: dict[str, Path], user: str) -> str:
    text = files[user].read_text()
    conf = json.loads("\n".join(ln for ln in text.splitlines() if not ln.startswith("//")))
    password: str = conf["transport"]["auth"]["usrpwd"]["password"]
    return password


@pytest.mark.asyncio
async def test_no_session_without_the_right_password(
    secured: tuple[str, dict[str, Path]], tmp_path: Path
) -> None:
    endpoint, files = secured
    with pytest.raises(BusError, match="cannot open"):
        await ZenohBus.open("client", connect=[endpoint], extra=QUICK)
    wrong = tmp_path / "wrong.json5"
    wrong.write_text(json.dumps(client_config("robot1", _password(files, "robot1") + "x")))
    with pytest.raises(BusError, match="cannot open"):
        await ZenohBus.open("client", connect=[endpoint], config_file=wrong, extra=QUICK)
    other = tmp_path / "other.json5"  # robot2's password is not robot1's
    other.write_text(json.dumps(client_config("robot1", _password(files, "robot2"))))
    with pytest.raises(BusError, match="cannot open"):
        await ZenohBus.open("client", connect=[endpoint], config_file=other, extra=QUICK)
    bus = await ZenohBus.open("client", connect=[endpoint], config_file=files["robot1"])
    await bus.close()


@pytest.mark.asyncio
async def test_a_robot_cannot_speak_for_another(buses: dict[str, ZenohBus]) -> None:
    tap = Tap(KEYS, 4, 10)
    tap_task = tap.subscribe(buses["tap"])
    neighbour = buses["robot0"].subscribe(KEYS.state())
    sim_cmds = buses["sim"].subscribe(KEYS.cmd())
    try:
        legit = _state(1, 1)
        await _until_seen(neighbour, lambda p: buses["robot1"].publish(KEYS.state(1), p), legit)
        await _until_seen(sim_cmds, lambda p: buses["robot1"].publish(KEYS.cmd(1), p), b"cmd1")
        await _received(neighbour)
        await _received(sim_cmds)
        counted = int(tap.state_messages[1]), int(tap.state_bytes[1]), tap.command_messages
        assert counted[0] >= 1 and counted[2] >= 1  # the tap counts robot 1's own messages

        forged = _state(1, 99)
        for _ in range(5):
            buses["robot2"].publish(KEYS.state(1), forged)
            buses["robot2"].publish(KEYS.cmd(1), b"forged cmd")
        # A marker from robot 1 after the forgeries, then silence: nothing else arrives.
        marker = _state(1, 2)
        seen = await _until_seen(
            neighbour, lambda p: buses["robot1"].publish(KEYS.state(1), p), marker
        )
        seen += await _received(neighbour)
        cmds = await _received(sim_cmds)
        assert forged not in [s.payload for s in seen]
        assert b"forged cmd" not in [s.payload for s in cmds]
        await asyncio.sleep(0.2)
        markers = int(tap.state_messages[1]) - counted[0]
        assert markers >= 1  # the marker moved the count: the tap was listening
        assert int(tap.state_bytes[1]) - counted[1] == markers * len(marker)
        assert tap.command_messages == counted[2]

        # Robot 2's own keys work: the rules are per robot, not a blanket ban.
        await _until_seen(
            neighbour, lambda p: buses["robot2"].publish(KEYS.state(2), p), _state(2, 1)
        )
    finally:
        tap_task.cancel()
        await asyncio.gather(tap_task, return_exceptions=True)


@pytest.mark.asyncio
async def test_no_agent_reads_truth_and_only_the_sim_writes_it(
    buses: dict[str, ZenohBus],
) -> None:
    truth = encode(Truth(0, 0.0, [(0.0, 0.0)] * 4, [(0.0, 0.0)] * 4, [0.0] * 4))
    tap = buses["tap"].subscribe(KEYS.truth, KEYS.clock)
    spies = [buses[f"robot{i}"].subscribe(KEYS.truth) for i in range(4)]
    wide = buses["robot0"].subscribe(KEYS.everything)  # a wildcard does not widen the rights
    clock = buses["robot0"].subscribe(KEYS.clock)
    # The sim's truth reaches the tap; an agent's forged clock tick reaches nobody.
    await _until_seen(tap, lambda p: buses["sim"].publish(KEYS.truth, p), truth)
    buses["robot3"].publish(KEYS.clock, b"forged tick")
    buses["robot3"].publish(KEYS.truth, b"forged truth")
    buses["tap"].publish(KEYS.clock, b"tap tick")
    # Everything robot 0's clock subscription receives, from here to the end, is kept.
    ticks = await _until_seen(clock, lambda p: buses["sim"].publish(KEYS.clock, p), b"sim tick")
    buses["sim"].publish(KEYS.sensors(1), b"robot 1's frame")
    buses["sim"].publish(KEYS.sensors(0), b"robot 0's frame")
    ticks += await _until_seen(clock, lambda p: buses["sim"].publish(KEYS.clock, p), b"sim tick 2")
    ticks += await _received(clock)
    for i, spy in enumerate(spies):
        got = [s.payload for s in await _received(spy)]
        # robot 3's own put comes back to its own session locally, never via the router
        assert got == ([b"forged truth"] if i == 3 else []), i
    at_tap = [s.payload for s in await _received(tap)]
    assert b"forged tick" not in at_tap and b"forged truth" not in at_tap
    seen_wide = {s.key: s.payload for s in await _received(wide)}
    assert KEYS.truth not in seen_wide and KEYS.sensors(1) not in seen_wide
    # Measured: the router drops the wide declaration (a declared expression must lie inside
    # an allowed one); robot 0's session still gets the clock it subscribed to by name, and
    # hands it to every local subscriber that matches, the wide one included.
    assert set(seen_wide) == {KEYS.clock}
    at_clock = [s.payload for s in ticks]  # all of it, up to the sim's second tick
    assert b"forged tick" not in at_clock and b"tap tick" not in at_clock


@pytest.mark.asyncio
async def test_a_robot_declares_only_its_own_liveliness(buses: dict[str, ZenohBus]) -> None:
    watch = buses["sim"].watch_liveliness(KEYS.alive())
    buses["robot2"].declare_token(KEYS.alive(3))  # forged: dropped at the router
    buses["robot2"].declare_token(KEYS.alive(2))
    events = []
    loop = asyncio.get_running_loop()
    deadline = loop.time() + 10
    while not any(ev.key == KEYS.alive(2) for ev in events):
        assert loop.time() < deadline
        events += await _received(watch, 0.2)
    events += await _received(watch)
    assert {ev.key for ev in events} == {KEYS.alive(2)}


@pytest.mark.skipif(shutil.which("openssl") is None, reason="deploy/certs.sh needs openssl")
@pytest.mark.asyncio
async def test_tls_variant_refuses_a_client_without_a_certificate(tmp_path: Path) -> None:
    subprocess.run(
        ["bash", str(DEPLOY / "certs.sh"), str(tmp_path / "certs"), "4"],
        check=True,
        capture_output=True,
    )
    files = write_credentials(tmp_path / "secrets", 4, tls_dir=str(tmp_path / "certs"))
    endpoint = free_endpoint().replace("tcp/", "tls/")
    router = _start_router(DEPLOY / "router-tls.json5", tmp_path, endpoint)
    try:
        bus = await ZenohBus.open("client", connect=[endpoint], config_file=files["robot1"])
        await bus.close()
        no_cert = client_config("robot1", _password(files, "robot1"))
        no_cert["transport"]["link"] = {
            "tls": {"root_ca_certificate": str(tmp_path / "certs" / "ca.pem")}
        }
        path = tmp_path / "no-cert.json5"
        path.write_text(render_json5(no_cert, "robot1 without a client certificate"))
        with pytest.raises(BusError, match="cannot open"):
            await ZenohBus.open("client", connect=[endpoint], config_file=path, extra=QUICK)
        plain = endpoint.replace("tls/", "tcp/")  # and no plain TCP at all
        with pytest.raises(BusError, match="cannot open"):
            await ZenohBus.open("client", connect=[plain], config_file=files["robot1"], extra=QUICK)
    finally:
        _stop_router(router)


def test_secure_run_gives_the_same_per_robot_results(tmp_path: Path) -> None:
    args = ["circle", "--duration", "10", "--seed", "7", "--clock", "lockstep"]
    plain = run_swarm(tmp_path / "plain", *args)
    secure = run_swarm(tmp_path / "secure", *args, "--secure")
    # Everything but what the agents' own clocks measured (step_*_ms, turnaround_*_ms).
    wall = dict.fromkeys(
        [f"{what}_{q}_ms" for what in ("step", "turnaround") for q in ("p50", "p99", "max")]
        + ["step_cpu_ms"]
    )
    assert [msgspec.structs.replace(r, **wall) for r in secure.robots] == [
        msgspec.structs.replace(r, **wall) for r in plain.robots
    ]
    assert secure.totals.state_messages == plain.totals.state_messages > 0
    assert all(r.final_status for r in secure.robots)
    # Fresh per-run credentials, private to the user who ran it.
    secrets_dir = tmp_path / "secure" / "secure" / "secrets"
    assert sorted(p.name for p in secrets_dir.iterdir()) == sorted(
        ["passwords.txt", "tap.json5", "sim.json5"] + [f"robot{i}.json5" for i in range(4)]
    )
    assert all(p.stat().st_mode & 0o077 == 0 for p in secrets_dir.iterdir())


def test_secure_run_hands_credentials_through_files_not_command_lines(tmp_path: Path) -> None:
    sid = new_swarm_id()
    proc = start_run(tmp_path, sid, "circle", "--secure", "--clock", "realtime", "--quiet")

    def children() -> list[tuple[int, str]]:
        return [(pid, cmd) for pid, cmd in processes_with(sid) if pid != proc.pid]

    try:
        wait_until(lambda: len(children()) == 5, 60, "the sim and 4 agents")
        dictionary = (tmp_path / "secure" / "secrets" / "passwords.txt").read_text()
        passwords = [line.split(":", 1)[1] for line in dictionary.split()]
        configs = set()
        for pid, cmdline in children():
            assert not any(p in cmdline for p in passwords), cmdline
            environ = Path(f"/proc/{pid}/environ").read_text().split("\0")
            config = [kv.split("=", 1)[1] for kv in environ if kv.startswith(f"{CONFIG_ENV}=")]
            configs.add(Path(config[0]).name)
        assert configs == {"sim.json5", *(f"robot{i}.json5" for i in range(4))}
        proc.send_signal(signal.SIGINT)
        # A hang guard, not a timing assertion: under load (30 on 2 cores) the six
        # processes' orderly exit has taken over 30 s.
        proc.communicate(timeout=120)
        wait_until(lambda: processes_with(sid) == [], 30, "every child to end")
    finally:
        stop(proc)

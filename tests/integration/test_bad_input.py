"""Bad input on the wire is dropped and counted by the robots; it never crashes one."""

from __future__ import annotations

import asyncio
import signal
import subprocess
from pathlib import Path

from harness import SWARM, new_swarm_id, processes_with, wait_until

from protocol.codec import encode
from protocol.keys import Keys
from protocol.messages import Command, StateBroadcast
from protocol.zenoh_bus import ZenohBus, free_endpoint
from swarm.summary import read_summary

GARBAGE = [b"", b"\xc1", b"\x93\xa5state\x01", b"not msgpack at all" * 10]


def _nan_state() -> bytes:
    return encode(
        StateBroadcast(3, 99, 1, 0.1, (float("nan"), 0.0), (0.0, 0.0), 0.1, "x", "threshold")
    )


async def _inject(endpoint: str, keys: Keys, rounds: int) -> int:
    bus = await ZenohBus.open("client", connect=[endpoint])
    sent = 0
    try:
        # An agent's token is declared after its subscriptions: once all four are alive,
        # every agent hears everything sent from here on.
        watch = bus.watch_liveliness(keys.alive())
        alive: set[str] = set()
        while len(alive) < 4:
            alive |= {ev.key for ev in await asyncio.wait_for(watch.batch(), 30) if ev.alive}
        # The sim's token likewise follows its command subscription (agents without scipy
        # now come up before the sim does).
        sim = bus.watch_liveliness(keys.sim_alive)
        while not any(ev.alive for ev in await asyncio.wait_for(sim.batch(), 30)):
            pass
        for _ in range(rounds):
            for payload in [*GARBAGE, _nan_state()]:
                bus.publish(keys.state(3), payload)
                sent += 1
            bus.publish(keys.cmd(1), b"\xc1garbage")
            bus.publish(keys.cmd(1), encode(Command(1, 0, (1e12, 0.0))))  # absurd: refused
            await asyncio.sleep(0.1)
    finally:
        await bus.close()
    return sent


def test_malformed_and_nan_messages_are_dropped_and_counted(tmp_path: Path) -> None:
    endpoint = free_endpoint()
    router = subprocess.Popen(
        [*SWARM, "router", "--listen", endpoint],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    sid = new_swarm_id()
    keys = Keys(sid)
    run = subprocess.Popen(
        [
            *SWARM,
            "run",
            "circle",
            "--duration",
            "6",
            "--clock",
            "realtime",
            "--connect",
            endpoint,
            "--swarm-id",
            sid,
            "--quiet",
            "--out",
            str(tmp_path),
        ],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        wait_until(lambda: len(processes_with(sid)) == 6, 30, "the swarm to start")
        sent = asyncio.run(_inject(endpoint, keys, rounds=10))
        _, err = run.communicate(timeout=60)
        assert run.returncode == 0, err
        s = read_summary(tmp_path / "summary.json")
        for r in s.robots:
            # Every agent subscribes to every robot's state: each saw all the junk.
            assert r.dropped_messages == sent, r
            assert r.state_messages == r.triggers, r  # junk is not counted as state
            assert r.final_status
        assert s.totals.invalid_messages_at_tap == sent  # commands are the sim's to check
        assert s.totals.sim_dropped_messages == 20
        assert all(r.rmse_m < 0.5 for r in s.robots[1:])
    finally:
        run.kill()
        run.communicate()
        router.send_signal(signal.SIGINT)
        router.communicate(timeout=10)

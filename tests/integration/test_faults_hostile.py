"""Issue 11, item 8: hostile input on every key the agents and the sim subscribe to.

Over 10,000 messages during a lockstep run over real zenoh processes: garbage, NaN and
absurd payloads, well-formed messages on the wrong key (a state claiming another robot, a
sensor frame for another robot, a command for another robot), on every robot's state,
sensors, cmd and status keys and the sim's clock and truth; liveliness tokens for robots
that do not exist and a second token for a live robot's id. No process crashes, every bad
payload is counted where it arrives, and the followers' RMSE stays within 10% of a clean
run with the same seed (lockstep: it is in fact the same).

Spoofing a robot with well-formed messages on its own key is not input validation's to
stop: that is what the secured bus's access control is for (swarm run --secure).

The attack is paced (46 messages per 10 ms): the same 10,120 messages published in one
burst from one client did not all reach the busy agents and sim through the router
(zenoh 1.10: 2-12% never arrived at their subscriptions, while the idle tap got them all),
so exact counts would measure zenoh's queues, not our accounting. It is also paced by the
run's own frames (one round per FRAMES_PER_ROUND frames of ground truth), so that it ends
well inside the run however slow a loaded machine makes either side: paced by the wall
clock alone, an attack slowed by four busy loops outlasted the sim (a robot counted 2187
of its 5500 bad payloads), and the test checks that the sim had not ended first.
"""

from __future__ import annotations

import asyncio
import signal
from pathlib import Path

import msgspec
from faults_harness import end, popen, router
from harness import SWARM, new_swarm_id

from protocol.codec import decoder, encode
from protocol.keys import Keys
from protocol.messages import Command, SensorFrame, SimEvent, StateBroadcast, Truth
from protocol.scenario import load_scenario
from protocol.zenoh_bus import ZenohBus
from swarm.launcher import RunOptions, run_swarm
from swarm.summary import read_summary

#: [s] of sim time, long enough that the attack (~10,000 messages, paced, ~5 s of wall
#: time) ends well before the lockstep run, which on a quiet machine steps 4 robots at
#: ~16x real time (60 s of sim took under 4 s and ended first): by frame 740 of 1200
DURATION = 120.0
ROUNDS = 220
#: the attack starts at this frame and sends one round every FRAMES_PER_ROUND frames: it
#: is over, its last round delivered, by frame 740 of the run's 1200 (the same share of
#: the run as 980 of 1600 with a round every 4 frames, which took 25-33 s)
FIRST_FRAME = 20
FRAMES_PER_ROUND = 3
GARBAGE = [b"", b"\xc1", b"\x93\xa5state\x01", b"not msgpack at all" * 10]


def _state(robot: int, x: float = 0.0) -> bytes:
    return encode(StateBroadcast(robot, 99, 1, 0.1, (x, 0.0), (0.0, 0.0), 0.1, "x", "threshold"))


def _round(keys: Keys) -> list[tuple[str, bytes]]:
    """One round of hostile messages (46), each one bad where it arrives."""
    out: list[tuple[str, bytes]] = []
    for j in range(4):
        out += [(keys.state(j), g) for g in GARBAGE]
        out.append((keys.state(j), _state(j, float("nan"))))  # invalid: NaN
        out += [(keys.sensors(j), g) for g in GARBAGE[:2]]
        out.append((keys.cmd(j), b"\xc1garbage"))
        out.append((keys.cmd(j), encode(Command(j, 0, (1e12, 0.0)))))  # absurd: invalid
        out.append((keys.status(j), GARBAGE[1]))
    out.append((keys.state(1), _state(3)))  # robot 3's state on robot 1's key
    frame = SensorFrame(1, 0, 0.0, [], [], (0.0, 0.0), 0.0)
    out.append((keys.sensors(2), encode(frame)))  # robot 1's frame on robot 2's key
    out.append((keys.cmd(2), encode(Command(1, 0, (0.1, 0.0)))))  # robot 1's, on 2's key
    out += [(keys.clock, g) for g in GARBAGE[:2]]
    out.append((keys.truth, GARBAGE[2]))
    return out


async def _attack(ep: str, keys: Keys) -> int:
    bus = await ZenohBus.open("client", connect=[ep])
    sent = 0
    run_frames = bus.subscribe(keys.truth, keys.clock)
    dec = decoder(Truth | SimEvent)
    frame, ended = -1, False

    async def await_frame(k: int) -> None:
        """Until the run's ground truth reaches frame k (the sim must not have ended)."""
        nonlocal frame, ended
        while frame < k and not ended:
            for sample in await asyncio.wait_for(run_frames.batch(), 120):
                try:
                    msg = dec.decode(sample.payload)
                except msgspec.DecodeError:  # the attack's own junk on these keys
                    continue
                if isinstance(msg, Truth):
                    frame = max(frame, msg.frame)
                elif msg.kind == "end":
                    ended = True
        assert not ended, "the run ended before the attack did: lengthen it"

    try:
        # Agents declare their tokens after their subscriptions, the sim after its own:
        # once all are up, everything sent from here on is heard.
        watch = bus.watch_liveliness(f"{keys.root}/**")
        alive: set[str] = set()
        everyone = {keys.alive(i) for i in range(4)} | {keys.sim_alive}
        while not everyone <= alive:
            alive |= {ev.key for ev in await asyncio.wait_for(watch.batch(), 60) if ev.alive}
        bogus = [bus.declare_token(keys.alive(r)) for r in (99, 7, 2)]  # 2 is alive already
        for k in range(ROUNDS):
            await await_frame(FIRST_FRAME + k * FRAMES_PER_ROUND)
            for key, payload in _round(keys):
                bus.publish(key, payload)
                sent += 1
            await asyncio.sleep(0.01)  # paced: see the module docstring
        for tok in bogus:
            tok.undeclare()
        await await_frame(FIRST_FRAME + (ROUNDS + 20) * FRAMES_PER_ROUND)  # all delivered
    finally:
        await bus.close()
    return sent


def test_ten_thousand_hostile_messages_are_counted_and_change_nothing(tmp_path: Path) -> None:
    sc = load_scenario("circle")
    sc = sc.with_overrides(duration_s=DURATION)
    clean = asyncio.run(
        run_swarm(sc, RunOptions(transport="memory", out_dir=tmp_path / "clean", progress=False))
    )
    sid = new_swarm_id()
    keys = Keys(sid)
    with router() as ep:
        run = popen(
            *SWARM, "run", "circle", "--duration", str(DURATION), "--connect", ep,
            "--swarm-id", sid, "--quiet", "--out", str(tmp_path / "hostile"),
        )  # fmt: skip
        try:
            sent = asyncio.run(_attack(ep, keys))
            assert run.poll() is None, "the run ended before the attack did: lengthen it"
            _, err = run.communicate(timeout=300)
            assert run.returncode == 0, err
        finally:
            end(run, signal.SIGKILL)
    assert sent == ROUNDS * 46 and sent >= 10_000
    s = read_summary(tmp_path / "hostile" / "summary.json")
    for r, c in zip(s.robots, clean.robots, strict=True):
        # every agent hears all state and clock junk, and the junk on its own sensor key
        injected = ROUNDS * (20 + 1 + 2 + 2 + (1 if r.id == 2 else 0))
        assert r.dropped_messages == (c.dropped_messages or 0) + injected, r
        assert r.final_status and r.lost_at_s is None, r
        assert r.state_messages == c.state_messages, r  # the tap counts no junk as state
    assert s.totals.sim_dropped_messages == ROUNDS * 9
    assert s.totals.invalid_messages_at_tap == ROUNDS * (20 + 1 + 4 + 2 + 1)
    assert all(code == 0 for code in (s.process_exit_codes or {}).values())
    hostile_rmse, clean_rmse = s.totals.follower_rmse_m, clean.totals.follower_rmse_m
    assert hostile_rmse is not None and clean_rmse is not None
    print(f"\nfollower RMSE: clean {clean_rmse:.4f} m, with {sent} hostile {hostile_rmse:.4f} m")
    assert abs(hostile_rmse - clean_rmse) <= 0.10 * clean_rmse

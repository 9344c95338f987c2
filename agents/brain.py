"""One robot's brain: sensor frame in, command and (sometimes) a state broadcast out.

Pure: it sees only the messages it is given, the scenario and its own history; no clock,
no bus. The loop of Fig. 2 of the paper: ranging → estimation → formation feedback
(eq. (11)) → trigger (eqs. (12)-(14)) → broadcast.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from agents.estimation import RangeEkf, module_offsets
from agents.formation import consensus_errors, formation_input
from agents.trigger import TriggerInput, make_trigger
from protocol.messages import Command, SensorFrame, StateBroadcast
from protocol.paths import formation_reference
from protocol.scenario import Scenario

__all__ = ["Brain", "Step"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Step:
    """What one frame produced."""

    command: Command
    broadcast: StateBroadcast | None
    x_bar: FloatArray = field(repr=False)  #: (2,) own error-coordinate position [m]


class Brain:
    """The pure decision core of agent ``robot``.

    Parameters
    ----------
    scenario : Scenario
    robot : int
        0 is the leader; it tracks the reference path. 1..N-1 are followers.
    """

    def __init__(self, scenario: Scenario, robot: int) -> None:
        if not 0 <= robot < scenario.robots:
            raise ValueError(f"robot id {robot} is outside 0..{scenario.robots - 1}")
        self.scenario = scenario
        self.robot = robot
        tr = scenario.trigger
        self.trigger = make_trigger(
            tr.rule,
            alpha=tr.alpha,
            beta=tr.beta,
            heartbeat_s=tr.heartbeat_s,
            deadband_sigmas=tr.deadband_sigmas,
            min_interval_s=tr.min_interval_s,
            dynamic_lambda=tr.dynamic_lambda,
            dynamic_theta=tr.dynamic_theta,
        )
        self.ekf = RangeEkf(
            range_sigma=max(scenario.uwb.sigma_m, 1e-3),
            odom_sigma=max(scenario.odometry.sigma_v, 1e-3),
            accel_sigma=scenario.estimator.process_accel_sigma,
        )
        self.anchors = np.asarray(scenario.arena.anchors, dtype=np.float64).reshape(-1, 2)
        #: neighbours' last two broadcasts (the zero-order hold), newest last
        self.held: dict[int, tuple[StateBroadcast | None, StateBroadcast]] = {}
        self.lost: set[int] = set()
        self.seq = 0
        self.mode = "leader" if robot == 0 else "follower"
        self.mode_switches = 0
        self._u = np.zeros(2)
        self._t: float | None = None
        self.sources = ["anchors", "odometry"] if len(self.anchors) else ["odometry"]

    @property
    def triggers(self) -> int:
        """State broadcasts fired so far (heartbeats included)."""
        return self.seq

    @property
    def heartbeats(self) -> int:
        return int(self.trigger.counts.get("heartbeat", 0))

    def receive(self, msg: StateBroadcast) -> None:
        """Hold a neighbour's broadcast (newest sequence number wins)."""
        if msg.robot == self.robot or msg.robot >= self.scenario.robots:
            return
        old = self.held.get(msg.robot)
        if old is None:
            self.held[msg.robot] = (None, msg)
        elif msg.seq > old[1].seq:
            self.held[msg.robot] = (old[1], msg)

    def held_state(self, robot: int, frame: int) -> StateBroadcast | None:
        """Neighbour ``robot``'s newest broadcast from before ``frame``.

        A neighbour's broadcast for frame k may arrive before this robot's own frame k
        (it raced the sim's sensor frame); using only broadcasts of earlier frames keeps
        lockstep runs identical on every transport.
        """
        pair = self.held.get(robot)
        if pair is None:
            return None
        prev, last = pair
        if last.frame < frame:
            return last
        return prev if prev is not None and prev.frame < frame else None

    def mark_lost(self, robot: int) -> None:
        """A neighbour's liveliness token went away: stop using its held state."""
        self.lost.add(robot)

    def step(self, frame: SensorFrame) -> Step:
        """Process one sensor frame; return the command and, if the trigger fired, a state.

        Notes
        -----
        Estimation fuses the frame with the filter's history; δ_ix, δ_iv follow eq. (11)
        from the fresh own estimate and the neighbours' held states; u_i is eq. (11) with
        τ = the age of the sample (0 in lockstep); the trigger is evaluated every frame.
        """
        sc = self.scenario
        t = frame.t
        if self._t is not None:
            self.ekf.predict(self._u, t - self._t)
        self._t = t
        offs = module_offsets(frame.heading, sc.uwb.baseline_m)
        if frame.anchor_ranges and len(self.anchors):
            idx = np.array([(r.module, r.anchor) for r in frame.anchor_ranges], dtype=np.int64)
            valid = idx[:, 1] < len(self.anchors)
            idx = idx[valid]
            rng = np.array([r.range_m for r in frame.anchor_ranges])[valid]
            self.ekf.update(self.anchors[idx[:, 1]], rng, offs[idx[:, 0]], np.asarray(frame.odom_v))
        else:
            self.ekf.update(
                np.zeros((0, 2)), np.zeros(0), np.zeros((0, 2)), np.asarray(frame.odom_v)
            )

        ref = formation_reference(sc, self.robot, t)
        x_bar = self.ekf.position - ref.position
        v_bar = self.ekf.velocity - ref.velocity

        nb = self._neighbours(frame)
        if nb:
            xs = np.array([st.x_bar for _, st in nb], dtype=np.float64)
            vs = np.array([st.v_bar for _, st in nb], dtype=np.float64)
            w = np.full(len(nb), sc.control.neighbour_weight)
        else:
            xs = vs = np.zeros((0, 2))
            w = np.zeros(0)
        dx, dv = consensus_errors(x_bar, v_bar, xs, vs, w, sc.control.pinning)
        ctl = sc.control
        if self.ekf.initialised:
            u = formation_input(dx, dv, ctl.k1, ctl.k2, ref.acceleration, sc.dynamics.max_accel)
        else:
            u = np.zeros(2)  # no fix yet: hold still rather than steer on nothing
        self._u = u

        broadcast = None
        if self.ekf.initialised:
            firing = self.trigger.decide(
                TriggerInput(
                    t=t,
                    delta_x=dx,
                    delta_v=dv,
                    state_x=x_bar,
                    state_v=v_bar,
                    sigma_x=self.ekf.sigma_position,
                    sigma_v=self.ekf.sigma_velocity,
                )
            )
            if firing is not None:
                self.seq += 1
                broadcast = StateBroadcast(
                    robot=self.robot,
                    seq=self.seq,
                    frame=frame.frame,
                    t=t,
                    x_bar=(float(x_bar[0]), float(x_bar[1])),
                    v_bar=(float(v_bar[0]), float(v_bar[1])),
                    sigma_x=self.ekf.sigma_position,
                    mode=self.mode,
                    reason=firing.reason,
                )
        command = Command(self.robot, frame.frame, (float(u[0]), float(u[1])), self.seq)
        return Step(command, broadcast, x_bar)

    def _neighbours(self, frame: SensorFrame) -> list[tuple[int, StateBroadcast]]:
        """N_i(t): robots ranged this frame within comm range, alive, with a held state.

        Notes
        -----
        The time-varying neighbour set of eq. (11); the leader (robot 0) follows only its
        reference (a_0j = 0).
        """
        if self.robot == 0:
            return []
        limit = self.scenario.control.comm_range_m
        ranged = sorted({r.peer for r in frame.robot_ranges if r.range_m <= limit} - self.lost)
        held = [(j, self.held_state(j, frame.frame)) for j in ranged]
        return [(j, st) for j, st in held if st is not None]

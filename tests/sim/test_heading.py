"""dynamics.heading_mode = "face_leader": followers keep the leader broadside."""

from __future__ import annotations

import math

import numpy as np

from protocol.paths import formation_reference
from protocol.scenario import load_scenario
from sim.world import World


def test_followers_face_the_leaders_slot_and_hold_it() -> None:
    sc = load_scenario("circle")
    assert sc.dynamics.heading_mode == "face_leader"
    w = World(sc, np.random.default_rng(0))
    ref = [formation_reference(sc, i, 0.0).position for i in range(sc.robots)]
    assert w.heading[0] == sc.dynamics.initial_heading_rad
    for i in range(1, sc.robots):
        gap = ref[0] - ref[i]
        assert math.isclose(float(w.heading[i]), math.atan2(gap[1], gap[0]), abs_tol=1e-12)
    start = w.heading.copy()
    for _ in range(50):
        w.step(np.full((sc.robots, 2), 0.3), sc.period_s)
    turned = (w.heading - start + np.pi) % (2 * np.pi) - np.pi
    assert np.abs(turned).max() < 0.05  # held while translating
    hold = sc.with_overrides(dynamics={"heading_mode": "hold"})
    assert np.all(World(hold, np.random.default_rng(0)).heading == 0.0)

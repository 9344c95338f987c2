"""Large swarms: hosting groups and the neighbour-limited topology `swarm run` applies."""

import os

import pytest

from protocol.scenario import load_scenario, resize
from swarm.launcher import LARGE_NEIGHBOURS, agent_groups, fit_to_size, hosts_per_process


def test_hosting_is_one_process_each_up_to_32_then_about_16_processes() -> None:
    assert hosts_per_process(30) == 1 and hosts_per_process(32) == 1
    assert hosts_per_process(100) == 7 and hosts_per_process(1000) == 63
    assert hosts_per_process(100, 10) == 10
    groups = agent_groups(10, 4)
    assert groups == [[0, 1, 2, 3], [4, 5, 6, 7], [8, 9]]


def test_large_swarms_get_k_nearest_a_short_range_and_anchors_in_reach() -> None:
    small = resize(load_scenario("circle"), 30)
    assert fit_to_size(small) is small
    big = fit_to_size(resize(load_scenario("circle"), 1000))
    assert big.control.max_neighbours == LARGE_NEIGHBOURS
    assert big.uwb.max_range_m == big.control.comm_range_m == 4.0
    # Every formation slot along the whole circle has three anchors within UWB range (with
    # a module's half baseline to spare): enough for the estimator's first fix.
    import numpy as np

    anchors = np.array(big.arena.anchors)
    offsets = np.array(big.formation.offsets)
    for a in np.linspace(0, 2 * np.pi, 12):
        centre = np.array(big.path.center) + big.path.radius * np.array([np.cos(a), np.sin(a)])
        d = np.linalg.norm((centre + offsets)[:, None, :] - anchors[None], axis=2)
        third = np.sort(d, axis=1)[:, 2]
        assert third.max() <= big.uwb.max_range_m - big.uwb.baseline_m / 2
    kept = fit_to_size(big)
    assert kept is big  # a scenario that sets max_neighbours is left alone


@pytest.mark.asyncio
async def test_the_launcher_starts_its_children_below_its_own_cpu_priority() -> None:
    # The router and the tap run in the launcher: with every core busy they must still be
    # scheduled within the transport lease (1,000 robots on 2 cores lost links otherwise).
    from swarm.launcher import CHILD_NICE, _spawn

    probe = "import os; from protocol.runtime import yield_cpu; yield_cpu(); exit(os.nice(0))"
    child = await _spawn("probe", "-c", probe)
    assert await child.proc.wait() == min(os.nice(0) + CHILD_NICE, 19)

"""tools/launcher.py: how fleet up spreads agents over processes and places them on CPUs."""

import pytest

from fleetform.tools.harness import cpus_arg
from fleetform.tools.launcher import (
    AGENTS_PER_HOST,
    Placement,
    endpoint_port,
    host_groups,
    placement,
)


def test_one_host_is_placed_with_simd_on_the_first_cpu_and_observers_on_the_rest():
    assert placement([[0, 1, 2]], {0, 1}) == Placement([{0}], {0}, {1})
    # the CPUs this process may use, not the machine's
    assert placement([[0, 1, 2]], {2, 3, 5}) == Placement([{2}], {2}, {3, 5})


def test_several_hosts_run_one_per_cpu_round_robin():
    assert placement([[0, 1], [2, 3], [4, 5]], {0, 1}) == Placement([{0}, {1}, {0}])


def test_processes_of_one_agent_run_round_robin_from_the_cpu_after_simds():
    # the first sensor simd puts (agent 0's) goes to another CPU than simd's
    assert placement([[0], [1], [2]], {0, 1}) == Placement([{1}, {0}, {1}], {0})
    assert placement([[0], [1], [2]], {2, 3, 5}) == Placement([{3}, {5}, {2}], {2})


@pytest.mark.parametrize("groups, cpus, mode", [
    ([[0], [1], [2]], {0}, "auto"),  # one process per agent, one CPU
    ([[0], [1], [2]], {0, 1}, "none"),
    ([[0, 1], [2]], {0, 1}, "auto"),  # a mix of hosts and lone agents: not measured
    ([[0, 1, 2]], {0}, "auto"),  # one CPU: nothing to separate
    ([[0, 1], [2, 3]], {0}, "auto"),
    ([[0, 1, 2]], {0, 1}, "none"),  # asked not to
])
def test_not_placed(groups, cpus, mode):
    assert placement(groups, cpus, mode) == Placement([None] * len(groups))


def test_simulated_hosts_are_not_placed():
    assert placement([], {0, 1}) == Placement([])


def test_the_default_grouping_puts_a_small_fleet_in_one_host():
    assert len(host_groups(AGENTS_PER_HOST, cores=2)) == 1
    assert len(host_groups(AGENTS_PER_HOST + 1, cores=2)) == 2


def test_cpus_arg():
    assert cpus_arg({1, 0}) == ["--cpus", "0,1"]
    assert cpus_arg(None) == []


def test_the_meeting_point_is_an_address_of_this_host():
    assert endpoint_port("tcp/127.0.0.1:7447") == ("127.0.0.1", 7447)
    # the fleet's router listens there: never on every interface
    with pytest.raises(ValueError, match="will not listen on every interface"):
        endpoint_port("tcp/0.0.0.0:7447")


def test_a_stopped_flight_says_whether_its_recording_is_whole(tmp_path):
    from fleetform.tools.launcher import stopped_line

    assert stopped_line(None, None, tmp_path).endswith("every process of the fleet stopped")
    whole = stopped_line("run.mcap", 0, tmp_path)
    assert "run.mcap holds the flight up to the stop" in whole and "fleet report" in whole
    cut = stopped_line("run.mcap", -9, tmp_path)
    assert "status -9" in cut and "may end early" in cut and "fleet mcap recover" in cut
    assert "\n" not in whole + cut

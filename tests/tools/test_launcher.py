"""tools/launcher.py: how fleet up spreads agents over processes and places them on CPUs."""

import pytest

from fleetform.tools.launcher import AGENTS_PER_HOST, cpus_arg, host_groups, placement


def test_one_host_is_placed_on_the_first_cpu_and_observers_on_the_rest():
    assert placement(1, {0, 1}) == ({0}, {1})
    assert placement(1, {2, 3, 5}) == ({2}, {3, 5})  # the CPUs this process may use


@pytest.mark.parametrize("processes, cpus, mode", [
    (2, {0, 1}, "auto"),  # several hosts step in parallel: every core for them
    (3, {0, 1}, "auto"),  # one process per agent
    (1, {0}, "auto"),  # one CPU: nothing to separate
    (1, {0, 1}, "none"),  # asked not to
    (0, {0, 1}, "auto"),  # --hosts: simulated hosts are not placed
])
def test_not_placed(processes, cpus, mode):
    assert placement(processes, cpus, mode) == (None, None)


def test_the_default_grouping_puts_a_small_fleet_in_one_host():
    assert len(host_groups(AGENTS_PER_HOST, cores=2)) == 1
    assert len(host_groups(AGENTS_PER_HOST + 1, cores=2)) == 2


def test_cpus_arg():
    assert cpus_arg({1, 0}) == ["--cpus", "0,1"]
    assert cpus_arg(None) == []

"""scenarios/scenario.py: a scenario's timeline is refused in one line when the agents would
refuse any of its messages (before, such a fleet waited 30 s for a confirmation that never
came)."""

import pytest

from fleetform.scenarios.scenario import (
    ScenarioError,
    after_the_end,
    builtin_names,
    load,
    timeline,
)

FIRST = 'name = "s"\nduration = 5\n[[events]]\nt = 0\ntopology = "L1"\nformation = "hline"\n'


def scenario(tmp_path, text):
    f = tmp_path / "s.toml"
    f.write_text(FIRST + text)
    return load(str(f))


@pytest.mark.parametrize("text, why", [
    ("altitude = -1\n", "event at t=0: the agents would refuse its formation: Expected "
                        "`float` >= 0.0 - at `$.altitude`"),
    ("altitude = 1\n[[events]]\nt = 2\naltitude = 2000\n",
     "event at t=2: the agents would refuse its formation"),
    ('altitude = 1\nreference = {kind = "circle", radius = "big"}\n',
     "reference circle: radius must be a finite number, got 'big'"),
    ('altitude = 1\nreference = {kind = "hold", x = nan}\n',
     "reference hold: x must be a finite number"),
    ('altitude = 1\nfaults = [{link = "state", dst = 7, loss = 0.5}]\n',
     "fault rule matches no link: receiving agent 7 is not in the fleet"),
])
def test_what_the_agents_would_refuse_is_refused_at_load(tmp_path, text, why):
    sc = scenario(tmp_path, text)
    with pytest.raises(ScenarioError) as exc:
        timeline(sc, 3)
    assert why in str(exc.value) and "\n" not in str(exc.value)


def test_a_sound_scenario_gives_its_messages(tmp_path):
    msgs = timeline(scenario(tmp_path, 'altitude = 1\nreference = {kind = "circle"}\n'), 3)
    assert [type(m).__name__ for m in msgs] == ["Topology", "Formation", "Reference"]
    assert [m.version for m in msgs] == [1, 2, 3]
    assert builtin_names() == ["paper", "ring", "swarm"]
    assert all(timeline(load(name), 3 if name == "paper" else 6) for name in builtin_names())


def test_the_changes_a_shortened_flight_never_reaches_are_named():
    """The paper's switches at 15 and 25 s: a flight of 20 s never reaches the second, one of
    the scenario's own 45 s reaches both, and a scenario published at t0 counts from it."""
    msgs = timeline(load("paper"), 3)
    assert {m.t_apply for m in after_the_end(msgs, 20.0)} == {25.0}
    assert after_the_end(msgs, 45.0) == []
    assert {m.t_apply for m in after_the_end(timeline(load("paper"), 3, t0=100.0), 20.0,
                                             t0=100.0)} == {125.0}


def test_a_size_the_scenario_does_not_fly_names_those_that_fly_any():
    with pytest.raises(ScenarioError) as exc:
        load("paper").n_agents(100)
    assert str(exc.value) == ("scenario 'paper' is for 3 agents, not 100 (any size: "
                              "--scenario ring or swarm)")
    assert load("swarm").n_agents(100) == 100


@pytest.mark.parametrize("text, where", [
    ("duration = nan\n", "$.duration"),
    ("duration = 10\ncontrol_hz = inf\n", "$.control_hz"),
    ("duration = 10\nphysics_hz = -5.0\n", "$.physics_hz"),
    ("duration = 10\n[fleet]\narea = nan\n", "$.fleet.area"),
    ("duration = 10\n[fleet]\nseed = -2\n", "$.fleet.seed"),
    ("duration = 10\n[fleet]\nn = 0\n", "$.fleet.n"),
    ('duration = 10\n[fleet]\nspawn = {"0" = [nan, 0.0]}\n', "$.fleet.spawn"),
    ('duration = 10\n[[events]]\nt = nan\nformation = "hline"\n', "$.events[0].t"),
])
def test_values_no_message_checks_are_refused_at_load(tmp_path, text, where):
    """What only simd or the launcher would use (rates, spawn, times) is bounded in the
    file's own terms: before, `duration = nan` started a fleet whose simd then stopped
    ("simd exited with status 2"), `area = nan` ended in an OverflowError."""
    f = tmp_path / "bad.toml"
    f.write_text('name = "bad"\n' + text)
    with pytest.raises(ScenarioError) as exc:
        load(str(f))
    assert where in str(exc.value) and "\n" not in str(exc.value)


def test_a_physics_rate_below_the_control_rate_is_refused_at_load(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text('name = "bad"\nduration = 10\ncontrol_hz = 200\nphysics_hz = 100\n')
    with pytest.raises(ScenarioError, match="physics_hz must be >= control_hz"):
        load(str(f))

"""The phase table shared by `fleet report` and the `fleet up` summary."""

import numpy as np

from fleetform.bus.messages import Formation, State, Topology
from fleetform.tools.analysis import phase_rows, phase_table, series, settled_after
from fleetform.tools.mcapio import Run


def test_settled_is_when_it_stays_below_not_when_it_first_dips():
    t = np.arange(6.0)
    err = np.array([0.5, 0.005, 0.2, 0.008, 0.004, 0.003])
    assert settled_after(t, err, 0.01, 0.0) == 3.0
    assert settled_after(t, err, 0.001, 0.0) is None
    assert settled_after(t, np.full(6, 0.001), 0.01, 0.0) == 0.0


def synthetic_run(ticks=1000, hz=100.0):
    """Two agents closing on a 1 m line: the error halves every second."""
    run = Run()
    run.topologies.append(Topology(seq=1, t=0, stamp=0, version=1, name="L1", n=2,
                                   edges=[(1, 0), (0, 1)], pinned={0: 1.0}))
    run.formations.append(Formation(seq=1, t=0, stamp=0, version=2, name="line",
                                    offsets={0: (0.0, 0.0), 1: (1.0, 0.0)}, altitude=1.0))
    for k in range(ticks):
        gap = 1.0 + 0.4 * 0.5 ** (k / hz)
        row = {}
        for i, x in ((0, 0.0), (1, gap)):
            row[i] = State(seq=k + 1, t=k / hz, stamp=0, id=i, tick=k, pos=(x, 0.0, 1.0),
                           vel=(0, 0, 0), acc=(0, 0, 0), att=(0.1, 0.0, 0.0),
                           topology_version=1, formation_version=2, target=(x, 0.0))
        run.states[k] = row
    return run


def test_phase_rows_figures():
    _, err, _, rows = phase_rows(synthetic_run(), names=["closing"])
    (r,) = rows
    assert r["phase"] == "closing" and r["start"] == 0.0
    # error = RMS distance about the centroid = (gap - 1) / 2
    assert np.isclose(err[0], 0.2) and np.isclose(r["end_error"], 0.2 * 0.5 ** 9.99)
    assert 2.0 < r["settle_5cm"] < 2.1  # 0.2 * 0.5^t < 0.05 from t = 2 s
    assert 4.3 < r["settle_1cm"] < 4.4
    assert r["steady_max"] <= 0.2 * 0.5 ** 5 + 1e-12  # the steady window is the last 5 s
    assert np.isclose(r["max_tilt_deg"], np.degrees(0.1))


def test_the_table_shows_every_row():
    from rich.console import Console
    _, _, _, rows = phase_rows(synthetic_run(), names=["closing"])
    con = Console(width=200, record=True, file=open("/dev/null", "w"))  # noqa: SIM115
    con.print(phase_table(rows, "t"))
    text = con.export_text()
    assert "closing" in text and "settled < 1 cm" in text and "4.3 s" in text


def test_a_phase_recorded_from_later_than_its_start_settles_at_most_by_its_first_state():
    """A later part of a split recording (or a recorder started late) holds a phase from
    its middle: settled by its first state means settled at most then, and says so."""
    from rich.console import Console
    run = synthetic_run()
    run.states = {k: row for k, row in run.states.items() if k >= 300}  # from t = 3 s
    _, _, _, (r,) = phase_rows(run, names=["closing"])
    assert r["start"] == 0.0 and r["data_from"] == 3.0
    # 0.2 * 0.5^3 = 0.025: below 5 cm from the first state on, so "at most 3 s"
    assert r["settle_5cm"] == 3.0 and r["settle_5cm_at_most"]
    # below 1 cm from t = 4.32 s, seen in the data: exact
    assert 4.3 < r["settle_1cm"] < 4.4 and not r["settle_1cm_at_most"]
    con = Console(width=200, record=True, file=open("/dev/null", "w"))  # noqa: SIM115
    con.print(phase_table([r], "t"))
    text = con.export_text()
    assert "0.0 s (data 3.0 s)" in text and "<= 3.0 s" in text and "<= 4.3" not in text
    # recorded from its start: no such marks
    _, _, _, (whole,) = phase_rows(synthetic_run(), names=["closing"])
    assert not whole["settle_5cm_at_most"] and not whole["settle_1cm_at_most"]


def test_a_run_without_states_is_an_empty_series():
    """A flight shorter than a control tick records no state: no rows, not a crash."""
    s = series(Run())
    assert s.ticks == [] and s.t.shape == (0,) and s.pos.shape == (0, 0, 3)

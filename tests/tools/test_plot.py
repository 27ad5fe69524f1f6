"""tools/plot.py: the figure of a recording names each agent of a small fleet in a legend,
and none of a large one (a hundred names covered the trajectories)."""

import matplotlib
import pytest

from fleetform.bus.messages import State, encode
from fleetform.tools.analysis import phase_rows
from fleetform.tools.mcapio import load_run
from fleetform.tools.plot import NAMED_AGENTS, figure, plot
from fleetform.tools.recorder import McapSink

matplotlib.use("Agg")


def recording(path, n, ticks=50):
    with open(path, "wb") as f:
        sink = McapSink(f, {"scenario": "test"})
        for tick in range(ticks):
            for i in range(n):
                st = State(seq=tick + 1, t=tick / 100, stamp=10**18 + tick * 10**7, id=i,
                           tick=tick, pos=(float(i), tick / 100, 1.0), vel=(0.0, 0.0, 0.0),
                           acc=(0.0, 0.0, 0.0), att=(0.0, 0.0, 0.0), topology_version=1,
                           formation_version=2)
                sink.write(f"fleet/{i}/state", encode(st), 10**18 + tick * 10**7)
        sink.finish()
    return path


@pytest.mark.parametrize("n, named", [(3, True), (NAMED_AGENTS, True), (40, False)])
def test_a_legend_names_the_agents_of_a_small_fleet_only(tmp_path, n, named):
    run = load_run(recording(tmp_path / "run.mcap", n))
    s, err, lead, _ = phase_rows(run)
    fig = figure(run, s, err, lead)
    legend = fig.axes[0].get_legend()
    assert (legend is not None) == named
    if named:
        assert [t.get_text() for t in legend.get_texts()] == [f"agent {i}" for i in range(n)]
    else:
        assert fig.axes[0].get_title().startswith(f"trajectories of {n} agents")


def test_plot_writes_the_figure(tmp_path):
    out = tmp_path / "fig.png"
    info = plot(str(recording(tmp_path / "run.mcap", 3)), str(out))
    assert out.stat().st_size > 10_000 and info["ticks"] == 50

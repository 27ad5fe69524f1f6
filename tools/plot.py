"""``fleet plot``: the paper's figures 1 and 3 from a recording: xy trajectories with the
formation reached at the end of each phase, formation error against time (log scale) with
phase changes marked, and the leader's tracking error."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

import numpy as np

from fleetform.tools.analysis import Series, leader_errors, phase_rows, phases
from fleetform.tools.mcapio import Run, load_run_shown

if TYPE_CHECKING:
    from matplotlib.figure import Figure

NAMED_AGENTS = 12  # up to this many, each agent is named in a legend


def plot(path: str, out: str) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run = load_run_shown(path)
    s, err, lead, rows = phase_rows(run)
    if len(s.t) == 0:
        raise ValueError(f"{path} holds no agent states to plot")
    fig = figure(run, s, err, lead)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return {"ticks": len(s.t), "phases": rows, "final_error": float(err[-1]),
            "leader_error_final": float(leader_errors(s, run.topologies)[-1])}


def figure(run: Run, s: Series, err: np.ndarray, lead: np.ndarray) -> Figure:
    """The three panels of a run with agent states, from its ``phase_rows``."""
    import matplotlib.pyplot as plt

    fig, (ax_xy, ax_err, ax_lead) = plt.subplots(1, 3, figsize=(16, 5))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    few = len(s.ids) <= NAMED_AGENTS
    for n, i in enumerate(s.ids):
        c = colours[n % len(colours)]
        ax_xy.plot(s.pos[:, n, 0], s.pos[:, n, 1], color=c, lw=0.8 if few else 0.4,
                   label=f"agent {i}")
        ax_xy.plot(*s.pos[0, n, :2], "o", color=c, mfc="none", ms=6 if few else 2)
    end = float(s.t[-1]) + 1e-9
    for ph in phases(run, end):
        k = max(int(np.searchsorted(s.t, ph.end - 1e-9)) - 1, 0)
        pts = s.pos[k, :, :2]
        if few:  # the shape the agents close, in id order: a zigzag across a large fleet
            ring = np.vstack([pts, pts[:1]])
            ax_xy.plot(ring[:, 0], ring[:, 1], "k--", lw=0.8)
        ax_xy.plot(pts[:, 0], pts[:, 1], "ks", ms=4 if few else 2)
        ax_err.axvline(ph.start, color="grey", lw=0.6, ls=":")
        ax_lead.axvline(ph.start, color="grey", lw=0.6, ls=":")
        ax_err.annotate(ph.name, (ph.start, 1.0), rotation=90, fontsize=7, va="top",
                        xycoords=("data", "axes fraction"))
    ax_xy.set(xlabel="x [m]", ylabel="y [m]",
              title="trajectories (squares: end of each phase)" if few else
              f"trajectories of {len(s.ids)} agents (squares: end of each phase)")
    ax_xy.set_aspect("equal", adjustable="datalim")
    if few:  # past a dozen names the legend covers the plot
        ax_xy.legend(fontsize=8)
    ax_err.semilogy(s.t, np.maximum(err, 1e-6))
    ax_err.set(xlabel="t [s]", ylabel="formation error [m] (RMS about centroid)",
               title="formation error")
    ax_lead.plot(s.t, lead)
    ax_lead.set(xlabel="t [s]", ylabel="|p - (r + delta)| [m]",
                title="leader (pinned agents) tracking error")
    for ax in (ax_err, ax_lead):
        ax.grid(True, which="both", lw=0.3)
    fig.tight_layout()
    return fig


def add_parser(sub: argparse._SubParsersAction) -> None:
    pl = sub.add_parser("plot", help="figures from a recording (like the paper's 1 and 3)",
                        description="Trajectories with the formation at the end of each phase, "
                                    "formation error against time, leader tracking.")
    pl.add_argument("file", metavar="FILE.mcap")
    pl.add_argument("-o", "--output", required=True, metavar="FIG.png")
    pl.set_defaults(func=run_plot)


def run_plot(args: argparse.Namespace) -> int:
    info = plot(args.file, args.output)
    print(f"wrote {args.output}: {info['ticks']} ticks, {len(info['phases'])} phases, final "
          f"formation error {info['final_error'] * 100:.3f} cm")
    return 0

"""Numbers about a flown run, computed from its messages (a recording or a live log):
phases, formation error, leader tracking, tilt and per-link statistics. Pure functions."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from fleetform.bus.messages import Formation, State, Topology
from fleetform.scenarios.book import active_at
from fleetform.tools.mcapio import Run
from fleetform.topology.formations import formation_error, pairwise_errors

if TYPE_CHECKING:
    from rich.console import Console
    from rich.table import Table

TABLE_WIDTH = 110  # columns the phase table needs, its nine columns unsqueezed


@dataclass
class Series:
    ticks: list[int]
    t: np.ndarray  # (T,)
    pos: np.ndarray  # (T, N, 3)
    att: np.ndarray  # (T, N, 3)
    ids: list[int]
    rows: list[dict[int, State]]


def series(run: Run) -> Series:
    """The ticks where every agent reported a state."""
    ids = run.ids
    ticks = sorted(k for k, row in run.states.items() if all(i in row for i in ids))
    rows = [run.states[k] for k in ticks]
    if not ids:  # a run that recorded no state (shorter than a tick)
        rows, ticks = [], []
    t = np.array([rows[k][ids[0]].t for k in range(len(rows))], dtype=float)
    pos = np.array([[row[i].pos for i in ids] for row in rows], dtype=float).reshape(
        len(rows), len(ids), 3)
    att = np.array([[row[i].att for i in ids] for row in rows], dtype=float).reshape(
        len(rows), len(ids), 3)
    return Series(ticks, t, pos, att, ids, rows)


def under_formations(t: np.ndarray, ids: list[int], formations: list[Formation]
                     ) -> list[tuple[np.ndarray, list[int]]]:
    """(the offsets of ``ids``, the indices of the times it was in force) per formation in
    force at some time of ``t`` with a place for every one of ``ids``."""
    under: dict[int, tuple[Formation, list[int]]] = {}
    for k, tk in enumerate(t):
        f = active_at(formations, tk)
        if f is not None and all(i in f.offsets for i in ids):
            under.setdefault(id(f), (f, []))[1].append(k)
    return [(np.array([f.offsets[i] for i in ids]), ks) for f, ks in under.values()]


def formation_errors(t: np.ndarray, pos: np.ndarray, ids: list[int],
                     formations: list[Formation]) -> np.ndarray:
    """Formation error at each time under the formation in force then (NaN before one)."""
    err = np.full(len(t), np.nan)
    for offsets, ks in under_formations(t, ids, formations):
        for k in ks:
            err[k] = formation_error(pos[k], offsets)
    return err


def pairwise_errors_at(t: np.ndarray, pos: np.ndarray, ids: list[int],
                       formations: list[Formation]) -> np.ndarray:
    """pairwise_error at each time under the formation in force then (NaN before one),
    the times of one formation in one batch."""
    err = np.full(len(t), np.nan)
    for offsets, ks in under_formations(t, ids, formations):
        err[ks] = pairwise_errors(pos[ks], offsets)
    return err


def leader_errors(s: Series, topologies: list[Topology]) -> np.ndarray:
    """|p - target| of the pinned agents (mean over them), per tick."""
    out = np.full(len(s.t), np.nan)
    for k, row in enumerate(s.rows):
        topo = active_at(topologies, s.t[k])
        if topo is None or not topo.pinned:
            continue
        errs = [math.dist(row[i].pos[:2], row[i].target) for i in topo.pinned if i in row]
        if errs:
            out[k] = float(np.mean(errs))
    return out


def tilt(att: np.ndarray) -> np.ndarray:
    """Angle between body z and vertical, per tick and agent: acos(cos ph cos th)."""
    return np.arccos(np.clip(np.cos(att[..., 0]) * np.cos(att[..., 1]), -1.0, 1.0))


@dataclass
class Phase:
    start: float
    end: float
    name: str


def phases(run: Run, end: float, names: list[str] | None = None) -> list[Phase]:
    """A phase starts at every distinct t_apply of a formation, topology or reference; it is
    named by ``names`` (a scenario's phase names) or by what is in force."""
    msgs = [*run.formations, *run.topologies, *run.references]
    starts = sorted({round(m.t_apply, 6) for m in msgs if m.t_apply <= end})
    out = []
    for k, t0 in enumerate(starts):
        t1 = starts[k + 1] if k + 1 < len(starts) else end
        if names and k < len(names):
            name = names[k]
        else:
            f, g = active_at(run.formations, t0), active_at(run.topologies, t0)
            r = active_at(run.references, t0)
            name = " / ".join(x for x in (f.name if f else "", g.name if g else "",
                                          r.kind if r else "") if x)
        out.append(Phase(t0, t1, name))
    return out


def settled_after(t: np.ndarray, err: np.ndarray, bound: float, t0: float) -> float | None:
    """Time from t0 after which ``err`` stays below ``bound`` to the end (None: it never
    does, or not by the last sample)."""
    above = np.flatnonzero(~(err < bound))
    k = 0 if not above.size else int(above[-1]) + 1
    return float(t[k] - t0) if k < len(t) else None


STEADY = 5.0  # s: a phase's steady window is its last 5 s (its second half if shorter)
# s: a phase whose first state came this long after it began was not recorded from its start
# (a later part of a split recording, a recorder started late): settling by that first state
# is "at most" then, not "at"
LATE_DATA = 0.05
SETTLE_BOUNDS = (("settle_5cm", 0.05), ("settle_1cm", 0.01))  # m


def recorded_late(row: dict) -> bool:
    """Whether a phase row's data begins after the phase did (LATE_DATA)."""
    return row["data_from"] - row["start"] > LATE_DATA


def phase_rows(run: Run, names: list[str] | None = None
               ) -> tuple[Series, np.ndarray, np.ndarray, list[dict]]:
    """The phase table of a run (``fleet report`` and the ``fleet up`` summary): per phase,
    when the formation error (RMS about the centroid) settled below 5 cm and 1 cm, its RMS
    and maximum in the steady window, the largest pairwise distance error there
    (pairwise_error), its value at the phase end, the leader's tracking RMS
    in the steady window, and the largest tilt of any agent."""
    s = series(run)
    err = formation_errors(s.t, s.pos, s.ids, run.formations)
    lead = leader_errors(s, run.topologies)
    til = tilt(s.att)
    end = float(s.t[-1]) + 1e-9 if len(s.t) else 0.0
    rows = []
    for ph in phases(run, end, names):
        sel = (s.t >= ph.start) & (s.t < ph.end)
        if not sel.any():
            continue
        t, e = s.t[sel], err[sel]
        steady = t >= max(ph.end - STEADY, (ph.start + ph.end) / 2)
        ee = e[steady & np.isfinite(e)]
        at = np.flatnonzero(sel)[steady]  # only there: N^2 distances per instant
        pe = pairwise_errors_at(s.t[at], s.pos[at], s.ids, run.formations)
        pe = pe[np.isfinite(pe)]
        le = lead[sel][steady]
        le = le[np.isfinite(le)]
        row = {"phase": ph.name, "start": ph.start, "end": ph.end, "data_from": float(t[0])}
        first, late = float(t[0] - ph.start), recorded_late(row)
        for name, bound in SETTLE_BOUNDS:
            s_at = row[name] = settled_after(t, e, bound, ph.start)
            # settled by the first state of a phase recorded from later than its start
            row[f"{name}_at_most"] = late and s_at is not None and s_at <= first
        rows.append({
            **row,
            "steady_rms": float(np.sqrt(np.mean(ee ** 2))) if ee.size else None,
            "steady_max": float(ee.max()) if ee.size else None,
            "steady_pairwise_max": float(pe.max()) if pe.size else None,
            "end_error": float(e[-1]) if np.isfinite(e[-1]) else None,
            "leader_rms": float(np.sqrt(np.mean(le ** 2))) if le.size else None,
            "max_tilt_deg": float(np.degrees(til[sel].max())),
        })
    return s, err, lead, rows


def fmt_value(v: float | None, unit: str = "", scale: float = 1.0, digits: int = 2) -> str:
    return "-" if v is None else f"{v * scale:.{digits}f}{unit}"


def fmt_cm(v: float | None) -> str:
    """Metres as centimetres, three significant decimals where they mean something."""
    if v is None:
        return "-"
    cm = v * 100
    return f"{cm:.3f} cm" if abs(cm) < 10 else f"{cm:.2f} cm" if abs(cm) < 100 else \
        f"{cm:.0f} cm"


def table_console() -> Console:
    """The Console the phase table is printed on (stdout): on a pipe or into a file, where
    rich assumes 80 columns and squeezed the headers into "settl…", at least TABLE_WIDTH
    wide."""
    from rich.console import Console

    console = Console()
    if not console.is_terminal:
        console.width = max(console.width, TABLE_WIDTH)
    return console


def phase_table(rows: list[dict], title: str) -> Table:
    """The phase table as a rich Table, the same in ``fleet report`` and ``fleet up``."""
    from rich.table import Table

    table = Table(title=title)
    for col in ("phase", "from", "settled < 5 cm", "settled < 1 cm", "steady RMS",
                "steady max", "at end", "leader RMS", "max tilt"):
        table.add_column(col, justify="left" if col == "phase" else "right")
    for r in rows:
        start = f"{r['start']:.1f} s" + (f" (data {r['data_from']:.1f} s)"
                                         if recorded_late(r) else "")
        settle = [("<= " if r[f"{k}_at_most"] else "") + fmt_value(r[k], " s", digits=1)
                  for k, _ in SETTLE_BOUNDS]
        table.add_row(r["phase"], start, *settle,
                      *(fmt_cm(r[k])
                        for k in ("steady_rms", "steady_max", "end_error", "leader_rms")),
                      f"{r['max_tilt_deg']:.1f} deg")
    return table


def link_rows(run: Run, s: Series) -> list[dict]:
    """Per directed link j -> i of any topology flown: ticks i used j's data, ticks it had
    none to use, states lost on the link (the link layer's count, from i's state), and the
    age of the data used. ``s``: the run's ``series`` (``phase_rows`` gives it; building it
    is seconds at 100 agents)."""
    used: dict[tuple[int, int], list[float]] = {}
    unused: dict[tuple[int, int], int] = {}
    ticks: dict[tuple[int, int], int] = {}
    for k, row in enumerate(s.rows):
        topo = active_at(run.topologies, s.t[k])
        if topo is None:
            continue
        for j, i in topo.edges:
            st = row.get(i)
            if st is None or st.mode in ("waiting", "landed"):
                continue
            ticks[(j, i)] = ticks.get((j, i), 0) + 1
            u = st.neighbours.get(j)
            if u is None:
                unused[(j, i)] = unused.get((j, i), 0) + 1
            else:
                used.setdefault((j, i), []).append(u.age)
    last = s.rows[-1] if s.rows else {}
    out = []
    for link in sorted(ticks, key=lambda e: (e[1], e[0])):
        j, i = link
        ages = np.array(used.get(link, []))
        lost = last[i].lost.get(j, 0) if i in last else 0
        out.append({"link": f"{j}->{i}", "ticks": ticks[link], "used": len(ages),
                    "unused": unused.get(link, 0), "lost": lost,
                    "loss_rate": lost / max(ticks[link], 1),
                    "age_p50_ms": float(np.percentile(ages, 50) * 1e3) if len(ages) else None,
                    "age_p99_ms": float(np.percentile(ages, 99) * 1e3) if len(ages) else None})
    return out

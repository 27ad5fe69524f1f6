"""``fleet report``: per phase of a recording, the phase table (tools/analysis.py: when the
formation error settled below 5 cm and 1 cm, steady RMS and maximum, leader tracking, max
tilt); per link, data used, lost and its age. A rich table or JSON."""

from __future__ import annotations

import argparse
import json

import msgspec
from rich.table import Table

from fleetform.tools.analysis import fmt_value, link_rows, phase_rows, phase_table, table_console
from fleetform.tools.mcapio import load_run_shown, metadata

LINKS_SHOWN = 24  # links in the table of a large fleet: the worst, and a line for the rest


def worst_links(links: list[dict], k: int = LINKS_SHOWN) -> tuple[list[dict], list[dict]]:
    """(the ``k`` worst links, in the table's order; the rest): worst by share of states
    lost, then ticks with no data to use, then age p99."""
    if len(links) <= k:
        return links, []

    def badness(r: dict) -> tuple:
        p99 = r["age_p99_ms"]  # None: no data used at all
        return (r["loss_rate"], r["unused"], float("inf") if p99 is None else p99)
    ranked = sorted(range(len(links)), key=lambda n: badness(links[n]), reverse=True)
    return [links[n] for n in sorted(ranked[:k])], [links[n] for n in ranked[k:]]


def rest_summary(rest: list[dict]) -> str:
    """One line for the links a table leaves out: their worst loss and age p99."""
    loss = max(r["loss_rate"] for r in rest)
    ages = [r["age_p99_ms"] for r in rest if r["age_p99_ms"] is not None]
    age = f", age p99 at most {max(ages):.1f} ms" if ages else ""
    return (f"the other {len(rest)} links: loss at most {loss * 100:.1f} %{age} "
            f"(--all-links lists them)")


def add_parser(sub: argparse._SubParsersAction) -> None:
    rr = sub.add_parser("report", help="per-phase and per-link figures of a recording",
                        description="Per phase: when the formation error settled below 5 cm "
                                    "and 1 cm, its steady RMS and maximum, leader tracking "
                                    "and max tilt; per link: data used, lost, and its age.")
    rr.add_argument("file", metavar="FILE.mcap")
    rr.add_argument("--json", action="store_true", help="JSON instead of tables")
    rr.add_argument("--all-links", action="store_true",
                    help=f"every link in the table (default: past {LINKS_SHOWN}, the "
                         f"{LINKS_SHOWN} worst and a line for the rest; --json has all)")
    rr.set_defaults(func=run_report)


def report(path: str) -> dict:
    run = load_run_shown(path)
    s, _, _, rows = phase_rows(run)
    if len(s.t) == 0:
        raise ValueError(f"{path} holds no agent states to report on")
    return {"file": str(path), "agents": s.ids, "ticks": len(s.t),
            "duration": float(s.t[-1] - s.t[0]), "phases": rows, "links": link_rows(run, s),
            "faults": [{"version": f.version, "t_apply": f.t_apply,
                        "rules": [msgspec.structs.asdict(r) for r in f.rules]}
                       for f in run.faults],
            "messages": run.counts, "undecodable": run.undecodable,
            "foreign_states": run.foreign,
            "metadata": metadata(path).get("fleetform", {})}


def _rule(r: dict) -> str:
    who = f"{r['link']} {'*' if r['src'] is None else r['src']}->" \
          f"{'*' if r['dst'] is None else r['dst']}"
    parts = [f"{k}={r[k]}" for k in ("loss", "delay_ms", "jitter_ms", "duplicate", "burst_enter")
             if r.get(k)]
    if r.get("outages"):
        parts.append(f"outages={r['outages']}")
    return f"{who}: {', '.join(parts) or 'nothing'}"


def run_report(args: argparse.Namespace) -> int:
    rep = report(args.file)
    if args.json:
        print(json.dumps(rep, indent=2))
        return 0
    con = table_console()
    con.print(phase_table(rep["phases"], f"{args.file}: {len(rep['agents'])} agents, "
                                         f"{rep['duration']:.1f} s"))
    shown, rest = (rep["links"], []) if args.all_links else worst_links(rep["links"])
    lt = Table(title="links j -> i (data the controller of i used from j)" +
               (f": the {len(shown)} worst of {len(rep['links'])}" if rest else ""))
    for col in ("link", "ticks", "used", "none to use", "lost on link", "loss", "age p50",
                "age p99"):
        lt.add_column(col, justify="right")
    for r in shown:
        lt.add_row(r["link"], str(r["ticks"]), str(r["used"]), str(r["unused"]), str(r["lost"]),
                   f"{r['loss_rate'] * 100:.1f} %", fmt_value(r["age_p50_ms"], " ms", digits=1),
                   fmt_value(r["age_p99_ms"], " ms", digits=1))
    for f in rep["faults"]:
        con.print(f"faults v{f['version']} from t={f['t_apply']:.1f} s: "
                  + ("; ".join(_rule(r) for r in f["rules"]) or "cleared"))
    con.print(lt)
    if rest:
        con.print(rest_summary(rest))
    if rep["undecodable"]:
        con.print(f"undecodable payloads: {rep['undecodable']}")
    if rep["foreign_states"]:
        con.print(f"states on a key not their agent's (not used): {rep['foreign_states']}")
    return 0

"""``fleet sweep``: a grid of lockstep runs (delay x loss x seed), the formation error per
phase of each, as a table (CSV, JSON, a rich table) and a figure.

Each run is a ``fleet up --clock lockstep --record`` of its own, on its own free loopback
meeting port, several at once (``--jobs``, default one per core); its recording is analysed
with the same phase table as ``fleet report``. Lockstep is deterministic, so the same sweep
writes the same table: nothing in it depends on wall time.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.table import Table

from fleetform.bus.argtypes import nonneg, positive
from fleetform.control.contract import ControllerError, load_controller
from fleetform.scenarios.scenario import ScenarioError, load
from fleetform.tools.analysis import phase_rows, table_console
from fleetform.tools.harness import Supervisor, free_port, module_argv
from fleetform.tools.launcher import absolute_controller
from fleetform.tools.mcapio import load_run

COLUMNS = ["delay_ms", "loss", "seed", "phase", "steady_rms_cm", "steady_max_cm",
           "steady_pairwise_max_cm", "end_error_cm", "settle_1cm_s", "max_tilt_deg",
           "leader_rms_cm"]


@dataclass(frozen=True)
class Cell:
    """One run of the grid."""

    delay_ms: float
    loss: float
    seed: int

    @property
    def name(self) -> str:
        return f"d{self.delay_ms:g}_l{self.loss:g}_s{self.seed}"


def grid(delays: list[float], losses: list[float], seeds: int) -> list[Cell]:
    return [Cell(d, p, s) for d in delays for p in losses for s in range(seeds)]


def table_rows(cell: Cell, phases: list[dict]) -> list[dict]:
    """The table's rows for one run: one per phase, errors in cm (rounded to 1 um so the
    table reads well; lockstep makes them exact anyway)."""

    def cm(v: float | None) -> float | None:
        return None if v is None else round(v * 100.0, 4)

    def r(v: float | None, digits: int) -> float | None:
        return None if v is None else round(v, digits)

    return [{"delay_ms": cell.delay_ms, "loss": cell.loss, "seed": cell.seed,
             "phase": ph["phase"], "steady_rms_cm": cm(ph["steady_rms"]),
             "steady_max_cm": cm(ph["steady_max"]),
             "steady_pairwise_max_cm": cm(ph["steady_pairwise_max"]),
             "end_error_cm": cm(ph["end_error"]), "settle_1cm_s": r(ph["settle_1cm"], 2),
             "max_tilt_deg": r(ph["max_tilt_deg"], 2), "leader_rms_cm": cm(ph["leader_rms"])}
            for ph in phases]


def _floats(text: str) -> list[float]:
    try:
        vals = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"a comma-separated list of numbers, got {text!r}") \
            from None
    if not vals or any(not 0.0 <= v < 1e6 for v in vals):
        raise argparse.ArgumentTypeError(f"values >= 0, got {text!r}")
    return sorted(set(vals))


def _losses(text: str) -> list[float]:
    vals = _floats(text)
    if any(v > 1.0 for v in vals):
        raise argparse.ArgumentTypeError(f"a loss is a probability between 0 and 1: {text!r}")
    return vals


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "sweep", help="fly a grid of lockstep runs (delay x loss x seed) and tabulate them",
        description="Fly a scenario in lockstep once per cell of a grid of link delays, "
                    "losses (on every agent-to-agent link) and seeds (seed k: fault seed k, "
                    "spawn seed = the scenario's + k), several runs at once, each its own "
                    "fleet on its own loopback port. Writes DIR/sweep.csv, DIR/sweep.json "
                    "(one row per run and phase: formation error RMS and max in the "
                    "phase's steady window, largest pairwise distance error, error at the "
                    "phase end, settling time below 1 cm, largest tilt, leader tracking) and "
                    "DIR/sweep.png (error against delay, a line per loss, a panel per "
                    "phase). The same sweep writes the same table.",
        epilog="example: fleet sweep --scenario paper --delay 0,50,100,200 --loss 0,0.3,0.5 "
               "--seeds 3")
    p.add_argument("--scenario", default="paper", metavar="NAME|FILE",
                   help="shipped scenario name or a TOML file (default paper)")
    p.add_argument("--delay", type=_floats, default=[0.0, 50.0, 100.0], metavar="MS,...",
                   help="link delays to fly, ms (default 0,50,100)")
    p.add_argument("--loss", type=_losses, default=[0.0, 0.3], metavar="P,...",
                   help="link loss probabilities to fly (default 0,0.3)")
    p.add_argument("--jitter", type=nonneg, default=0.0, metavar="MS",
                   help="jitter added to every delay, ms (default 0)")
    p.add_argument("--seeds", type=int, default=1, metavar="K",
                   help="runs per cell, seeds 0..K-1 (default 1)")
    p.add_argument("--controller", default=None, metavar="MODULE:CLASS",
                   help="fly this controller (docs/controllers.md; default: the scenario's)")
    p.add_argument("--duration", type=positive, default=None,
                   help="sim seconds per run (default: the scenario's)")
    p.add_argument("-j", "--jobs", type=int, default=None,
                   help="runs at once (default: one per core)")
    p.add_argument("-o", "--output", default=None, metavar="DIR",
                   help="where the table and figure go (default sweep-<scenario>)")
    p.add_argument("--keep-runs", action="store_true",
                   help="keep each run's recording (DIR/runs/*.mcap) for fleet replay / report")
    p.add_argument("--run-timeout", type=positive, default=None, metavar="S",
                   help="wall seconds a run may take (default 60 + 5 x its duration)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run_sweep)


def _check(args: argparse.Namespace):
    if args.seeds < 1:
        raise ValueError(f"--seeds must be >= 1, got {args.seeds}")
    if args.jobs is not None and args.jobs < 1:
        raise ValueError(f"--jobs must be >= 1, got {args.jobs}")
    if args.duration is not None and not args.duration > 0:
        raise ValueError(f"--duration must be > 0, got {args.duration}")
    try:
        sc = load(args.scenario)
    except ScenarioError as exc:
        raise ValueError(str(exc)) from None
    if args.controller:
        args.controller = absolute_controller(args.controller)
        try:
            load_controller(args.controller)
        except ControllerError as exc:
            raise ValueError(str(exc)) from None
    return sc


def run_argv(args: argparse.Namespace, sc_seed: int, cell: Cell, out: Path) -> list[str]:
    argv = ["up", "--clock", "lockstep", "-q", "--scenario", args.scenario,
            "--meeting", f"tcp/127.0.0.1:{free_port()}", "--record", str(out),
            "--overwrite",
            "--delay", str(cell.delay_ms), "--loss", str(cell.loss), "--jitter",
            str(args.jitter), "--fault-seed", str(cell.seed), "--seed", str(sc_seed + cell.seed),
            "--log-dir", str(out.parent / f"{cell.name}.logs")]
    if args.duration is not None:
        argv += ["--duration", str(args.duration)]
    if args.controller:
        argv += ["--controller", args.controller]
    return module_argv("tools.cli", *argv)


def run_sweep(args: argparse.Namespace) -> int:
    sc = _check(args)
    console = Console(stderr=True)
    out_dir = Path(args.output or f"sweep-{sc.name}")
    runs_dir = out_dir / "runs"
    runs_dir.mkdir(parents=True, exist_ok=True)
    cells = grid(args.delay, args.loss, args.seeds)
    jobs = args.jobs or os.cpu_count() or 1
    duration = args.duration or sc.duration
    timeout = args.run_timeout or 60.0 + 5.0 * duration
    results: dict[Cell, list[dict]] = {}
    failed: list[tuple[Cell, str]] = []
    todo = list(cells)
    running: dict[Cell, float] = {}
    progress = Progress(TextColumn("[bold]sweep[/] {task.description}"), BarColumn(),
                        MofNCompleteColumn(), TimeElapsedColumn(), TimeRemainingColumn(),
                        console=console, disable=args.quiet)
    with Supervisor(runs_dir) as kids, progress:
        task = progress.add_task(f"{sc.name}, {len(cells)} runs, {jobs} at once",
                                 total=len(cells))
        while todo or running:
            while todo and len(running) < jobs:
                cell = todo.pop(0)
                rec = runs_dir / f"{cell.name}.mcap"
                rec.unlink(missing_ok=True)
                kids.start(cell.name, run_argv(args, sc.fleet.seed, cell, rec))
                running[cell] = time.monotonic()
            time.sleep(0.1)
            for cell, t0 in list(running.items()):
                p = kids.procs[cell.name]
                if p.poll() is None and time.monotonic() - t0 < timeout:
                    continue
                if p.poll() is None:
                    kids.stop([cell.name])
                    failed.append((cell, f"took more than {timeout:.0f} s"))
                elif p.returncode != 0:
                    failed.append((cell, f"fleet up exited {p.returncode}"))
                else:
                    rec = runs_dir / f"{cell.name}.mcap"
                    _, _, _, phases = phase_rows(load_run(rec), sc.phases or None)
                    results[cell] = table_rows(cell, phases)
                    if not args.keep_runs:
                        rec.unlink(missing_ok=True)
                        shutil.rmtree(runs_dir / f"{cell.name}.logs", ignore_errors=True)
                        (runs_dir / f"{cell.name}.log").unlink(missing_ok=True)
                del running[cell]
                progress.advance(task)
    rows = [r for c in cells if c in results for r in results[c]]
    write_table(out_dir, rows, sc.name, args, duration)
    write_figure(out_dir / "sweep.png", rows, sc.name)
    print_summary(table_console(), rows)
    if not args.keep_runs and not failed:
        shutil.rmtree(runs_dir, ignore_errors=True)
    print(f"wrote {out_dir}/sweep.csv, sweep.json, sweep.png")
    if failed:
        for cell, why in failed:
            console.print(f"[red]run {cell.name} failed: {why} (see {runs_dir}/{cell.name}.log "
                          f"and {cell.name}.logs/)")
        return 1
    return 0


def write_table(out_dir: Path, rows: list[dict], scenario: str, args: argparse.Namespace,
                duration: float) -> None:
    with open(out_dir / "sweep.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS)
        w.writeheader()
        w.writerows(rows)
    meta = {"scenario": scenario, "controller": args.controller or "default",
            "duration_s": duration, "delay_ms": args.delay, "loss": args.loss,
            "jitter_ms": args.jitter, "seeds": args.seeds, "rows": rows}
    (out_dir / "sweep.json").write_text(json.dumps(meta, indent=1) + "\n")


def _by_phase(rows: list[dict]) -> dict[str, dict[tuple[float, float], list[float]]]:
    """phase -> (delay, loss) -> steady RMS (cm) of each seed."""
    out: dict[str, dict[tuple[float, float], list[float]]] = {}
    for r in rows:
        if r["steady_rms_cm"] is not None:
            out.setdefault(r["phase"], {}).setdefault((r["delay_ms"], r["loss"]), []).append(
                r["steady_rms_cm"])
    return out


def print_summary(console: Console, rows: list[dict]) -> None:
    """Steady-window formation error per cell and phase: mean over the seeds (worst)."""
    by_phase = _by_phase(rows)
    t = Table(title="formation error, steady window RMS (cm)",
              caption="mean over the seeds (the worst seed)")
    t.add_column("delay ms", justify="right")
    t.add_column("loss", justify="right")
    for ph in by_phase:
        t.add_column(ph, justify="right")
    cells = sorted({k for d in by_phase.values() for k in d})
    for d, p in cells:
        vals = []
        for ph in by_phase.values():
            v = ph.get((d, p))
            vals.append("-" if not v else f"{sum(v) / len(v):.3f} ({max(v):.3f})")
        t.add_row(f"{d:g}", f"{p:g}", *vals)
    console.print(t)


def write_figure(path: Path, rows: list[dict], scenario: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    by_phase = _by_phase(rows)
    n = max(len(by_phase), 1)
    fig, axes = plt.subplots(1, n, figsize=(4.2 * n, 3.6), squeeze=False, sharey=True)
    for ax, (ph, cells) in zip(axes[0], by_phase.items(), strict=False):
        for loss in sorted({p for _, p in cells}):
            pts = sorted((d, v) for (d, p), v in cells.items() if p == loss)
            ds = [d for d, _ in pts]
            mean = [max(sum(v) / len(v), 1e-4) for _, v in pts]
            lo = [max(min(v), 1e-4) for _, v in pts]
            hi = [max(max(v), 1e-4) for _, v in pts]
            line, = ax.plot(ds, mean, "o-", label=f"loss {loss:g}")
            ax.fill_between(ds, lo, hi, color=line.get_color(), alpha=0.2, lw=0)
        ax.set_title(ph, fontsize=10)
        ax.set_xlabel("link delay (ms)")
        ax.set_yscale("log")
        ax.grid(True, which="both", alpha=0.3)
    axes[0][0].set_ylabel("formation error, steady RMS (cm)")
    axes[0][0].legend(fontsize=8)
    fig.suptitle(f"fleet sweep: {scenario} (mean over seeds, band: min-max)", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=110, metadata={"Software": None})
    plt.close(fig)

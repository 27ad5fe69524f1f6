"""``fleet up``: start a router, N agents and simd as separate processes, drive the scenario,
stop everything at its end or on Ctrl-C.

Start order (each step waits for the previous): router on the meeting point, agents (until
their liveliness tokens are seen), the scenario timeline published and confirmed by every
agent's config queryable, then simd. Children run in their own sessions (process groups)
so a terminal's Ctrl-C reaches only the launcher, which stops them by PID.
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

import zenoh
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from bus import keys
from bus.messages import FaultRule, Faults, Formation
from bus.node import Stopper, serve_configs, setup_logging
from bus.session import make_config
from scenarios import Scenario, ScenarioError, load, timeline
from tools.analysis import formation_errors
from tools.client import FleetClient, StateLog, phase_table


def endpoint_port(endpoint: str) -> tuple[str, int]:
    proto, _, rest = endpoint.partition("/")
    host, _, port = rest.rpartition(":")
    if proto != "tcp" or not port.isdigit():
        raise ValueError(f"meeting point must look like tcp/127.0.0.1:PORT, got {endpoint!r}")
    return host, int(port)


def check_free(endpoint: str) -> None:
    host, port = endpoint_port(endpoint)
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # TIME_WAIT is not "in use"
        try:
            s.bind((host, port))
        except OSError:
            raise ValueError(f"meeting point {endpoint} is in use (another fleet running?); "
                             "pick another with --meeting tcp/127.0.0.1:PORT") from None


class Children:
    """Child processes, each in its own session, stopped by PID (SIGTERM, then SIGKILL)."""

    def __init__(self, log_dir: Path | None) -> None:
        self.procs: dict[str, subprocess.Popen] = {}
        self.log_dir = log_dir

    def start(self, name: str, argv: list[str]) -> subprocess.Popen:
        out = None
        if self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            out = open(self.log_dir / f"{name}.log", "wb")  # noqa: SIM115 - child owns it
        p = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=out, stderr=out,
                             start_new_session=True)
        self.procs[name] = p
        return p

    def stop(self, names: list[str] | None = None, timeout: float = 5.0) -> None:
        names = names or list(self.procs)
        for n in names:
            p = self.procs[n]
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + timeout
        for n in names:
            p = self.procs[n]
            try:
                p.wait(max(deadline - time.monotonic(), 0.1))
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()


def py(module: str) -> list[str]:
    return [sys.executable, "-m", module]


def run_up(args: argparse.Namespace) -> int:
    log = setup_logging("fleet", "warning" if args.quiet else "info")
    console = Console(stderr=False)
    try:
        sc: Scenario = load(args.scenario)
        n = sc.n_agents(args.n)
        msgs = timeline(sc, n)
        sc.gain_set()
        if args.loss or args.delay or args.jitter:
            rule = FaultRule(loss=args.loss, delay_ms=args.delay, jitter_ms=args.jitter)
            msgs.append(Faults(seq=0, t=0.0, stamp=0, version=max(m.version for m in msgs) + 1,
                               rules=[rule], seed=args.fault_seed, t_apply=0.0))
    except ScenarioError as exc:
        raise ValueError(str(exc)) from None
    duration = args.duration or sc.duration
    meet = args.meeting
    if not args.no_router:
        check_free(meet)
    stopper = Stopper()
    log_dir = Path(args.log_dir) if args.log_dir else Path(
        tempfile.mkdtemp(prefix="fleetform-logs-"))
    kids = Children(log_dir)
    if args.dash and not console.is_terminal:
        raise ValueError("--dash needs a terminal (run without it, or use 'fleet dash --plain' "
                         "from another shell)")
    if not args.quiet:
        console.print(f"fleet: {n} agents, scenario [bold]{sc.name}[/], {args.clock} clock, "
                      f"meeting point {meet}; process logs in {log_dir}")
    conn = ["-e", meet]
    gains = [f"--gain={k}={v!r}" if isinstance(v, str) else f"--gain={k}={v}"
             for k, v in sc.gains.items()]
    session = None
    try:
        if not args.no_router:
            kids.start("router", py("tools.cli") + ["router", "-l", meet])
        session = zenoh.open(make_config(connect=[meet]))
        if args.record:
            _start_recorder(kids, session, args, sc, meet)
        live: set[int] = set()
        live_lock = threading.Lock()

        def on_alive(sample: zenoh.Sample) -> None:
            j = keys.id_of(str(sample.key_expr))
            with live_lock:
                (live.add if sample.kind == zenoh.SampleKind.PUT else live.discard)(j)

        _alive_sub = session.liveliness().declare_subscriber(keys.AGENT_ALIVE, on_alive,
                                                             history=True)
        _queryables = serve_configs(session, lambda kind: [
            m for m in msgs if type(m).__name__.lower() == kind])
        for i in range(n):
            kids.start(f"agent{i}", py("agentd.daemon") + ["--id", str(i),
                                                          "--control-hz", str(sc.control_hz),
                                                          *gains, *conn])
        deadline = time.monotonic() + args.start_timeout
        while len(live) < n:
            _check_children(kids)
            if stopper.stopped:
                return 130
            if time.monotonic() > deadline:
                raise RuntimeError(f"agents {sorted(set(range(n)) - live)} did not come up "
                                   f"within {args.start_timeout:.0f} s")
            time.sleep(0.05)
        client = FleetClient(session)
        _confirm_timeline(session, client, msgs, n, deadline)
        log.info("%d agents up, scenario %s published", n, sc.name)
        states = StateLog(session, n)
        kids.start("simd", py("simd.daemon") + [
            "-n", str(n), "--scenario", args.scenario, "--clock", args.clock,
            "--duration", str(duration), *conn])
        if args.dash:
            completed = _watch_dash(session, meet, kids, stopper)
        else:
            completed = _watch(console, kids, client, states, duration, stopper, args.quiet)
        if not completed:
            return 130 if stopper.stopped else 1
        t, pos, _ = states.series()
        forms = [m for m in msgs if isinstance(m, Formation)]
        err = formation_errors(t, pos, list(range(n)), forms)
        rows = phase_table(t, err, sc.phase_starts(), duration)
        _print_summary(console, sc, rows, n, args.clock)
        return 0
    finally:
        if session is not None:
            session.close()
        fleet = [k for k in kids.procs if k not in ("recorder", "router")]
        kids.stop(fleet)
        if "recorder" in kids.procs:
            time.sleep(0.3)  # the last messages reach the recorder before it finishes
            kids.stop(["recorder"], timeout=30)
        if "router" in kids.procs:
            kids.stop(["router"])


def _start_recorder(kids: Children, session: zenoh.Session, args: argparse.Namespace,
                    sc: Scenario, meet: str) -> None:
    """Start the recorder first and wait until it is subscribed, so it misses nothing."""
    kids.start("recorder", py("tools.cli") + ["record", "-o", args.record, "-q", "--scenario",
                                              sc.name, "-e", meet])
    deadline = time.monotonic() + args.start_timeout
    while time.monotonic() < deadline:
        _check_children(kids)
        replies = list(session.liveliness().get("fleet/alive/recorder", timeout=0.5))
        if any(r.ok is not None for r in replies):
            time.sleep(0.3)  # its subscriptions travel with its token; give them a moment
            return
        time.sleep(0.1)
    raise RuntimeError("the recorder did not come up")


def _check_children(kids: Children) -> None:
    for name, p in kids.procs.items():
        if p.poll() is not None and name in ("router", "simd", "recorder"):
            raise RuntimeError(f"{name} exited early with status {p.returncode}"
                               + (f" (see {kids.log_dir}/{name}.log)" if kids.log_dir else ""))


def _confirm_timeline(session: zenoh.Session, client: FleetClient, msgs: list, n: int,
                      deadline: float) -> None:
    """Publish the timeline until every agent's config queryable reports all of it."""
    while True:
        client.publish(msgs)
        time.sleep(0.1)
        counts = _agents_with_version(session, len(msgs))
        if counts >= n:
            return
        if time.monotonic() > deadline:
            raise RuntimeError(f"only {counts} of {n} agents confirmed the scenario")


def _agents_with_version(session: zenoh.Session, total: int) -> int:
    """How many agents answer config queries with all ``total`` messages of the timeline."""
    replies = session.get("fleet/**", timeout=1.0, consolidation=zenoh.ConsolidationMode.NONE)
    per = Counter(str(r.replier_id.zid) for r in replies
                  if r.ok is not None and r.replier_id is not None)
    return sum(1 for c in per.values() if c >= total) - 1  # minus this launcher itself


def _watch(console: Console, kids: Children, client: FleetClient, states: StateLog,
           duration: float, stopper: Stopper, quiet: bool) -> bool:
    """Until simd ends the scenario (True), a stop request or a crash (False)."""
    simd = kids.procs["simd"]
    progress = None
    if console.is_terminal and not quiet:
        progress = Progress(TextColumn("[bold]flying"), BarColumn(),
                            TextColumn("t={task.completed:5.1f}/{task.total:.0f} s"),
                            TextColumn("{task.fields[info]}"), TimeElapsedColumn(),
                            console=console, transient=True)
        task = progress.add_task("fly", total=duration, info="")
        progress.start()
    last_print = 0.0
    try:
        while not stopper.stopped:
            if simd.poll() is not None:
                if simd.returncode == 0:
                    return True
                console.print(f"[red]simd exited with status {simd.returncode}")
                return False
            for name in ("router",):
                if name in kids.procs and kids.procs[name].poll() is not None:
                    console.print(f"[yellow]warning: {name} exited "
                                  f"({kids.procs[name].returncode})")
            states.poll()
            st = client.status
            t = st.t if st else 0.0
            info = _live_info(states)
            if progress is not None:
                progress.update(task, completed=min(t, duration), info=info)
            elif not quiet and time.monotonic() - last_print > 5.0:
                last_print = time.monotonic()
                print(f"fleet: t={t:5.1f}/{duration:.0f} s {info}", flush=True)
            time.sleep(0.1)
        return False
    finally:
        if progress is not None:
            progress.stop()


def _watch_dash(session: zenoh.Session, meet: str, kids: Children, stopper: Stopper) -> bool:
    """The live dashboard instead of the progress bar, until simd ends the scenario."""
    from rich.live import Live

    from tools.dash.app import DashFeed
    from tools.dash.model import FleetModel
    from tools.dash.render import render

    model = FleetModel(meet)
    feed = DashFeed(session, model)
    simd = kids.procs["simd"]
    with Live(render(model, time.time()), auto_refresh=False, screen=True) as live:
        while not stopper.stopped and simd.poll() is None:
            feed.drain(time.time())
            live.update(render(model, time.time()), refresh=True)
            time.sleep(0.1)
    return simd.poll() == 0


def _live_info(states: StateLog) -> str:
    latest = states.latest
    if not latest:
        return "waiting for agents' state"
    modes = sorted({s.mode for s in latest.values()})
    return f"{len(latest)} agents {'/'.join(modes)}"


def _print_summary(console: Console, sc: Scenario, rows: list[dict], n: int,
                   clock: str) -> None:
    table = Table(title=f"scenario {sc.name}: {n} agents, {clock} clock — formation error "
                        "(RMS about the centroid)")
    table.add_column("phase")
    table.add_column("from t", justify="right")
    table.add_column("settled < 1 cm after", justify="right")
    table.add_column("max, last 5 s", justify="right")
    table.add_column("at phase end", justify="right")
    for r in rows:
        table.add_row(r["phase"], f"{r['start']:.0f} s",
                      "-" if r["t_1cm"] is None else f"{r['t_1cm']:.1f} s",
                      _cm(r["max_last5"]), _cm(r["end_error"]))
    console.print(table)


def _cm(v: float) -> str:
    return "-" if v != v else f"{v * 100:.3f} cm"

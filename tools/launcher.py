"""``fleet up``: start a router, N agents and simd as separate processes, drive the scenario,
stop everything at its end or on Ctrl-C.

Start order (each step waits for an observable condition, never a fixed time): router on
the meeting point; the recorder (until its liveliness token is seen); the agents (until
their tokens are seen: an agent's token means linked and configured); the scenario timeline
published until every agent's ``fleet/<id>/config`` says it holds all of it; then simd.
Children run under the fleet harness (tools/harness.py): own process groups, stopped by PID.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import zenoh
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from fleetform.bus.argtypes import count, nonneg, port, positive, probability, seed
from fleetform.bus.messages import ConfigMessage, FaultRule, Faults, SimStatus, config_kind
from fleetform.bus.node import Stopper, serve_configs, setup_logging
from fleetform.bus.session import (
    MEETING_POINT,
    check_listen,
    endpoint_free,
    make_config,
    role_file,
)
from fleetform.bus.signing import profile_signer
from fleetform.control.contract import ControllerError, load_controller
from fleetform.scenarios.scenario import (
    Scenario,
    ScenarioError,
    after_the_end,
    load,
    timeline,
)
from fleetform.tools.analysis import phase_rows, phase_table, table_console
from fleetform.tools.client import FleetClient, StateLog
from fleetform.tools.harness import ChildDiedError, Fleet, Supervisor, on_cpus
from fleetform.tools.mcapio import check_output, load_run_shown


def add_parser(sub: argparse._SubParsersAction) -> None:
    u = sub.add_parser("up", help="start simd and N agents and fly a scenario",
                       description="Start a router, N agents and simd as separate processes, "
                                   "fly the scenario, stop them all at its end (exit 0) or "
                                   "on Ctrl-C.")
    u.add_argument("-n", type=int, default=None, help="number of agents (default: the "
                   "scenario's)")
    u.add_argument("--scenario", default="paper", metavar="NAME|FILE",
                   help="shipped scenario name or a TOML file (default paper)")
    u.add_argument("--clock", choices=["realtime", "lockstep"], default="realtime",
                   help="realtime (default) or lockstep (deterministic, faster than real time)")
    u.add_argument("--duration", type=positive, default=None,
                   help="sim seconds to fly (default: the scenario's)")
    u.add_argument("--controller", default=None, metavar="MODULE:CLASS",
                   help="fly this controller instead of the scenario's (docs/controllers.md):"
                        " package.module:Class or path/to/file.py:Class")
    u.add_argument("--meeting", default=MEETING_POINT, metavar="ENDPOINT",
                   help=f"meeting point the fleet's router listens on (default {MEETING_POINT})")
    u.add_argument("--no-router", action="store_true",
                   help="join a router already holding --meeting (e.g. 'fleet router') instead "
                        "of starting one")
    u.add_argument("--log-dir", default=None,
                   help="write each process's log there (default: a new temporary folder)")
    u.add_argument("--start-timeout", type=positive, default=30.0,
                   help="s to wait for the agents to come up (default 30)")
    u.add_argument("--record", default=None, metavar="FILE.mcap",
                   help="record every message of the run (started before the fleet); an "
                        "existing FILE is refused unless --overwrite")
    u.add_argument("--overwrite", action="store_true",
                   help="let --record replace an existing FILE")
    u.add_argument("--loss", type=probability, default=0.0, metavar="P",
                   help="loss probability on every agent-to-agent link from the start")
    u.add_argument("--delay", type=nonneg, default=0.0, metavar="MS",
                   help="delay on every agent-to-agent link, ms of sim time")
    u.add_argument("--jitter", type=nonneg, default=0.0, metavar="MS",
                   help="uniform +-jitter on that delay, ms")
    u.add_argument("--fault-seed", type=int, default=0, help="seed of the link faults")
    u.add_argument("--seed", type=seed, default=None,
                   help="spawn seed: where the vehicles start (default: the scenario's)")
    u.add_argument("--agents-per-process", type=int, default=None, metavar="K",
                   help="agents hosted by each agentd process (default: at most one process "
                        f"per core, each hosting up to {AGENTS_PER_HOST} agents; 1 = one "
                        "process per agent)")
    u.add_argument("--placement", choices=["auto", "none"], default="auto",
                   help="which CPUs the processes run on. auto (default), on a machine of "
                        f"two or more CPUs: agents in one agentd (up to {AGENTS_PER_HOST} by "
                        "default) run with simd on the first CPU, the router, recorder and "
                        "viewers on the others; several hosts run one per CPU, round robin; "
                        "processes of one agent each round robin from the CPU after simd's "
                        "(docs/architecture.md, 'Placement'); none: wherever the OS puts "
                        "them")
    u.add_argument("--dash", action="store_true", help="show the live dashboard while flying")
    u.add_argument("--foxglove", type=port, nargs="?", const=8765, default=None, metavar="PORT",
                   help="serve the fleet to Foxglove while flying (fleet foxglove on "
                        "ws://127.0.0.1:PORT, default 8765)")
    u.add_argument("--hosts", type=count, default=None, metavar="K",
                   help="simulate K hosts on this machine: host k's router listens on "
                        "127.0.0.(k+2) (the --meeting port), the routers are linked to the "
                        "first, each host's daemons are clients of its own router, the agents "
                        "spread over the hosts and simd on the first (docs/deploy.md)")
    u.add_argument("--secure", metavar="DIR", default=None,
                   help="run the whole fleet with the security profile in DIR ('fleet secure "
                        "init DIR -n N'): every process its own identity, TLS with mutual "
                        "authentication, access control by role; the meeting point in tls/")
    u.add_argument("-q", "--quiet", action="store_true", help="no progress output")
    u.set_defaults(func=run_up)


AGENTS_PER_HOST = 25  # agents one agentd process hosts comfortably at 100 Hz


def host_groups(n: int, per_process: int | None = None, cores: int | None = None
                ) -> list[list[int]]:
    """How ``fleet up`` spreads n agents over agentd processes.

    With ``per_process`` K: ceil(n / K) processes of K (the last may hold fewer). Without:
    one process per AGENTS_PER_HOST agents (rounded up), but no more than there are cores
    (a process's agents run one after another, so more processes than cores only add
    context switches and sessions; measured at N = 100 in docs/architecture.md), and the
    agents split evenly: 3 -> one process of 3; 30 on 2 cores -> 15 + 15; 100 on 2 cores
    -> 50 + 50."""
    if n < 1:
        raise ValueError(f"a fleet needs at least one agent, got {n}")
    if per_process is not None:
        if per_process < 1:
            raise ValueError(f"--agents-per-process must be >= 1, got {per_process}")
        k = per_process
    else:
        cores = max(cores or os.cpu_count() or 1, 1)
        procs = min(cores, -(-n // AGENTS_PER_HOST))
        k = -(-n // procs)
    return [list(range(i, min(i + k, n))) for i in range(0, n, k)]


@dataclass(frozen=True)
class Placement:
    """Which CPUs each process of a fleet runs on (None: wherever the OS puts it)."""

    hosts: list[set[int] | None]  # per agentd, in the order of the groups
    simd: set[int] | None = None
    observers: set[int] | None = None  # router, recorder, viewers, the launcher itself


def placement(groups: list[list[int]], cpus: set[int], mode: str = "auto") -> Placement:
    """Where ``fleet up`` runs the processes of ``groups`` (one agentd per group) on a
    machine whose CPUs this process may use are ``cpus``. ``auto``, with two CPUs or more:

    - every agent in one agentd (the default up to AGENTS_PER_HOST agents): simd and that
      host on the first CPU, the observers on the others. Its tick is a chain (simd -> the
      host -> simd) that one core runs as fast as two, and a hand-off between two threads of
      one core does not wait for another, idle, CPU to wake (on this project's 2-core VM,
      measured when placement came in: lockstep from 5.5x to 9-11x real time at N = 3 and
      from 3.7x to 7.1x at N = 10; today's figures: BENCHMARKS.md);
    - several hosts of several agents: host k on CPU k (round robin), simd and the observers
      where the OS puts them: two hosts of 50 no longer share one core now and then (realtime
      N = 100, when placement came in: 3.0-3.8 % of state intervals late, against 4.5-6.9 %
      unplaced);
    - processes of one agent each (``--agents-per-process 1``): simd on the first CPU, agent
      process k on the CPU k + 1 after it (round robin), the observers where the OS puts
      them. Each process's threads then hand off on one core, and the first sensor simd
      puts goes to an agent on another CPU than simd's (realtime N = 3 on the 2-core VM,
      December 2026: sensor-to-command p50 0.17-0.19 ms against 0.25-0.27 ms unplaced; all
      on one CPU they had answered in 2.1 ms against 1.6 ms unplaced, on the slower CPU);
    - a mix of lone agents and hosts: not placed (not measured)."""
    none = Placement([None] * len(groups))
    if mode == "none" or len(cpus) < 2 or not groups:
        return none
    order = sorted(cpus)
    if len(groups) == 1:
        return Placement([{order[0]}], {order[0]}, set(order[1:]))
    if all(len(g) > 1 for g in groups):
        return Placement([{order[k % len(order)]} for k in range(len(groups))])
    if all(len(g) == 1 for g in groups):
        return Placement([{order[(k + 1) % len(order)]} for k in range(len(groups))],
                         {order[0]})
    return none


def _cpus(cpus: set[int]) -> str:
    return ",".join(map(str, sorted(cpus)))


def endpoint_port(endpoint: str) -> tuple[str, int]:
    proto, _, rest = endpoint.partition("/")
    host, _, port = rest.rpartition(":")
    if proto != "tcp" or not (port.isascii() and port.isdigit()):
        raise ValueError(f"meeting point must look like tcp/127.0.0.1:PORT, got {endpoint!r}")
    check_listen(endpoint)  # the fleet's router listens there
    return host, int(port)


def check_free(endpoint: str, what: str = "meeting point",
               instead: str = "pick another with --meeting tcp/127.0.0.1:PORT") -> None:
    endpoint_port(endpoint)  # a meeting point's form, and never every interface
    if not endpoint_free(endpoint):
        raise ValueError(f"{what} {endpoint} is in use (another fleet running?); {instead}")


def absolute_controller(spec: str) -> str:
    """A FILE.py:CLASS spec with an absolute path (daemons may run elsewhere)."""
    where, sep, name = spec.rpartition(":")
    if where.endswith(".py"):
        return f"{Path(where).resolve()}{sep}{name}"
    return spec


@dataclass
class Plan:
    """Everything ``fleet up`` will do, validated before anything starts."""

    scenario: Scenario
    scenario_arg: str
    n: int
    msgs: list[ConfigMessage]
    duration: float
    gain_args: list[str]
    groups: list[list[int]]  # the agents of each agentd process
    hosts: list[SimHost] = field(default_factory=list)  # fleet up --hosts: simulated hosts

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> Plan:
        try:
            sc = load(args.scenario)
            n = sc.n_agents(args.n)
            msgs = timeline(sc, n)
        except ScenarioError as exc:
            raise ValueError(str(exc)) from None
        if args.loss or args.delay or args.jitter:
            rule = FaultRule(loss=args.loss, delay_ms=args.delay, jitter_ms=args.jitter)
            msgs.append(Faults(seq=0, t=0.0, stamp=0, version=max(m.version for m in msgs) + 1,
                               rules=[rule], seed=args.fault_seed, t_apply=0.0))
        gains = [f"--gain={k}={v!r}" if isinstance(v, str) else f"--gain={k}={v}"
                 for k, v in sc.gains.items()]
        if getattr(args, "controller", None):
            sc.controller = absolute_controller(args.controller)
        if sc.controller:
            try:  # one line now rather than every agent failing at start
                load_controller(sc.controller)
            except ControllerError as exc:
                raise ValueError(str(exc)) from None
            gains.append(f"--controller={sc.controller}")
        groups = host_groups(n, args.agents_per_process)
        if args.record:
            try:
                check_output(args.record, overwrite=args.overwrite)
            except ValueError as exc:
                raise ValueError(f"--record {exc}") from None
        return cls(sc, args.scenario, n, msgs, args.duration or sc.duration, gains, groups)


@dataclass
class SimHost:
    """One simulated host of ``fleet up --hosts``: its router's endpoint and its agentds."""

    index: int
    endpoint: str
    groups: list[list[int]]

    @property
    def via(self) -> list[str]:
        """Session flags of a daemon of this host: a client of its router."""
        return ["-m", "client", "-e", self.endpoint]


def simulated_hosts(n: int, hosts: int, port: int, per_process: int | None, proto: str
                    ) -> list[SimHost]:
    """Agents in contiguous blocks over ``hosts`` hosts on 127.0.0.2, 127.0.0.3, ..."""
    if not 1 <= hosts <= 15:
        raise ValueError(f"--hosts must be between 1 and 15, got {hosts}")
    out = []
    for k in range(hosts):
        block = list(range(k * n // hosts, (k + 1) * n // hosts))
        groups = [[block[0] + i for i in g] for g in host_groups(len(block), per_process)] \
            if block else []
        out.append(SimHost(k, f"{proto}/127.0.0.{k + 2}:{port}", groups))
    return out


def run_up(args: argparse.Namespace) -> int:
    plan = Plan.from_args(args)
    console = table_console()
    if args.dash and not console.is_terminal:
        raise ValueError("--dash needs a terminal (run without it, or use 'fleet dash --plain' "
                         "from another shell)")
    if args.hosts:
        _, port = endpoint_port(args.meeting)
        plan.hosts = simulated_hosts(plan.n, args.hosts, port, args.agents_per_process,
                                     "tls" if args.secure else "tcp")
        for h in plan.hosts:
            check_free("tcp/" + h.endpoint.split("/", 1)[1])
    elif not args.no_router:
        check_free(args.meeting)
    if args.foxglove is not None:
        # else the bridge fails to bind while fleet up names the port: someone else's server
        check_free(f"tcp/127.0.0.1:{args.foxglove}", "--foxglove port",
                   "pick another with --foxglove PORT")
    log_dir = Path(args.log_dir) if args.log_dir else Path(
        tempfile.mkdtemp(prefix="fleetform-logs-"))
    late = after_the_end(plan.msgs, plan.duration)
    if late:
        # not an error (a user may mean it), but a flight that ends before them is not
        # the scenario its file describes
        what = ", ".join(f"{config_kind(m).name} at t={m.t_apply:g} s" for m in late[:3])
        more = f" and {len(late) - 3} more" if len(late) > 3 else ""
        print(f"fleet: warning: {what}{more} of scenario {plan.scenario.name!r} come after the "
              f"flight ends at t={plan.duration:g} s and never apply (lengthen it with "
              "--duration)", file=sys.stderr)
    if not args.quiet:
        console.print(f"fleet: {plan.n} agents in {len(plan.groups)} process"
                      f"{'es' if len(plan.groups) > 1 else ''}, scenario "
                      f"[bold]{plan.scenario.name}[/], {args.clock} clock, meeting point "
                      f"{args.meeting}; process logs in {log_dir}")
    try:
        with Supervisor(log_dir) as kids:
            rc, views = _fly(plan, args, kids, console)
            recorder = kids.procs.get("recorder")
    except (ChildDiedError, TimeoutError) as exc:
        raise ValueError(str(exc)) from None
    if rc == 0 and recorder is not None and recorder.returncode not in (0, None):
        # the fleet flew, but the recording it was asked for is not whole: say so, fail
        console.print(f"[red]fleet: the recorder exited with status {recorder.returncode} "
                      f"during the flight; {args.record} ends there (see {log_dir}/recorder.log)")
        return 1
    if rc == 0:
        _summary(console, plan, args, views)
    elif rc == 130:
        print(stopped_line(args.record, recorder.returncode if recorder else None, log_dir),
              file=sys.stderr)
    return rc


def stopped_line(record: str | None, recorder_status: int | None, log_dir: Path) -> str:
    """What ``fleet up`` says when stopped before the end (Ctrl-C): that nothing of the
    fleet runs on, and whether the recording asked for is whole up to the stop."""
    line = "fleet: stopped before the end of the scenario; every process of the fleet stopped"
    if record is None:
        return line
    if recorder_status == 0:
        return f"{line}; {record} holds the flight up to the stop ('fleet report {record}')"
    return (f"{line}; the recorder exited with status {recorder_status}, so {record} may "
            f"end early (see {log_dir}/recorder.log; 'fleet mcap recover' keeps what it can)")


def _summary(console: Console, plan: Plan, args: argparse.Namespace, views: StateLog) -> None:
    """The phase table of the flight: from the recording if there is one (every state, the
    same numbers as ``fleet report``), else from the agents' 10 Hz views."""
    if args.record:
        run, what = load_run_shown(args.record, console), "every state recorded"
    else:
        run, what = views.run(plan.msgs), "from the 10 Hz views"
    if not run.ids:
        console.print(f"no agent state {'recorded' if args.record else 'heard'}: nothing to "
                      f"summarise (was the flight shorter than a control tick?)")
        return
    rows = phase_rows(run, plan.scenario.phases or None)[3]
    console.print(phase_table(rows, f"scenario {plan.scenario.name}: {plan.n} agents, "
                                    f"{args.clock} clock - formation error (RMS about the "
                                    f"centroid), {what}"))


def _fly(plan: Plan, args: argparse.Namespace, kids: Supervisor, console: Console
         ) -> tuple[int, StateLog | None]:
    """Start everything, fly, and stop everything: (exit status, the views heard)."""
    log = setup_logging("fleet", "warning" if args.quiet else "info")
    stopper = Stopper()
    place = placement([] if plan.hosts else plan.groups, os.sched_getaffinity(0),
                      args.placement)
    if place.observers:
        log.info("placement: simd and the agents on CPU %s, the router, recorder and viewers "
                 "on CPU %s", _cpus(place.simd or set()), _cpus(place.observers))
    elif place.simd:
        log.info("placement: simd on CPU %s, agent process k on CPU %s", _cpus(place.simd),
                 ", ".join(_cpus(c) for c in place.hosts if c))
    elif any(place.hosts):
        log.info("placement: agent host k on CPU %s", ", ".join(
            _cpus(c) for c in place.hosts if c))
    # this process, and every process it starts without --cpus, observes: the router, the
    # recorder, the Foxglove bridge, the dashboard (--dash runs here)
    with on_cpus(place.observers):
        return _fly_placed(plan, args, kids, console, log, stopper, place)


def _fly_placed(plan: Plan, args: argparse.Namespace, kids: Supervisor, console: Console,
                log: logging.Logger, stopper: Stopper, place: Placement
                ) -> tuple[int, StateLog | None]:
    meeting = "tls/" + args.meeting[4:] if args.secure and args.meeting.startswith("tcp/") \
        else args.meeting
    first = plan.hosts[0] if plan.hosts else None
    profile = ["--secure", args.secure] if args.secure else []
    signer = profile_signer(args.secure)
    routers = []
    for h in plan.hosts:  # one router per simulated host, linked to the first
        links = ["-e", first.endpoint] if h.index else []
        kids.module(f"router{h.index}", "tools.cli", "router", "-l", h.endpoint, *links,
                    *profile)
        routers.append(f"router{h.index}")
    if not args.no_router and not plan.hosts:
        kids.module("router", "tools.cli", "router", "-l", meeting, *profile)
        routers.append("router")
    # a client of the first host's router (it is up now: a client waits for its router)
    conf = make_config(connect=[first.endpoint if first else meeting],
                       mode="client" if first else None,
                       config_file=role_file(args, "operator"), tls=bool(args.secure))
    with zenoh.open(conf) as session:
        fleet = Fleet(kids, session, meeting, args.start_timeout, lambda: stopper.stopped,
                      secure=args.secure)
        fleet.vital += routers
        try:
            if args.record:
                fleet.recorder(args.record, "--scenario", plan.scenario.name,
                               via=first.via if first else None)
            if args.foxglove is not None:
                fleet.foxglove(args.foxglove, via=first.via if first else None)
                log.info("Foxglove: open ws://127.0.0.1:%d (docs/foxglove.md)", args.foxglove)
            client = FleetClient(session, signer)
            client.sign(plan.msgs)  # signed before it is served or published
            # the launcher serves the timeline too: agents that start fetch it from here
            _queryables = serve_configs(session, lambda kind: [
                m for m in plan.msgs if config_kind(m).name == kind])
            agent_args = ["--control-hz", str(plan.scenario.control_hz), *plan.gain_args]
            if plan.hosts:
                for h in plan.hosts:
                    fleet.start_agents(h.groups, *agent_args, via=h.via)
            else:
                fleet.start_agents(plan.groups, *agent_args, cpus=place.hosts)
            fleet.wait_agents(range(plan.n))
            fleet.confirm(lambda: client.publish(plan.msgs), {m.version for m in plan.msgs},
                          range(plan.n))
            log.info("%d agents up, scenario %s confirmed", plan.n, plan.scenario.name)
            # views, not the 100 Hz states: N agents' states cost a process ~70 us each
            states = StateLog(session, plan.n)
            seed = () if args.seed is None else ("--seed", str(args.seed))
            fleet.simd("-n", str(plan.n), "--scenario", plan.scenario_arg, "--clock",
                       args.clock, "--duration", str(plan.duration), *seed,
                       via=first.via if first else None, cpus=place.simd)
            if args.dash:
                completed = _watch_dash(session, args.meeting, kids, stopper)
            else:
                completed = _watch(console, kids, client, states, plan.duration, stopper,
                                   args.quiet)
            states.close()
            if not completed:
                return (130 if stopper.stopped else 1), None
            return 0, states
        except InterruptedError:
            return 130, None
        finally:
            fleet.stop()


def _watch(console: Console, kids: Supervisor, client: FleetClient, states: StateLog,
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
    router_warned = recorder_warned = False
    try:
        while not stopper.stopped:
            if simd.poll() is not None:
                if simd.returncode == 0:
                    return True
                console.print(f"[red]simd exited with status {simd.returncode}"
                              f"{kids.log_hint('simd')}")
                return False
            rec = kids.procs.get("recorder")
            if rec is not None and rec.poll() is not None and not recorder_warned:
                recorder_warned = True
                console.print(f"[red]warning: the recorder exited ({rec.returncode}) "
                              f"{kids.log_hint('recorder')}")
            router = kids.procs.get("router")
            if router is not None and router.poll() is not None and not router_warned:
                router_warned = True
                console.print(f"[yellow]warning: router exited ({router.returncode})")
            states.poll()
            st = client.status
            t = st.t if st else 0.0
            info = _live_info(states, st)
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


def _watch_dash(session: zenoh.Session, meet: str, kids: Supervisor, stopper: Stopper) -> bool:
    """The live dashboard instead of the progress bar, until simd ends the scenario."""
    from rich.live import Live

    from fleetform.tools.dash.app import DashFeed
    from fleetform.tools.dash.model import FleetModel
    from fleetform.tools.dash.render import render

    model = FleetModel(meet)
    feed = DashFeed(session, model)
    simd = kids.procs["simd"]
    with Live(render(model, time.time()), auto_refresh=False, screen=True) as live:
        while not stopper.stopped and simd.poll() is None:
            feed.drain(time.time())
            live.update(render(model, time.time()), refresh=True)
            time.sleep(0.1)
    return simd.poll() == 0


def _live_info(states: StateLog, status: SimStatus | None) -> str:
    latest = states.latest
    if not latest:
        return "waiting for agents' state"
    modes = sorted({s.mode for s in latest.values()})
    silent = f", {len(status.silent)} not answering {status.silent}" \
        if status is not None and status.silent else ""
    return f"{len(latest)} agents {'/'.join(modes)}{silent}"


"""``fleet``: launch a fleet, change a running one, and the tools around it."""

from __future__ import annotations

import argparse
import sys
import time

import zenoh

from agentd.control.reference import DEFAULTS as REFERENCE_DEFAULTS
from agentd.control.reference import ReferenceError, check_reference
from bus.messages import FaultRule, Faults, Formation, Reference, Topology
from bus.node import Stopper, cli_main, fetch_configs, setup_logging
from bus.session import MEETING_POINT, add_zenoh_args, config_from_args, make_config
from scenarios import Scenario, ScenarioError, builtin_names, load, timeline
from tools.client import FleetClient
from tools.mcapio import RecordingError
from topology.formations import FORMATIONS, formation_offsets
from topology.graph import Graph, TopologyError
from topology.named import TOPOLOGIES, named_topology, pinning

APPLY_LEAD = 0.1  # s of sim time between publishing a change and applying it


def cmd_router(args: argparse.Namespace) -> int:
    """A Zenoh router on the meeting point, holding nothing but the rendezvous."""
    log = setup_logging("fleet-router", "info")
    listen = args.listen or [MEETING_POINT]
    stopper = Stopper()
    with zenoh.open(make_config(connect=args.connect or [], listen=listen, mode="router",
                                cfg=args.cfg, config_file=args.zenoh_config)):
        log.info("router listening on %s", ", ".join(listen))
        while not stopper.stopped:
            stopper.event.wait(0.5)
    return 0


def cmd_up(args: argparse.Namespace) -> int:
    from tools.launcher import run_up
    try:
        return run_up(args)
    except RuntimeError as exc:
        raise ValueError(str(exc)) from None


def _fleet_size(client: FleetClient, known: dict) -> int:
    if known.get("topology"):
        return known["topology"][-1].n
    st = client.wait_status(3.0)
    if st is None:
        raise ValueError("no fleet answers (no sim/status, no topology): is one running? "
                         "(fleet up)")
    return len(st.vehicles)


def _change(args: argparse.Namespace, build) -> int:
    """Common path of formation/topology/reference: build with the fleet's size and the next
    version, apply at --at (sim time) or a moment from now, publish."""
    with zenoh.open(config_from_args(args)) as session:
        client = FleetClient(session)
        known = fetch_configs(session)
        n = _fleet_size(client, known)
        version = max((m.version for ms in known.values() for m in ms), default=0) + 1
        t_now = client.sim_time() if args.at is None else 0.0
        t_apply = args.at if args.at is not None else t_now + APPLY_LEAD
        msg = build(n, version, t_apply, known)
        client.publish([msg])
        time.sleep(0.2)  # let zenoh flush before the session closes
        print(f"{type(msg).__name__.lower()} version {version} published, applies at "
              f"t={t_apply:.2f} s")
    return 0


def cmd_formation(args: argparse.Namespace) -> int:
    def build(n, version, t_apply, known):
        offsets = formation_offsets(args.name, n, args.spacing)
        alt = args.altitude
        if alt is None:
            alt = known["formation"][-1].altitude if known.get("formation") else 1.0
        return Formation(seq=0, t=t_apply, stamp=0, version=version, name=args.name,
                         offsets=offsets, altitude=alt, t_apply=t_apply)
    if args.name not in FORMATIONS:
        raise ValueError(f"unknown formation {args.name!r} (known: {', '.join(FORMATIONS)})")
    return _change(args, build)


def cmd_topology(args: argparse.Namespace) -> int:
    def build(n, version, t_apply, known):
        pins = pinning(_pin_arg(args.pin), n)
        if args.edges:
            g = Graph.build(n, _parse_edges(args.edges), pins)
        else:
            g = named_topology(args.name, n, pins)
        return Topology(seq=0, t=t_apply, stamp=0, version=version, name=args.name, n=n,
                        edges=list(g.edges), pinned=dict(g.pinned), t_apply=t_apply)
    if not args.edges and args.name not in TOPOLOGIES:
        raise ValueError(f"unknown topology {args.name!r} (known: {', '.join(TOPOLOGIES)}; "
                         "or --edges)")
    return _change(args, build)


def cmd_reference(args: argparse.Namespace) -> int:
    params: dict[str, float] = {}
    for item in args.params:
        k, sep, v = item.partition("=")
        try:
            params[k] = float(v)
        except ValueError:
            raise ValueError(f"reference parameter must be NAME=NUMBER, got {item!r}") from None
        if not sep:
            raise ValueError(f"reference parameter must be NAME=NUMBER, got {item!r}")

    def build(n, version, t_apply, known):
        full = check_reference(args.kind, params)
        if args.kind != "hold" and "t0" not in params:
            full["t0"] = t_apply
        return Reference(seq=0, t=t_apply, stamp=0, version=version, kind=args.kind,
                         params=full, t_apply=t_apply)
    check_reference(args.kind, params)
    return _change(args, build)


def cmd_scenario(args: argparse.Namespace) -> int:
    """Drive a running fleet through a scenario's timeline, starting a moment from now."""
    sc: Scenario = load(args.scenario)
    with zenoh.open(config_from_args(args)) as session:
        client = FleetClient(session)
        known = fetch_configs(session)
        n = sc.n_agents(args.n if args.n is not None else _fleet_size(client, known))
        base = max((m.version for ms in known.values() for m in ms), default=0)
        t0 = client.sim_time() + APPLY_LEAD
        msgs = timeline(sc, n, t0=t0, base_version=base)
        client.publish(msgs)
        print(f"scenario {sc.name}: {len(msgs)} changes published, t={t0:.2f} .. "
              f"{t0 + sc.duration:.2f} s")
        if args.no_wait:
            time.sleep(0.2)
            return 0
        stopper = Stopper()
        while not stopper.stopped and client.sim_time() < t0 + sc.duration:
            time.sleep(0.2)
        return 130 if stopper.stopped else 0


def _prob(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not 0.0 <= v <= 1.0:
        raise argparse.ArgumentTypeError(f"a probability is between 0 and 1, got {v}")
    return v


def _nonneg(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (v >= 0.0 and v < 1e6):
        raise argparse.ArgumentTypeError(f"must be >= 0, got {v}")
    return v


def _window(text: str) -> tuple[float, float]:
    a, sep, b = text.partition(":")
    try:
        t0, t1 = float(a), float(b)
    except ValueError:
        raise argparse.ArgumentTypeError(f"an outage is T0:T1 in sim seconds, got {text!r}") \
            from None
    if not sep or not t1 > t0:
        raise argparse.ArgumentTypeError(f"an outage is T0:T1 with T1 > T0, got {text!r}")
    return t0, t1


def _burst(text: str) -> tuple[float, float, float]:
    parts = text.split(":")
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        vals = []
    if len(vals) not in (2, 3) or not all(0.0 <= v <= 1.0 for v in vals):
        raise argparse.ArgumentTypeError("--burst is ENTER:LEAVE[:LOSS], probabilities "
                                         f"(Gilbert-Elliott), got {text!r}")
    return vals[0], vals[1], vals[2] if len(vals) == 3 else 1.0


def cmd_faults(args: argparse.Namespace) -> int:
    """Set or clear link-fault rules on a running fleet (a new fleet/faults version)."""
    with zenoh.open(config_from_args(args)) as session:
        client = FleetClient(session)
        known = fetch_configs(session)
        version = max((m.version for ms in known.values() for m in ms), default=0) + 1
        current = known.get("faults", [])
        rules = list(current[-1].rules) if current and args.action == "set" and not \
            args.replace else []
        seed = current[-1].seed if current else 0
        if args.action == "set":
            enter, leave, bloss = args.burst or (0.0, 1.0, 1.0)
            rules.append(FaultRule(link=args.link, src=args.src, dst=args.dst, loss=args.loss,
                                   burst_enter=enter, burst_leave=leave, burst_loss=bloss,
                                   delay_ms=args.delay, jitter_ms=args.jitter,
                                   duplicate=args.duplicate, outages=args.outage or []))
        if args.seed is not None:
            seed = args.seed
        t_apply = args.at if args.at is not None else client.sim_time() + APPLY_LEAD
        msg = Faults(seq=0, t=t_apply, stamp=0, version=version, rules=rules, seed=seed,
                     t_apply=t_apply)
        client.publish([msg])
        time.sleep(0.2)
        print(f"faults version {version}: {len(rules)} rule(s), applies at t={t_apply:.2f} s")
    return 0


def _pin_arg(pin: str):
    if pin in ("leader", "all", "none"):
        return pin
    out = {}
    for part in pin.split(","):
        k, _, v = part.partition("=")
        try:
            out[int(k)] = float(v or 1.0)
        except ValueError:
            raise ValueError(f"--pin takes leader, all, none or ID[=B],...; got {pin!r}") from None
    return out


def _parse_edges(text: str) -> list[tuple[int, int]]:
    """'1>0,2>1,0>2' (j>i: i listens to j)."""
    edges = []
    for part in text.split(","):
        j, sep, i = part.partition(">")
        if not sep or not j.strip().isdigit() or not i.strip().isdigit():
            raise ValueError(f"--edges takes J>I,... (i listens to j); bad part {part!r}")
        edges.append((int(j), int(i)))
    return edges


def cmd_record(args: argparse.Namespace) -> int:
    from tools.recorder import run_record
    args.gains_json = None
    return run_record(args)


def cmd_replay(args: argparse.Namespace) -> int:
    from tools.replay import run_replay
    return run_replay(args)


def cmd_plot(args: argparse.Namespace) -> int:
    from tools.plot import run_plot
    return run_plot(args)


def cmd_report(args: argparse.Namespace) -> int:
    from tools.report import run_report
    return run_report(args)


def cmd_recover(args: argparse.Namespace) -> int:
    from tools.mcapio import recover
    n = recover(args.file, args.output)
    print(f"recovered {n} messages from {args.file} into {args.output}")
    return 0


def cmd_dash(args: argparse.Namespace) -> int:
    from tools.dash.app import run_dash
    return run_dash(args)


def cmd_bench(args: argparse.Namespace) -> int:
    from tools.bench import run_bench
    return run_bench(args)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="fleet",
        description="fleetform: fly a fleet of simulated quadrotors in formation, one process "
                    "per agent, over Zenoh.",
        epilog="Each command has its own --help. Scenarios shipped: "
               + ", ".join(builtin_names()))
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    r = sub.add_parser("router", help="hold the fleet's meeting point (a zenoh router)",
                       description="A zenoh router on the meeting point (default "
                                   f"{MEETING_POINT}); 'fleet up' starts one itself.")
    add_zenoh_args(r)
    r.set_defaults(func=cmd_router)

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
    u.add_argument("--duration", type=float, default=None,
                   help="sim seconds to fly (default: the scenario's)")
    u.add_argument("--meeting", default=MEETING_POINT, metavar="ENDPOINT",
                   help=f"meeting point the fleet's router listens on (default {MEETING_POINT})")
    u.add_argument("--no-router", action="store_true",
                   help="join a router already holding --meeting (e.g. 'fleet router') instead "
                        "of starting one")
    u.add_argument("--log-dir", default=None,
                   help="write each process's log there (default: a new temporary folder)")
    u.add_argument("--start-timeout", type=float, default=30.0,
                   help="s to wait for the agents to come up (default 30)")
    u.add_argument("--record", default=None, metavar="FILE.mcap",
                   help="record every message of the run (started before the fleet)")
    u.add_argument("--loss", type=_prob, default=0.0, metavar="P",
                   help="loss probability on every agent-to-agent link from the start")
    u.add_argument("--delay", type=_nonneg, default=0.0, metavar="MS",
                   help="delay on every agent-to-agent link, ms of sim time")
    u.add_argument("--jitter", type=_nonneg, default=0.0, metavar="MS",
                   help="uniform +-jitter on that delay, ms")
    u.add_argument("--fault-seed", type=int, default=0, help="seed of the link faults")
    u.add_argument("--dash", action="store_true", help="show the live dashboard while flying")
    u.add_argument("-q", "--quiet", action="store_true", help="no progress output")
    u.set_defaults(func=cmd_up)

    def change_parser(name: str, help_: str) -> argparse.ArgumentParser:
        c = sub.add_parser(name, help=help_, description=help_ + ". Applies on the same sim "
                           "tick in every agent: --at T, or a moment after now.")
        c.add_argument("--at", type=float, default=None, metavar="T",
                       help="sim time at which it applies (default: now + 0.1 s)")
        add_zenoh_args(c)
        return c

    f = change_parser("formation", "change the running fleet's formation")
    f.add_argument("name", help=f"one of: {', '.join(FORMATIONS)}")
    f.add_argument("--spacing", type=float, default=1.0, help="m between agents (default 1)")
    f.add_argument("--altitude", type=float, default=None, help="m (default: keep)")
    f.set_defaults(func=cmd_formation)

    t = change_parser("topology", "change the running fleet's communication graph")
    t.add_argument("name", help=f"one of: {', '.join(TOPOLOGIES)} (or a label with --edges)")
    t.add_argument("--pin", default="leader",
                   help="who sees the reference: leader (agent 0), all, none, or ID[=B],...")
    t.add_argument("--edges", default=None, metavar="J>I,...",
                   help="explicit directed edges instead of a named graph")
    t.set_defaults(func=cmd_topology)

    rf = change_parser("reference", "change the leader's reference trajectory")
    rf.add_argument("kind", choices=list(REFERENCE_DEFAULTS),
                    help="; ".join(f"{k}: {', '.join(v)}" for k, v in REFERENCE_DEFAULTS.items()))
    rf.add_argument("params", nargs="*", metavar="NAME=VALUE",
                    help="parameters, e.g. radius=2 period=20 (t0 defaults to when it applies)")
    rf.set_defaults(func=cmd_reference)

    fl = sub.add_parser("faults", help="inject link faults into a running fleet",
                        description="Set (added to the active rules, or --replace) or clear "
                                    "link-fault rules. Links: state (agent J -> agent I), "
                                    "sensor (simd -> agent I), cmd (agent J -> simd).")
    fls = fl.add_subparsers(dest="action", required=True, metavar="ACTION")
    fs = fls.add_parser("set", help="add a fault rule")
    fs.add_argument("--from", dest="src", type=int, default=None, metavar="J",
                    help="sending agent (default: any)")
    fs.add_argument("--to", dest="dst", type=int, default=None, metavar="I",
                    help="receiving agent (default: any)")
    fs.add_argument("--link", choices=["state", "sensor", "cmd"], default="state")
    fs.add_argument("--loss", type=_prob, default=0.0, metavar="P")
    fs.add_argument("--burst", type=_burst, default=None, metavar="ENTER:LEAVE[:LOSS]",
                    help="Gilbert-Elliott burst loss: P(good->bad), P(bad->good), loss when bad")
    fs.add_argument("--delay", type=_nonneg, default=0.0, metavar="MS")
    fs.add_argument("--jitter", type=_nonneg, default=0.0, metavar="MS")
    fs.add_argument("--duplicate", type=_prob, default=0.0, metavar="P")
    fs.add_argument("--outage", type=_window, action="append", metavar="T0:T1",
                    help="lose everything between these sim times (repeatable)")
    fs.add_argument("--replace", action="store_true", help="drop the rules active so far")
    fs.add_argument("--seed", type=int, default=None, help="seed of every random draw")
    fs.add_argument("--at", type=float, default=None, metavar="T")
    add_zenoh_args(fs)
    fc = fls.add_parser("clear", help="remove every fault rule")
    fc.add_argument("--seed", type=int, default=None)
    fc.add_argument("--at", type=float, default=None, metavar="T")
    add_zenoh_args(fc)
    fl.set_defaults(func=cmd_faults)

    s = sub.add_parser("scenario", help="drive a running fleet through a scenario",
                       description="Publish a scenario's timeline to a running fleet, starting "
                                   "a moment from now, and wait until it has been flown.")
    s.add_argument("scenario", metavar="NAME|FILE")
    s.add_argument("-n", type=int, default=None, help="fleet size (default: the fleet's)")
    s.add_argument("--no-wait", action="store_true", help="publish and return")
    add_zenoh_args(s)
    s.set_defaults(func=cmd_scenario)

    rec = sub.add_parser("record", help="record every fleet message to MCAP",
                         description="Record every message on fleet/** and sim/** plus "
                                     "liveliness changes to an MCAP file (one channel per key, "
                                     "JSON with jsonschema schemas, Foxglove-ready). Stops "
                                     "cleanly on Ctrl-C/SIGTERM; flushed every second.")
    rec.add_argument("-o", "--output", required=True, metavar="FILE.mcap")
    rec.add_argument("--duration", type=float, default=None, help="stop after S wall seconds")
    rec.add_argument("--scenario", default=None, help="scenario name for the metadata")
    rec.add_argument("-q", "--quiet", action="store_true", help="no status line")
    add_zenoh_args(rec)
    rec.set_defaults(func=cmd_record)

    rp = sub.add_parser("replay", help="re-publish a recording",
                        description="Re-publish a recording's payloads byte for byte on their "
                                    "keys with the recorded timing; space pauses on a TTY.")
    rp.add_argument("file", metavar="FILE.mcap")
    rp.add_argument("--rate", type=float, default=1.0, help="speed factor (default 1)")
    rp.add_argument("--loop", action="store_true", help="start again at the end")
    rp.add_argument("--start-offset", type=float, default=0.0, metavar="S",
                    help="skip the first S seconds")
    rp.add_argument("--topics", nargs="+", metavar="PATTERN",
                    help="only keys matching these shell patterns, e.g. 'fleet/*/state'")
    rp.add_argument("--prefix", default="", metavar="P",
                    help="publish under P + key, e.g. 'replay/' (default: the recorded keys)")
    rp.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    add_zenoh_args(rp)
    rp.set_defaults(func=cmd_replay)

    pl = sub.add_parser("plot", help="figures from a recording (like the paper's 1 and 3)")
    pl.add_argument("file", metavar="FILE.mcap")
    pl.add_argument("-o", "--output", required=True, metavar="FIG.png")
    pl.set_defaults(func=cmd_plot)

    rr = sub.add_parser("report", help="per-phase and per-link figures of a recording")
    rr.add_argument("file", metavar="FILE.mcap")
    rr.add_argument("--json", action="store_true", help="JSON instead of tables")
    rr.set_defaults(func=cmd_report)

    d = sub.add_parser("dash", help="live terminal dashboard of a fleet (or a replay)",
                       description="A rich live dashboard: fleet table, link matrix, map, sim "
                                   "status, formation/reference/faults, events. Attaches to a "
                                   "running fleet or a 'fleet replay' (--prefix).")
    d.add_argument("--refresh", type=float, default=10.0, help="frames per second (default 10)")
    d.add_argument("--prefix", default="", help="watch keys under this prefix (a replay's)")
    d.add_argument("--full-states", action="store_true",
                   help="watch every agent's fleet/<id>/state instead of its 10 Hz "
                        "fleet/<id>/view (done by itself when agents publish no view)")
    d.add_argument("--state-rate", type=float, default=20.0, metavar="HZ",
                   help="with full states: states per second taken from each agent (zenoh "
                        "downsampling; 0 = all; default 20)")
    d.add_argument("--plain", action="store_true",
                   help="no TTY needed: print a text table periodically")
    d.add_argument("--plain-every", type=float, default=2.0, metavar="S",
                   help="seconds between plain reports (default 2)")
    d.add_argument("--duration", type=float, default=None, help="stop after S seconds")
    d.add_argument("--svg", default=None, metavar="FILE.svg",
                   help="at the end, save the last frame as an SVG screenshot")
    d.add_argument("--width", type=int, default=130, help="SVG width in columns")
    d.add_argument("--height", type=int, default=38, help="SVG height in rows")
    add_zenoh_args(d)
    d.set_defaults(func=cmd_dash)

    mc = sub.add_parser("mcap", help="MCAP file tools")
    mcs = mc.add_subparsers(dest="mcap_command", required=True, metavar="COMMAND")
    rv = mcs.add_parser("recover", help="rewrite a recording cut by a crash",
                        description="Rewrite a recording cut by a crash (kill -9) into a valid "
                                    "indexed MCAP file, keeping every complete chunk.")
    rv.add_argument("file", metavar="BROKEN.mcap")
    rv.add_argument("-o", "--output", required=True, metavar="FIXED.mcap")
    rv.set_defaults(func=cmd_recover)

    b = sub.add_parser("bench", help="measure and write BENCHMARKS.md",
                       description="Benchmarks: control step time, sensor-to-command latency "
                                   "vs a zenoh echo, lockstep speed, memory per agent.")
    b.add_argument("-o", "--output", default="BENCHMARKS.md")
    b.add_argument("--quick", action="store_true", help="shorter runs")
    b.add_argument("--port-base", type=int, default=17800,
                   help="loopback ports used from here on (default 17800)")
    b.set_defaults(func=cmd_bench)
    return p


def _run(args: argparse.Namespace) -> int:
    try:
        return args.func(args)
    except (ScenarioError, TopologyError, ReferenceError, RecordingError) as exc:
        raise ValueError(str(exc)) from None


def main(argv: list[str] | None = None) -> int:
    return cli_main(_run, build_parser(), argv if argv is not None else sys.argv[1:])


if __name__ == "__main__":
    raise SystemExit(main())

"""``fleet bench``: measure the figures of BENCHMARKS.md on this machine and write them.

Measured, never assumed:

- the control step of one agent, in-process;
- realtime, N = 3, one process per agent: sensor-to-command latency (simd's own measure)
  beside a Zenoh echo run during the same flight on the same router, twice: on Zenoh's
  default runtime settings (the target's reference: a plain Zenoh program) and on the
  fleet's (``bus/session.py`` ``ZENOH_RUNTIME``);
- scale, realtime (ring scenario at 100 Hz, recorder on) for N = 10 / 30 / 100: the share of
  state intervals above 15 ms (from each agent's own stamps, read back from the recording),
  sensor-to-command latency p50 / p99 over the whole run, CPU and memory per agent, and
  whether the recording holds every message;
- scale, lockstep for N = 3 (paper) / 10 / 100 (ring), recorder on, beside the bare floor
  of a one-process-per-agent zenoh lockstep of the same shape measured in the same run;
- memory per additional hosted agent; the recorder under synthetic load; the dashboard.

Every process runs on its own loopback port under the fleet harness and is stopped by PID.
Run it alone: two fleets on two cores measure each other.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from importlib.metadata import version
from pathlib import Path

import numpy as np
import zenoh
from rich.console import Console
from rich.progress import Progress

from fleetform.agentd.core import AgentCore
from fleetform.bus import keys
from fleetform.bus.messages import DecodeError, SimStatus, State, decode
from fleetform.bus.session import make_config, place_process
from fleetform.bus.signing import profile_signer
from fleetform.scenarios import scenario as scenarios
from fleetform.scenarios.scenario import timeline
from fleetform.tools.client import FleetClient
from fleetform.tools.harness import Fleet, Supervisor, module_argv, on_cpus
from fleetform.tools.launcher import host_groups, placement
from fleetform.tools.mcapio import records, vehicle_messages
from fleetform.tools.recorder import behind_in_last_line

ECHO_PING, ECHO_PONG = "bench/echo/ping", "bench/echo/pong"
LATE_MS = 15.0  # a state interval above this is a miss (nominal 10 ms at 100 Hz)
# realtime N = 3: rounds of the fleet alone, then the echo, each ratio from its own round
PAIRED_ROUNDS = 4
PAIRED_ECHO_S = 3.0
PAIRED_FLEET_S = 4.0  # > 1000 commands at N = 3 (sim/status's latency covers the last 1000)


# what a full run measures, in this order (``--only`` takes any of them)
PARTS = ["step", "latency", "realtime", "lockstep", "memory", "secure", "recorder", "dash",
         "foxglove"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    b = sub.add_parser("bench", help="measure and write BENCHMARKS.md",
                       description="Benchmarks: control step, sensor-to-command latency vs a "
                                   "zenoh echo, realtime and lockstep at N = 3 .. 100 beside "
                                   "the bare zenoh lockstep floor, memory per agent, recorder "
                                   "and dashboard cost. Run it alone: two fleets on two cores "
                                   "measure each other.")
    b.add_argument("-o", "--output", default="BENCHMARKS.md")
    b.add_argument("--quick", action="store_true", help="shorter runs")
    b.add_argument("--port-base", type=int, default=17800,
                   help="loopback ports used from here on (default 17800)")
    b.add_argument("--only", nargs="+", metavar="PART", default=None,
                   choices=PARTS,
                   help="measure only these parts (the rest of an earlier run's figures are "
                        "kept from OUTPUT.json)")
    b.set_defaults(func=run_bench)


# -- small measures ------------------------------------------------------------------------
def control_step_us(ticks: int = 3000) -> tuple[float, float]:
    """p50, p99 of AgentCore.step over the paper scenario (3 agents), microseconds."""
    # here, not at the top: numba's import costs every fleet command 0.3 s at start-up
    from fleetform.simd.physics import Physics, spawn_from

    sc = scenarios.load("paper")
    phys = Physics(spawn_from(None, 3, sc.fleet.seed, sc.fleet.area))
    agents = [AgentCore(i) for i in range(3)]
    for m in timeline(sc, 3):
        for a in agents:
            a.book.add(m)
    prev: dict = {}
    times = []
    for _ in range(ticks):
        states = {}
        for a in agents:
            s = phys.sensor(a.id)
            t0 = time.perf_counter_ns()
            cmd, st = a.step(s, prev)
            times.append(time.perf_counter_ns() - t0)
            phys.apply(cmd)
            states[a.id] = st
        prev = states
        phys.advance()
    p50, p99 = np.percentile(times, [50, 99]) / 1e3
    return float(p50), float(p99)


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


class StatusWatch:
    def __init__(self, session: zenoh.Session) -> None:
        self.last: SimStatus | None = None
        self._sub = session.declare_subscriber(keys.SIM_STATUS, self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        try:
            self.last = decode(sample.payload.to_bytes(), SimStatus)
        except DecodeError:
            return


# -- a fleet under the harness -------------------------------------------------------------
def fly(port: int, n: int, scenario: str, clock: str, sim_seconds: float, log_dir: Path,
        per_process: int | None = None, record: Path | None = None,
        during: Callable[[zenoh.Session, Supervisor], object] | None = None,
        secure: Path | None = None) -> dict:
    """Router, (recorder), agents as ``fleet up`` hosts them, the scenario confirmed, simd
    for ``sim_seconds``. Returns simd's final status and the agents' CPU and memory;
    ``during(session, kids)`` runs while it flies; ``secure``: with that profile."""
    ep = f"{'tls' if secure else 'tcp'}/127.0.0.1:{port}"
    sc = scenarios.load(scenario)
    msgs = timeline(sc, n)
    groups = host_groups(n, per_process)
    out: dict = {"n": n, "processes": len(groups)}
    conf = make_config(connect=[ep], tls=bool(secure),
                       config_file=str(secure / "operator.json5") if secure else None)
    # placed as fleet up places it: this process and what it starts on the observers' CPUs
    place = placement(groups, os.sched_getaffinity(0))
    out["placed"] = any(place.hosts)
    with on_cpus(place.observers), Supervisor(log_dir) as kids, zenoh.open(conf) as session:
        fleet = Fleet(kids, session, ep, timeout=120, secure=str(secure) if secure else None)
        try:
            fleet.router()
            if record is not None:
                fleet.recorder(str(record))
            watch = StatusWatch(session)
            hosts = fleet.start_agents(groups, cpus=place.hosts)
            fleet.wait_agents(range(n))
            client = FleetClient(session, profile_signer(secure))
            fleet.confirm(lambda: client.publish(msgs), {m.version for m in msgs}, range(n))
            pids = [kids.procs[h].pid for h in hosts]
            cpu0, wall0 = sum(_cpu_s(p) for p in pids), time.monotonic()
            fleet.simd("-n", str(n), "--scenario", scenario, "--clock", clock, "--duration",
                       str(sim_seconds), cpus=place.simd)
            extra = during(session, kids) if during else None
            rss = [_rss_mb(p) for p in pids]
            if kids.procs["simd"].wait(max(600.0, sim_seconds * 30)) != 0:
                raise RuntimeError(f"simd failed, see {log_dir}/simd.log")
            cpu1, wall1 = sum(_cpu_s(p) for p in pids), time.monotonic()
            time.sleep(0.3)  # simd's final status, published as it stops
            st = watch.last
            out.update(rtf=st.rtf if st else float("nan"),
                       latency_p50_ms=st.cmd_latency_p50_ms if st else float("nan"),
                       latency_p99_ms=st.cmd_latency_p99_ms if st else float("nan"),
                       cpu_per_agent_pct=100.0 * (cpu1 - cpu0) / (wall1 - wall0) / n,
                       rss_mb=rss, rss_per_agent_mb=sum(rss) / n, extra=extra)
        finally:
            fleet.stop()
    return out


def recording_figures(path: Path, n: int) -> dict:
    """From a recording: the share of state intervals above LATE_MS (each agent's own
    stamps, consecutive states), and whether every per-agent key is contiguous by seq."""
    stamps: dict[int, list[int]] = {}
    seqs: dict[str, list[int]] = {}
    for r in records(path):
        seqs.setdefault(r.topic, []).append(r.sequence)
        if r.topic.endswith("/state"):
            st = decode(r.data, State)
            stamps.setdefault(st.id, []).append(st.stamp)
    intervals = np.concatenate([np.diff(np.array(s, float)) / 1e6 for s in stamps.values()
                                if len(s) > 1]) if stamps else np.array([])
    keyed = [k for k in seqs if k.split("/")[-1] in ("state", "sensor", "cmd")]
    lossless = len(stamps) == n and all(
        seqs[k] == list(range(seqs[k][0], seqs[k][0] + len(seqs[k]))) for k in keyed)
    per_vehicle: dict[int, int] = {}
    for m in vehicle_messages(records(path), "cmd"):
        per_vehicle[m.id] = per_vehicle.get(m.id, 0) + 1
    return {"late_pct": float(np.mean(intervals > LATE_MS) * 100) if intervals.size else 0.0,
            "interval_p99_ms": float(np.percentile(intervals, 99)) if intervals.size else 0.0,
            "lossless": lossless, "states": int(sum(len(s) for s in stamps.values())),
            "commands": int(sum(per_vehicle.values()))}


def recorder_behind_s(log: Path) -> float | None:
    """The most a recorder fell behind the fleet, from the last line of its log (None: it
    wrote none, e.g. it was killed)."""
    try:
        return behind_in_last_line(log.read_text(errors="replace"))
    except OSError:
        return None


def realtime_scale(port: int, n: int, seconds: float, log_dir: Path) -> dict:
    rec = log_dir / f"realtime{n}.mcap"
    res = fly(port, n, "ring", "realtime", seconds, log_dir / f"rt{n}", record=rec)
    res.update(recording_figures(rec, n))
    # past its buffer a recorder behind makes the publishers wait: read late states with it
    res["recorder_behind_s"] = recorder_behind_s(log_dir / f"rt{n}" / "recorder.log")
    rec.unlink(missing_ok=True)
    return res


def median_run(runs: int, measure: Callable[[], dict], key: str = "rtf",
               also: tuple[str, ...] = ()) -> dict:
    """``measure()`` run ``runs`` times one after another: the run of median ``key``, with
    every run's ``key`` as ``<key>_runs`` (a lockstep run of a few wall seconds moves by
    10-20 % from one to the next on a shared 2-core VM, a realtime N = 100 run's reaction
    p50 by as much; the median of three is steadier than any one, and the range says how
    steady), and likewise every run's value of each of ``also`` (sorted: the chosen run's
    need not be their median). ``lossless``, where measured, is that of every run."""
    done = [measure() for _ in range(runs)]
    done.sort(key=lambda r: r[key])
    out = dict(done[len(done) // 2])
    out[f"{key}_runs"] = [r[key] for r in done]
    for k in also:
        out[f"{k}_runs"] = sorted(r[k] for r in done)
    if "lossless" in out:
        out["lossless"] = all(r["lossless"] for r in done)
    return out


def lockstep_scale(port: int, n: int, seconds: float, log_dir: Path) -> dict:
    rec = log_dir / f"lockstep{n}.mcap"
    res = fly(port, n, "paper" if n == 3 else "ring", "lockstep", seconds,
              log_dir / f"ls{n}", record=rec)
    res.update(recording_figures(rec, n))
    rec.unlink(missing_ok=True)
    return res


# -- the bare floor and the echo -----------------------------------------------------------
FLOOR_PAYLOAD = b"x" * 300


def floor_agent(i: int, n: int, endpoint: str) -> int:
    """One agent of the floor: answers its sensor in its callback with a command and a state,
    after draining its two ring neighbours' states (no control law, no physics)."""
    with zenoh.open(make_config(connect=[endpoint])) as s:
        cmd = s.declare_publisher(f"floor/{i}/cmd")
        state = s.declare_publisher(f"floor/{i}/state")
        ring = [s.declare_subscriber(f"floor/{(i + k) % n}/state", zenoh.handlers.RingChannel(64))
                for k in (1, n - 1)]

        def on_sensor(_sample: zenoh.Sample) -> None:
            for sub in ring:
                while sub.try_recv() is not None:
                    pass
            cmd.put(FLOOR_PAYLOAD)
            state.put(FLOOR_PAYLOAD)

        s.declare_subscriber(f"floor/{i}/sensor", on_sensor)
        s.liveliness().declare_token(f"floor/alive/{i}")
        while True:
            time.sleep(1.0)


def floor_rtf(port: int, n: int, ticks: int, log_dir: Path, cpu: int | None = None,
              zenoh_defaults: bool = True) -> float:
    """Ticks per second / 100 of the bare one-process-per-agent zenoh lockstep: each tick
    one 300-byte sensor per agent, every agent's answer awaited (the shape of
    ``lockstep_floor.py``, which the project was given to compare against). Its sim is a
    process of its own that starts the agents, as the script's is (not this one, whose
    other threads would share its CPU). ``cpu``: every process of it on that CPU;
    ``zenoh_defaults``: on Zenoh's default runtimes, as the script runs, else on the ones
    this process has (the fleet's)."""
    logs = log_dir / f"floor{n}{'' if cpu is None else '-cpu'}{'' if zenoh_defaults else '-rt'}"
    logs.mkdir(parents=True, exist_ok=True)
    argv = module_argv("tools.bench", "floor-sim", str(n), str(ticks), str(port),
                       str(-1 if cpu is None else cpu), str(logs))
    done = subprocess.run(argv, capture_output=True, text=True, timeout=120 + ticks / 10,
                          env=_reference_env(zenoh_defaults), process_group=0)
    (logs / "sim.log").write_text(done.stderr)
    if done.returncode != 0:
        raise RuntimeError(f"the floor N={n} failed, see {logs}")
    return float(done.stdout.split()[-1])


def floor_sim(n: int, ticks: int, port: int, cpu: int, log_dir: str) -> int:
    """The floor's sim (``floor_rtf``): prints its real-time factor as its last word."""
    place_process({cpu} if cpu >= 0 else None)  # before its session and agents: inherited
    print(f"{_floor_rtf(port, n, ticks, Path(log_dir)):.3f}")
    return 0


def _floor_rtf(port: int, n: int, ticks: int, log_dir: Path) -> float:
    ep = f"tcp/127.0.0.1:{port}"
    with Supervisor(log_dir) as kids, \
            zenoh.open(make_config(connect=[], listen=[ep])) as s:
        for i in range(n):
            kids.module(f"floor{i}", "tools.bench", "floor-agent", str(i), str(n), ep)
        count, done, lock = [0], threading.Event(), threading.Lock()

        def on_cmd(_sample: zenoh.Sample) -> None:
            with lock:
                count[0] += 1
                if count[0] == n:
                    done.set()
        s.declare_subscriber("floor/*/cmd", on_cmd)
        sensors = [s.declare_publisher(f"floor/{i}/sensor") for i in range(n)]
        alive = set()
        s.liveliness().declare_subscriber("floor/alive/*", lambda smp: alive.add(
            str(smp.key_expr)), history=True)
        deadline = time.monotonic() + 60
        while (len(alive) < n or not all(p.matching_status.matching for p in sensors)) \
                and time.monotonic() < deadline:
            time.sleep(0.05)
        # as the reference script does: let the agents link to each other directly, or
        # their ring states go through this process for a while
        time.sleep(3.0)
        t0, done_ticks = time.perf_counter(), 0
        for _ in range(ticks):
            done.clear()
            count[0] = 0
            for p in sensors:
                p.put(FLOOR_PAYLOAD)
            if not done.wait(2.0):
                break
            done_ticks += 1
        return done_ticks / (time.perf_counter() - t0) / 100.0


def echo_main(endpoint: str) -> int:
    """The far end of the echo benchmark: republish every ping as a pong."""
    with zenoh.open(make_config(connect=[endpoint])) as s:
        pub = s.declare_publisher(ECHO_PONG, express=True, priority=zenoh.Priority.REAL_TIME)
        s.declare_subscriber(ECHO_PING, lambda smp: pub.put(smp.payload.to_bytes()))
        while True:
            time.sleep(1.0)


def _reference_env(zenoh_defaults: bool) -> dict[str, str]:
    """The environment of a reference (the floor, the echo): this process's, without
    ``ZENOH_RUNTIME`` if it is to run on Zenoh's defaults, as a plain Zenoh program does."""
    env = dict(os.environ)
    if zenoh_defaults:
        env.pop("ZENOH_RUNTIME", None)
    return env


def echo_ping_main(endpoint: str, seconds: float) -> int:
    """The near end of the echo benchmark: prints its round trips (us) as JSON."""
    with zenoh.open(make_config(connect=[endpoint])) as s:
        print(json.dumps(_ping(s, seconds)))
    return 0


def echo_rtts(kids: Supervisor, ep: str, seconds: float, zenoh_defaults: bool) -> list[float]:
    """Round trips (us) between two processes of their own, both on the runtime settings
    this process has (the fleet's: ``set_zenoh_runtime``) or, ``zenoh_defaults``, on
    Zenoh's own (no ``ZENOH_RUNTIME``)."""
    env = _reference_env(zenoh_defaults)
    far = "echo-zenoh" if zenoh_defaults else "echo"
    kids.start(far, module_argv("tools.bench", "echo", ep), env=env)
    try:
        done = subprocess.run(module_argv("tools.bench", "echo-ping", ep, str(seconds)),
                              env=env, capture_output=True, text=True, process_group=0,
                              timeout=seconds + 60)
    finally:
        kids.stop([far])
    if done.returncode != 0:
        raise RuntimeError(f"the echo's pinger failed: {done.stderr.strip()[-300:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def _ping(session: zenoh.Session, seconds: float) -> list[float]:
    """Round trips of a 280-byte ping at 100 Hz to ``echo_main``, microseconds."""
    got = threading.Event()
    rtts: list[float] = []
    sent = [0]
    session.declare_subscriber(ECHO_PONG, lambda s: (
        rtts.append((time.perf_counter_ns() - sent[0]) / 1e3), got.set()))
    pub = session.declare_publisher(ECHO_PING, express=True, priority=zenoh.Priority.REAL_TIME)
    deadline = time.monotonic() + 20
    while not pub.matching_status.matching and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.5)
    rtts.clear()
    end = time.monotonic() + seconds
    next_t = time.monotonic()
    while time.monotonic() < end:
        got.clear()
        sent[0] = time.perf_counter_ns()
        pub.put(b"x" * 280)
        got.wait(0.05)
        next_t += 0.01
        time.sleep(max(next_t - time.monotonic(), 0))
    return rtts


def wakeup_cpu_us(samples: int = 300, period: float = 0.01) -> float:
    """CPU time a thread spends per sample blocked in a zenoh FIFO receive, fed one empty
    sample every ``period`` s by another thread of the same session: the price of waking an
    idle thread, which every realtime tick pays several times over (one per process and hop)
    and a busy lockstep loop mostly does not."""
    with zenoh.open(make_config(connect=[], listen=[])) as s:
        sub = s.declare_subscriber("bench/wake", zenoh.handlers.FifoChannel(64))

        def feed() -> None:
            for _ in range(samples):
                time.sleep(period)
                s.put("bench/wake", b"x", allowed_destination=zenoh.Locality.SESSION_LOCAL)
        feeder = threading.Thread(target=feed, daemon=True)
        t0 = time.thread_time()
        feeder.start()
        for _ in range(samples):
            sub.recv()
        used = time.thread_time() - t0
        feeder.join()
    return used / samples * 1e6


def paired_ratio(pairs: list[tuple[float, float]]) -> tuple[float, float, float]:
    """Median, lowest and highest of fleet / echo over rounds of (fleet p50, echo p50)."""
    ratios = sorted(f / e for f, e in pairs)
    return float(np.median(ratios)), ratios[0], ratios[-1]


def realtime_latency(port: int, seconds: float, log_dir: Path,
                     rounds: int = PAIRED_ROUNDS) -> dict:
    """N = 3, one process per agent, realtime paper: simd's latency beside the echo.

    Over the whole flight (both echoes run during it), and in ``rounds`` paired rounds: the
    fleet alone for PAIRED_FLEET_S (simd's status then gives the p50 of its last 1000
    commands), then the echo for PAIRED_ECHO_S. This VM's speed drifts by a factor of two
    within minutes, so a ratio of two figures taken seconds apart says more about the fleet
    than one of two taken half a minute apart."""
    ep = f"tcp/127.0.0.1:{port}"
    box: dict = {}

    def during(session: zenoh.Session, kids: Supervisor) -> None:
        watch = StatusWatch(session)
        time.sleep(3.0)  # take-off transients are not the steady latency
        box["zenoh"] = echo_rtts(kids, ep, seconds, zenoh_defaults=True)
        box["fleet"] = echo_rtts(kids, ep, seconds, zenoh_defaults=False)
        pairs = []
        for _ in range(rounds):
            time.sleep(PAIRED_FLEET_S)
            fleet_p50 = watch.last.cmd_latency_p50_ms if watch.last else float("nan")
            echo = echo_rtts(kids, ep, PAIRED_ECHO_S, zenoh_defaults=True)
            pairs.append((fleet_p50, float(np.median(echo)) / 1e3))
        box["pairs"] = pairs
        if kids.procs["simd"].poll() is not None:
            raise RuntimeError("the fleet landed before every echo was measured")
    # the flight outlasts the echoes, each with a few seconds to start and link
    res = fly(port, 3, "paper", "realtime",
              2 * seconds + 16.0 + rounds * (PAIRED_FLEET_S + PAIRED_ECHO_S + 4.0),
              log_dir / "latency", per_process=1, during=during)
    echo50, echo99 = np.percentile(box["zenoh"], [50, 99]) / 1e3
    fleet50, fleet99 = np.percentile(box["fleet"], [50, 99]) / 1e3
    res.update(echo_p50_ms=float(echo50), echo_p99_ms=float(echo99),
               echo_samples=len(box["zenoh"]), echo_fleet_p50_ms=float(fleet50),
               echo_fleet_p99_ms=float(fleet99), paired=box["pairs"],
               echo_ratio=res["latency_p50_ms"] / float(echo50),
               wakeup_cpu_us=wakeup_cpu_us())
    return res


def security_cost(port: int, seconds: float, log_dir: Path, rounds: int = 3) -> dict:
    """The paper, N = 3, plain and with the security profile, one after the other in this
    run: lockstep speed and realtime sensor-to-command latency (no recorder). ``rounds``
    pairs, the one of median realtime ratio reported, with every pair's ratios
    (``rt_ratio_runs``, ``ls_ratio_runs``): one 20 s flight's p50 moves by a fifth or more
    from one to the next here, so a ratio of two single flights moved by as much."""
    from fleetform.tools.launcher import host_groups as groups
    from fleetform.tools.secure import DEFAULT_ADDRESSES, init

    prof = log_dir / "profile"
    init(prof, 3, groups(3), DEFAULT_ADDRESSES, f"tls/127.0.0.1:{port}")

    def pair() -> dict:
        out: dict = {}
        for k, (name, sec) in enumerate((("plain", None), ("secure", prof))):
            ls = fly(port + 2 * k, 3, "paper", "lockstep", 45.0, log_dir / f"sec-ls-{name}",
                     secure=sec)
            rt = fly(port + 2 * k + 1, 3, "paper", "realtime", seconds,
                     log_dir / f"sec-rt-{name}", secure=sec)
            out[name] = {"lockstep_rtf": ls["rtf"], "latency_p50_ms": rt["latency_p50_ms"],
                         "latency_p99_ms": rt["latency_p99_ms"]}
        out["rt_ratio"] = out["secure"]["latency_p50_ms"] / out["plain"]["latency_p50_ms"]
        out["ls_ratio"] = out["plain"]["lockstep_rtf"] / out["secure"]["lockstep_rtf"]
        return out
    return median_run(rounds, pair, key="rt_ratio", also=("ls_ratio",))


# -- memory per hosted agent ---------------------------------------------------------------
def memory_per_hosted_agent(port: int, log_dir: Path, k: int = 50) -> dict:
    """RSS of an agentd hosting one agent and one hosting k, both configured (no simd):
    what each additional hosted agent costs."""
    ep = f"tcp/127.0.0.1:{port}"
    sc = scenarios.load("ring")
    msgs = timeline(sc, k + 1)
    with Supervisor(log_dir / "memory") as kids, zenoh.open(make_config(connect=[ep])) as s:
        fleet = Fleet(kids, s, ep, timeout=60)
        try:
            fleet.router()
            one, many = fleet.start_agents([[0], list(range(1, k + 1))])
            fleet.wait_agents(range(k + 1))
            client = FleetClient(s)
            fleet.confirm(lambda: client.publish(msgs), {m.version for m in msgs},
                          range(k + 1))
            time.sleep(1.0)
            r1, rk = _rss_mb(kids.procs[one].pid), _rss_mb(kids.procs[many].pid)
        finally:
            fleet.stop()
    return {"one_mb": r1, "k": k, "k_mb": rk, "per_agent_mb": (rk - r1) / (k - 1)}


# -- recorder and dashboard (synthetic load, PTY) ------------------------------------------
def load_main(endpoint: str, rate: float, seconds: float, n_keys: int) -> int:
    """Publish synthetic agent states on n_keys keys at ``rate`` msg/s (BLOCK, as agents do);
    print how many were sent and the rate achieved."""
    from fleetform.bus.messages import encode
    with zenoh.open(make_config(connect=[endpoint])) as s:
        pubs = [s.declare_publisher(f"fleet/{i}/state", express=True,
                                    congestion_control=zenoh.CongestionControl.BLOCK)
                for i in range(n_keys)]
        deadline = time.monotonic() + 20
        while not all(p.matching_status.matching for p in pubs) and time.monotonic() < deadline:
            time.sleep(0.05)  # the recorder's interest has arrived
        seq = [0] * n_keys
        sent = 0
        t0 = time.monotonic()
        per_ms = rate / 1000.0
        while (now := time.monotonic()) - t0 < seconds:
            owed = per_ms * (now - t0) * 1000.0 - sent
            for _ in range(int(owed)):
                i = sent % n_keys
                seq[i] += 1
                st = State(seq=seq[i], t=sent / 1000, stamp=time.time_ns(), id=i, tick=seq[i],
                           pos=(1.0, 2.0, 1.0), vel=(0.1, 0.0, 0.0), acc=(0.0, 0.0, 0.0),
                           att=(0.01, 0.02, 0.0), topology_version=1, formation_version=2)
                pubs[i].put(encode(st))
                sent += 1
            time.sleep(0.0005)
        elapsed = time.monotonic() - t0
    print(f"{sent} {sent / elapsed:.1f}", flush=True)
    return 0


def plain_writer_rate(n: int = 100_000) -> float:
    """Messages/s of the bare mcap writer on the same payloads (in memory, zstd chunks
    as the recorder writes them)."""
    import io

    from fleetform.bus.messages import encode
    from fleetform.tools.mcapio import mcap_writer
    payload = encode(State(seq=1, t=0.0, stamp=time.time_ns(), id=1, tick=1, pos=(1.0, 2.0, 1.0),
                           vel=(0.1, 0.0, 0.0), acc=(0.0, 0.0, 0.0), att=(0.01, 0.02, 0.0),
                           topology_version=1, formation_version=2))
    w = mcap_writer(io.BytesIO())
    w.start()
    sid = w.register_schema("s", "jsonschema", b"{}")
    chans = [w.register_channel(f"fleet/{i}/state", "json", sid) for i in range(50)]
    t0 = time.perf_counter()
    for k in range(n):
        w.add_message(chans[k % 50], time.time_ns(), payload, time.time_ns(), k)
    w.finish()
    return n / (time.perf_counter() - t0)


def recorder_trial(port: int, rate: float, seconds: float, n_keys: int, log_dir: Path,
                   out: Path) -> dict:
    """Record a synthetic load; did every published message arrive, at the asked rate?"""
    ep = f"tcp/127.0.0.1:{port}"
    with Supervisor(log_dir / "recorder") as kids, zenoh.open(make_config(connect=[ep])) as s:
        fleet = Fleet(kids, s, ep, timeout=60)
        try:
            fleet.router()
            fleet.recorder(str(out))
            gen = subprocess.run(module_argv("tools.bench", "load", ep, str(rate), str(seconds),
                                             str(n_keys)),
                                 capture_output=True, text=True, timeout=seconds + 60,
                                 start_new_session=True)
            sent, achieved = gen.stdout.split()
        finally:
            fleet.stop()
    got: dict[str, list[int]] = {}
    for r in records(out):
        if r.topic.endswith("/state"):
            got.setdefault(r.topic, []).append(r.sequence)
    recorded = sum(len(v) for v in got.values())
    contiguous = all(v == list(range(1, len(v) + 1)) for v in got.values())
    out.unlink(missing_ok=True)
    return {"rate": rate, "sent": int(sent), "achieved": float(achieved),
            "recorded": recorded, "lossless": recorded == int(sent) and contiguous}


def recorder_figures(port: int, seconds: float, log_dir: Path) -> dict:
    """Step the offered load up until a message is lost or the load cannot be offered."""
    trials = []
    best = 0.0
    load_bound = False
    for rate in (10_000, 20_000, 40_000, 60_000, 80_000):
        tr = recorder_trial(port, rate, seconds, 50, log_dir, log_dir / "load.mcap")
        port += 1
        trials.append(tr)
        if not tr["lossless"]:
            break
        best = max(best, tr["achieved"])
        if tr["achieved"] < 0.95 * rate:
            # BLOCK publishers slow down instead of losing: either the recorder pushed back
            # or one Python load process cannot offer more on this machine
            load_bound = True
            break
    return {"best": best, "trials": trials, "plain": plain_writer_rate(),
            "load_bound": load_bound}


def dash_cpu(port: int, seconds: float, log_dir: Path,
             variants: dict[str, list[str]], n: int = 10) -> dict[str, float]:
    """Percent of one core used by ``fleet dash`` (in a 150x45 pseudo-terminal) watching a
    realtime fleet of ``n`` agents, once per variant (extra dash arguments) on that fleet."""
    import fcntl
    import pty
    import struct
    import termios
    ep = f"tcp/127.0.0.1:{port}"
    out: dict[str, float] = {}

    def during(session: zenoh.Session, kids: Supervisor) -> None:
        env = {k: v for k, v in os.environ.items() if k != "CI"}
        env["TERM"] = "xterm-256color"
        for name, extra in variants.items():
            master, slave = pty.openpty()
            fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 45, 150, 0, 0))
            drain = threading.Event()

            def reader(fd: int = master, done: threading.Event = drain) -> None:
                # keep the terminal's buffer empty, as a real terminal would
                while not done.is_set():
                    try:
                        os.read(fd, 65536)
                    except OSError:
                        return
            dash = kids.start("dash-" + name, module_argv("tools.cli", "dash", "-e", ep, *extra),
                              stdin=slave, stdout=slave, stderr=slave, env=env)
            threading.Thread(target=reader, daemon=True).start()
            try:
                time.sleep(3.0)  # startup (imports, first fetch) is not the steady cost
                c0, w0 = _cpu_s(dash.pid), time.monotonic()
                time.sleep(seconds)
                c1, w1 = _cpu_s(dash.pid), time.monotonic()
                out[name] = 100.0 * (c1 - c0) / (w1 - w0)
            finally:
                os.killpg(dash.pid, signal.SIGTERM)
                dash.wait(10)
                drain.set()
                os.close(slave)
                os.close(master)
    fly(port, n, "ring", "realtime", (seconds + 4.0) * len(variants) + 8.0,
        log_dir / f"dash{n}", during=during)
    return out


def foxglove_cpu(port: int, seconds: float, log_dir: Path, n: int = 10) -> dict[str, float]:
    """Percent of one core used by ``fleet foxglove`` with a realtime fleet of ``n`` agents:
    idle (no client), and with one client watching the scene, the metrics and one agent's
    100 Hz states (a minimal Foxglove protocol client in this process)."""
    try:
        from websockets.sync.client import connect
    except ImportError:  # the client is a test dependency
        return {"skipped": "needs websockets: pip install 'fleetform[test]'"}
    ep = f"tcp/127.0.0.1:{port}"
    ws_port = port + 1000
    out: dict[str, float] = {}

    def during(session: zenoh.Session, kids: Supervisor) -> None:
        fox = kids.start("foxglove", module_argv("tools.cli", "foxglove", "--port",
                                                  str(ws_port), "-e", ep))
        time.sleep(4.0)  # startup and the agents' channels advertised
        c0, w0 = _cpu_s(fox.pid), time.monotonic()
        time.sleep(seconds)
        out["idle"] = 100.0 * (_cpu_s(fox.pid) - c0) / (time.monotonic() - w0)
        with connect(f"ws://127.0.0.1:{ws_port}", subprotocols=["foxglove.sdk.v1"],
                     max_size=None) as ws:
            channels: dict[str, int] = {}
            end = time.monotonic() + 3.0
            while time.monotonic() < end:
                try:
                    frame = ws.recv(timeout=0.2)
                except TimeoutError:
                    continue
                if isinstance(frame, str) and json.loads(frame).get("op") == "advertise":
                    channels.update({c["topic"]: c["id"] for c in json.loads(frame)["channels"]})
            want = [keys.FOXGLOVE_SCENE, keys.FOXGLOVE_METRICS, "fleet/0/state"]
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": k + 1, "channelId": channels[t]} for k, t in enumerate(want)
                if t in channels]}))
            got = 0
            c0, w0 = _cpu_s(fox.pid), time.monotonic()
            while time.monotonic() - w0 < seconds:
                try:
                    got += isinstance(ws.recv(timeout=0.2), bytes)
                except TimeoutError:
                    pass
            out["watched"] = 100.0 * (_cpu_s(fox.pid) - c0) / (time.monotonic() - w0)
            out["messages_per_s"] = got / (time.monotonic() - w0)
        kids.stop(["foxglove"])
    fly(port, n, "ring", "realtime", seconds * 2 + 15.0, log_dir / f"foxglove{n}",
        during=during)
    return out


# -- the run -------------------------------------------------------------------------------
def speed_probe_s(n: int = 5_000_000) -> float:
    """Seconds of a fixed pure-Python loop (the best of three): how fast this machine runs
    Python right now. A shared virtual machine's speed drifts by half from hour to hour,
    more than any change measured here; the probe says which runs are comparable."""
    best = float("inf")
    for _ in range(3):
        t0, x = time.perf_counter(), 0
        for i in range(n):
            x += i
        best = min(best, time.perf_counter() - t0)
    return best


def wakeup_probe_us(rounds: int = 400, gap_s: float = 0.002) -> float:
    """Median round trip, in microseconds, of one byte between this process and a child over
    two pipes, ``gap_s`` apart (both sides asleep in between, as a fleet's processes are
    between ticks). The speed probe does not see what a busy host costs in waking a
    virtual CPU, and most fleet figures are wake-ups: this one does."""
    to_child, from_parent = os.pipe()
    to_parent, from_child = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: echo every byte until told to stop (no Python beyond this)
        try:
            while os.read(to_child, 1) == b"p":
                os.write(from_child, b"p")
        finally:
            os._exit(0)
    rtts = []
    try:
        for _ in range(rounds):
            time.sleep(gap_s)
            t0 = time.perf_counter_ns()
            os.write(from_parent, b"p")
            os.read(to_parent, 1)
            rtts.append(time.perf_counter_ns() - t0)
    finally:
        os.write(from_parent, b"q")
        os.waitpid(pid, 0)
        for fd in (to_child, from_parent, to_parent, from_child):
            os.close(fd)
    return float(np.median(rtts)) / 1e3


def _machine() -> str:
    cpu = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return (f"{os.cpu_count()} cores ({cpu}), Python {platform.python_version()}, "
            f"eclipse-zenoh {version('eclipse-zenoh')}, numpy {np.__version__}; the fleet's "
            f"Zenoh runtimes ZENOH_RUNTIME={os.environ.get('ZENOH_RUNTIME', '(unset)')!r}")


def run_bench(args: argparse.Namespace) -> int:
    console = Console()
    out_md = Path(args.output).resolve()
    out_json = out_md.with_suffix(".json")
    log_dir = out_md.parent / ".bench-logs"
    quick = args.quick
    rt_s = 8.0 if quick else 20.0
    port = args.port_base
    res: dict = json.loads(out_json.read_text()) if args.only and out_json.exists() else {}
    parts = args.only or PARTS
    jobs = []
    if "step" in parts:
        jobs.append(("control step", lambda: res.__setitem__("step", control_step_us())))
    if "latency" in parts:
        # the target's ratio moves by a third from one flight to the next here (the VM's
        # speed drifts within minutes): three flights, the one of median ratio reported
        jobs.append(("realtime N=3, one process per agent, with a zenoh echo", lambda:
                     res.__setitem__("latency", median_run(
                         1 if quick else 3, lambda: realtime_latency(port + 1, rt_s, log_dir),
                         key="echo_ratio"))))
    if "realtime" in parts:
        for k, n in enumerate((10, 30, 100)):
            # N = 100 bears the targets: three runs, the one of median reaction reported
            runs = 3 if n == 100 and not quick else 1
            jobs.append((f"realtime N={n}, recorder on", lambda n=n, k=k, r=runs: res.setdefault(
                "realtime", {}).__setitem__(str(n), median_run(
                    r, lambda: realtime_scale(port + 10 + k, n, rt_s, log_dir),
                    key="latency_p50_ms"))))
    if "lockstep" in parts:
        # N = 3 and 10 (and the floors) take seconds each: three runs, the median reported
        repeat = 1 if quick else 3
        for k, (n, sim_s, runs) in enumerate(((3, 45.0, repeat), (10, 30.0, repeat),
                                              (100, 5.0 if quick else 10.0, 1))):
            jobs.append((f"lockstep N={n}, recorder on", lambda n=n, k=k, s=sim_s, r=runs:
                         res.setdefault("lockstep", {}).__setitem__(str(n), median_run(
                             r, lambda: lockstep_scale(port + 20 + k, n, s, log_dir)))))
        # the CPU fleet up gives simd and a one-host fleet (None on a one-CPU machine)
        fleet_cpu = placement([[0, 1]], os.sched_getaffinity(0)).simd
        for k, n in enumerate((3, 10)):
            jobs.append((f"bare zenoh lockstep floor N={n}", lambda n=n, k=k: res.setdefault(
                "floor", {}).__setitem__(str(n), median_run(repeat, lambda: {"rtf": floor_rtf(
                    port + 30 + k, n, 1500 if quick else 3000, log_dir)})["rtf"])))
            jobs.append((f"bare zenoh lockstep floor N={n}, on the fleet's Zenoh runtimes",
                         lambda n=n, k=k: res.setdefault("floor_fleet_rt", {}).__setitem__(
                             str(n), median_run(repeat, lambda: {"rtf": floor_rtf(
                                 port + 34 + k, n, 1500 if quick else 3000, log_dir,
                                 zenoh_defaults=False)})["rtf"])))
            if fleet_cpu:
                jobs.append((f"bare zenoh lockstep floor N={n}, on one CPU",
                             lambda n=n, k=k: res.setdefault("floor_placed", {}).__setitem__(
                                 str(n), median_run(repeat, lambda: {"rtf": floor_rtf(
                                     port + 32 + k, n, 1500 if quick else 3000, log_dir,
                                     cpu=min(fleet_cpu))})["rtf"])))
    if "memory" in parts:
        jobs.append(("memory per hosted agent", lambda: res.__setitem__(
            "memory", memory_per_hosted_agent(port + 40, log_dir))))
    if "secure" in parts:
        jobs.append(("the paper, plain and secured", lambda: res.__setitem__(
            "secure", security_cost(port + 60, rt_s, log_dir, 1 if quick else 3))))
    if "recorder" in parts:
        jobs.append(("recorder under synthetic load", lambda: res.__setitem__(
            "rec", recorder_figures(port + 50, 5.0 if quick else 10.0, log_dir))))
    if "dash" in parts:
        jobs.append(("dashboard CPU, 10 agents", lambda: res.__setitem__("dash", dash_cpu(
            port + 70, 5.0 if quick else 10.0, log_dir,
            {"views": ["--refresh", "10"], "full": ["--refresh", "10", "--full-states"],
             "1fps": ["--refresh", "1"]}))))
        jobs.append(("dashboard CPU, 100 agents", lambda: res.__setitem__("dash100", dash_cpu(
            port + 75, 5.0 if quick else 10.0, log_dir, {"views": ["--refresh", "10"]},
            n=100))))
    if "foxglove" in parts:
        jobs.append(("fleet foxglove CPU, 10 agents", lambda: res.__setitem__(
            "foxglove", foxglove_cpu(port + 80, 5.0 if quick else 10.0, log_dir))))
        jobs.append(("fleet foxglove CPU, 100 agents", lambda: res.__setitem__(
            "foxglove100", foxglove_cpu(port + 85, 5.0 if quick else 10.0, log_dir, n=100))))
    probe, wake = [speed_probe_s()], [wakeup_probe_us()]
    with Progress(console=console, transient=True) as prog:
        task = prog.add_task("benchmarks", total=len(jobs))
        for what, job in jobs:
            prog.update(task, description=what)
            job()
            prog.advance(task)
            out_json.write_text(json.dumps(res, indent=1))
    probe.append(speed_probe_s())
    wake.append(wakeup_probe_us())
    today = time.strftime("%Y-%m-%d")
    if args.only:
        # the figures kept from the earlier run keep that run's date and probe; each part
        # measured again says its own (several --only runs each leave theirs)
        res.pop("probe_only", None)  # the one slot of before: replaced by per-part entries
        for part in parts:
            res.setdefault("remeasured", {})[part] = {"date": today, "probe": probe,
                                                      "wake_probe": wake}
    else:
        res["probe"], res["wake_probe"], res["date"] = probe, wake, today
        res.pop("remeasured", None)
    res["machine"] = _machine()
    out_json.write_text(json.dumps(res, indent=1))
    figure = out_md.parent / "docs" / "scale.png"
    if "realtime" in res and "lockstep" in res:
        plot_scale(res, figure)
    text = render(res, rt_s)
    out_md.write_text(text)
    console.print(text)
    console.print(f"written to {out_md} (figures in {out_json})")
    return 0


def plot_scale(res: dict, path: Path) -> None:
    """Real-time factor and misses against N (BENCHMARKS.md's figure)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path.parent.mkdir(parents=True, exist_ok=True)
    fig, (ax_rt, ax_ls) = plt.subplots(1, 2, figsize=(11, 4))
    rt = sorted((int(n), r) for n, r in res["realtime"].items())
    ns = [n for n, _ in rt]
    ax_rt.plot(ns, [r["late_pct"] for _, r in rt], "o-", label="state intervals > 15 ms (%)")
    ax_rt.plot(ns, [r["latency_p99_ms"] for _, r in rt], "s--", label="sensor-to-command p99 (ms)")
    ax_rt.plot(ns, [r["latency_p50_ms"] for _, r in rt], "^--", label="sensor-to-command p50 (ms)")
    ax_rt.axhline(1.0, color="grey", lw=0.6, ls=":")
    ax_rt.set(xscale="log", xlabel="agents N", title="realtime, 100 Hz, recorder on")
    ax_rt.legend(fontsize=8)
    ls = sorted((int(n), r) for n, r in res["lockstep"].items())
    ax_ls.plot([n for n, _ in ls], [r["rtf"] for _, r in ls], "o-", label="fleetform lockstep")
    fl = sorted((int(n), v) for n, v in res.get("floor", {}).items())
    if fl:
        ax_ls.plot([n for n, _ in fl], [v for _, v in fl], "x--",
                   label="bare zenoh lockstep, one process per agent")
    ax_ls.axhline(1.0, color="grey", lw=0.6, ls=":")
    ax_ls.set(xscale="log", yscale="log", xlabel="agents N", ylabel="x real time",
              title="lockstep speed, recorder on")
    ax_ls.legend(fontsize=8)
    for ax in (ax_rt, ax_ls):
        ax.grid(True, which="both", lw=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _probe_text(res: dict) -> str:
    """The full run's probe, and each part measured again since (``--only``) with its own
    date and probe, so every figure can be read against the speed it was measured at."""
    def probes(m: dict) -> str:
        text = f"{m['probe'][0]:.2f} s / {m['probe'][1]:.2f} s"
        if m.get("wake_probe"):
            text += f", wake-up {m['wake_probe'][0]:.0f} / {m['wake_probe'][1]:.0f} us"
        else:
            text += ", no wake-up probe"
        return text

    text = probes(res) if res.get("probe") else "(not measured)"
    if "probe_only" in res:  # written by an older fleet bench: one slot for every --only
        text += f" (the parts re-measured with --only: {res['probe_only'][0]:.2f} s / " \
                f"{res['probe_only'][1]:.2f} s)"
    again = res.get("remeasured", {})
    if again:
        text += "; measured again since, with `--only`: " + ", ".join(
            f"{part} on {m['date']} ({probes(m)})" for part, m in sorted(again.items()))
    return text


def _mark(ok: bool) -> str:
    return "met" if ok else "**not met**"


def _runs(values: list[float] | None, unit: str = "x", digits: int = 1,
          what: str = "", head: str = "median of {n}") -> str:
    """`` (median of 3: 15.2-18.0x)`` for a figure measured several times (``head``: how
    the runs are named, e.g. ``{n} pairs`` where the figure shown is not their median)."""
    if not values or len(values) < 2:
        return ""
    return (f" ({head.format(n=len(values))}{' runs, ' + what.strip() if what else ''}: "
            f"{min(values):.{digits}f}-{max(values):.{digits}f}{unit})")


def render(res: dict, rt_s: float) -> str:
    rows: list[tuple[str, str, str, str]] = []
    if "step" in res:
        s50, s99 = res["step"]
        rows.append(("control step of one agent (AgentCore.step), p50 / p99",
                     f"{s50:.1f} / {s99:.1f} us", "<= 100 us", _mark(s50 <= 100)))
    if "latency" in res:
        lt = res["latency"]
        ratio = lt["latency_p50_ms"] / lt["echo_p50_ms"]
        rows += [
            ("realtime N=3, one process per agent: sensor-to-command p50 / p99",
             f"{lt['latency_p50_ms']:.3f} / {lt['latency_p99_ms']:.3f} ms", "", ""),
            ("plain zenoh echo round trip (Zenoh's default runtimes), same run, 100 Hz, "
             "p50 / p99", f"{lt['echo_p50_ms']:.3f} / {lt['echo_p99_ms']:.3f} ms", "", ""),
            ("latency / echo at p50",
             f"{ratio:.2f}{_runs(lt.get('echo_ratio_runs'), unit='', digits=2)}", "<= 1.5",
             _mark(ratio <= 1.5)),
            # runs from before the paired rounds had only the whole-flight ratio
            *([(f"the same in {len(lt['paired'])} paired rounds (the fleet alone "
                f"{PAIRED_FLEET_S:.0f} s, then the echo {PAIRED_ECHO_S:.0f} s): median "
                "(lowest-highest)", "{:.2f} ({:.2f}-{:.2f})".format(
                    *paired_ratio(lt["paired"])), "", "")] if lt.get("paired") else []),
            # runs from before the fleet set Zenoh's runtimes had only the plain echo
            *([("the same echo on the fleet's Zenoh runtimes, same run, p50 / p99; "
                "latency / it",
                f"{lt['echo_fleet_p50_ms']:.3f} / {lt['echo_fleet_p99_ms']:.3f} ms; "
                f"{lt['latency_p50_ms'] / lt['echo_fleet_p50_ms']:.2f}", "", "")]
              if "echo_fleet_p50_ms" in lt else []),
            *([("CPU of one wake-up: a thread blocked in a zenoh receive, fed at 100 Hz",
                f"{lt['wakeup_cpu_us']:.0f} us per sample", "", "")]
              if "wakeup_cpu_us" in lt else []),
            ("resident memory per agent process (N=3, one each)",
             f"{max(lt['rss_mb']):.1f} MB", "<= 40 MB", _mark(max(lt["rss_mb"]) <= 40)),
        ]
    for n, r in sorted(res.get("realtime", {}).items(), key=lambda kv: int(kv[0])):
        target = int(n) == 100
        rows += [
            (f"realtime N={n} ({r['processes']} processes): state intervals > 15 ms",
             f"{r['late_pct']:.2f} %", "<= 1 %" if target else "",
             _mark(r["late_pct"] <= 1.0) if target else ""),
            (f"realtime N={n}: sensor-to-command p50 / p99",
             f"{r['latency_p50_ms']:.2f} / {r['latency_p99_ms']:.2f} ms"
             f"{_runs(r.get('latency_p50_ms_runs'), ' ms', 2, 'p50 ')}",
             "<= 2 / <= 10 ms" if target else "",
             _mark(r["latency_p50_ms"] <= 2 and r["latency_p99_ms"] <= 10) if target else ""),
            (f"realtime N={n}: CPU / memory per agent",
             f"{r['cpu_per_agent_pct']:.2f} % of a core / {r['rss_per_agent_mb']:.1f} MB",
             "", ""),
            (f"realtime N={n}: recording lossless on every key",
             "yes" if r["lossless"] else "no", "yes", _mark(r["lossless"])),
        ]
        if r.get("recorder_behind_s") is not None:
            rows.append((f"realtime N={n}: the recorder at most behind the fleet",
                         f"{r['recorder_behind_s']:.1f} s", "", ""))
    floor = res.get("floor", {})
    for n, r in sorted(res.get("lockstep", {}).items(), key=lambda kv: int(kv[0])):
        want = {"3": 20.0, "10": 8.0, "100": 1.0}.get(n)
        rows.append((f"lockstep N={n} ({'paper' if n == '3' else 'ring'}, {r['processes']} "
                     "process" + ("es" if r["processes"] > 1 else "") + ", recorder on)",
                     # two decimals near 1x: "1.0x ... not met" said nothing
                     f"{r['rtf']:.{2 if r['rtf'] < 10 else 1}f}x real time"
                     f"{_runs(r.get('rtf_runs'))}",
                     f">= {want:g}x" if want else "",
                     _mark(r["rtf"] >= want) if want else ""))
        if n in floor:
            ratio = r["rtf"] / floor[n]
            rows.append((f"bare zenoh lockstep floor N={n}, same run, placed by the OS; "
                         "fleetform / floor",
                         f"{floor[n]:.1f}x; {ratio:.2f}", ">= 0.75" if n == "3" else "",
                         _mark(ratio >= 0.75) if n == "3" else ""))
        placed = res.get("floor_placed", {})
        if n in placed:
            ratio = r["rtf"] / placed[n]
            rows.append((f"the same floor N={n} with all its processes on one CPU (as fleet up "
                         "places a small fleet); fleetform / it", f"{placed[n]:.1f}x; "
                         f"{ratio:.2f}", "", ""))
        tuned = res.get("floor_fleet_rt", {})
        if n in tuned:
            rows.append((f"the same floor N={n} on the fleet's Zenoh runtimes, placed by the "
                         "OS; fleetform / it", f"{tuned[n]:.1f}x; {r['rtf'] / tuned[n]:.2f}",
                         "", ""))
    if "memory" in res:
        m = res["memory"]
        rows.append((f"memory per additional hosted agent (agentd of 1 vs of {m['k']})",
                     f"{m['per_agent_mb']:.2f} MB ({m['one_mb']:.1f} -> {m['k_mb']:.1f} MB)",
                     "<= 5 MB", _mark(m["per_agent_mb"] <= 5)))
    if "secure" in res:
        pl, se = res["secure"]["plain"], res["secure"]["secure"]
        slow = pl["lockstep_rtf"] / se["lockstep_rtf"]
        lat = se["latency_p50_ms"] / pl["latency_p50_ms"]
        # the pair is the one of median realtime ratio; its lockstep ratio need not be the
        # median of theirs, so that row shows only their range (runs from before the pairs
        # were repeated had one of each)
        ls_range = _runs(res["secure"].get("ls_ratio_runs"), unit="", digits=2,
                         head="{n} pairs")
        rows += [
            ("security profile: lockstep N=3 plain / secured (no recorder)",
             f"{pl['lockstep_rtf']:.1f}x / {se['lockstep_rtf']:.1f}x real time: {slow:.2f} "
             f"slower{ls_range}", "<= 1.3", _mark(slow <= 1.3)),
            ("security profile: realtime N=3 sensor-to-command p50, plain / secured",
             f"{pl['latency_p50_ms']:.3f} / {se['latency_p50_ms']:.3f} ms: {lat:.2f}"
             f"{_runs(res['secure'].get('rt_ratio_runs'), unit='', digits=2)}", "<= 1.3",
             _mark(lat <= 1.3)),
        ]
    if "dash" in res:
        d = res["dash"]
        rows += [("fleet dash CPU, 10 agents, 10 refreshes/s", f"{d['views']:.1f} % of a core",
                  "<= 10 %", _mark(d["views"] <= 10)),
                 ("fleet dash CPU, same, at 1 refresh/s (receiving, not drawing)",
                  f"{d['1fps']:.1f} % of a core", "", ""),
                 ("fleet dash CPU, 10 refreshes/s, --full-states",
                  f"{d['full']:.1f} % of a core", "", "")]
    if "dash100" in res:
        rows.append(("fleet dash CPU, 100 agents (realtime ring), 10 refreshes/s",
                     f"{res['dash100']['views']:.1f} % of a core", "", ""))
    if "foxglove" in res and "skipped" in res["foxglove"]:
        rows += [("fleet foxglove CPU", res["foxglove"]["skipped"], "<= 10 %", "")]
    elif "foxglove" in res:
        fx = res["foxglove"]
        rows += [("fleet foxglove CPU, 10 agents, one client (scene, metrics, one state stream)",
                  f"{fx['watched']:.1f} % of a core ({fx['messages_per_s']:.0f} msg/s to it)",
                  "<= 10 %", _mark(fx["watched"] <= 10)),
                 ("fleet foxglove CPU, same fleet, no client", f"{fx['idle']:.1f} % of a core",
                  "", "")]
    if "foxglove100" in res and "skipped" not in res["foxglove100"]:
        fx = res["foxglove100"]
        rows += [("fleet foxglove CPU, 100 agents (realtime ring), the same client",
                  f"{fx['watched']:.1f} % of a core ({fx['messages_per_s']:.0f} msg/s to it)",
                  "", ""),
                 ("fleet foxglove CPU, 100 agents, no client", f"{fx['idle']:.1f} % of a core",
                  "", "")]
    if "rec" in res:
        rec = res["rec"]
        rows += [
            ("recorder: highest sustained rate with zero loss (50 keys)",
             f"{rec['best']:,.0f} msg/s" + (" (limit of the offered load)" if rec["load_bound"]
                                            else ""), "", ""),
            ("plain mcap writer, same payloads, in-process", f"{rec['plain']:,.0f} msg/s", "",
             ""),
            ("recorder / plain writer", f"{rec['best'] / rec['plain']:.2f}", "", ""),
        ]
    out = ["# Benchmarks", "",
           f"Measured by `fleet bench` on {res.get('date', '?')}: {res.get('machine', '?')}.",
           f"Realtime runs {rt_s:.0f} sim s at 100 Hz. Re-run `fleet bench` after changing "
           "anything on the hot path; run it alone (two fleets on two cores measure each "
           "other). Every figure is what this machine measured in that run; they vary by "
           "10-20 % from run to run, and with the machine's speed: the speed probe (a fixed "
           "5 M-step pure-Python loop, best of three) and the wake-up probe (the median "
           "round trip of a byte between two processes over pipes, 2 ms apart: what a "
           "fleet's hand-offs cost right now, which the speed probe does not see), each "
           "timed at the start and at the end of the run, read "
           f"{_probe_text(res)}.",
           "",
           "| figure | measured | target | |", "|---|---|---|---|"]
    out += [f"| {a} | {b} | {c} | {d} |" for a, b, c, d in rows]
    out += ["", "![real-time factor and misses against N](docs/scale.png)", "",
            "How each is measured:", "",
            "- control step: `AgentCore.step` timed in-process over the paper scenario.",
            "- realtime N=3: simd stamps each sensor as it publishes it and measures when the "
            "command answering it arrives, over the whole run; the echoes run during the "
            "same flight, one after the other, a process pinging another over the same "
            "router at 100 Hz with a 280-byte payload: first both on Zenoh's default "
            "runtime settings (the target's reference: a plain Zenoh program), then both "
            "on the fleet's (which wake fewer of Zenoh's threads per message: "
            "docs/architecture.md, 'Threads'). The paired rounds follow in the same flight: "
            "the fleet alone (the p50 of simd's last 1000 commands, from its status), then "
            "the plain echo; each round's ratio is of two figures taken seconds apart, where "
            "the whole-flight ratio sets a flight of a minute against two echo windows "
            "within it (and the fleet's figure includes the time the echoes ran beside it). "
            "The target is marked on the whole-flight ratio. The flight is flown three "
            "times in a row and the one of median ratio reported (the three ratios in "
            "brackets): this VM's speed drifts within minutes, and one flight's ratio moved "
            "by a third from one to the next (0.96-1.79 in six flights, December 2026). "
            "The wake-up row: a thread of a "
            "bare session blocked in a zenoh FIFO receive, fed one empty session-local sample "
            "every 10 ms by another thread; its CPU time (thread_time) per sample.",
            "- realtime N=10/30/100: the ring scenario flown by agentd processes as `fleet up` "
            "hosts them, recorder on; state intervals are the differences between each "
            "agent's consecutive state stamps (its own wall clock when it stepped), read "
            "back from the recording; latency is simd's; CPU is the agentd processes' "
            "utime + stime over the flight divided by N, memory their RSS divided by N; "
            "lossless: every agent's states and every sensor and command key contiguous by "
            "seq in the recording; the recorder's lag is the most it fell behind the fleet "
            "(its last line: each message's delay above the least on its key), and past "
            "about 5 s at N = 100 its buffer is full and the fleet's ticks wait for it "
            "(docs/architecture.md, 'Recording'). N = 100 is flown three times in a row "
            "and the run of median reaction p50 reported (the range of the three p50 in "
            "brackets; lossless in all three): a 20 s realtime run's p50 moves by 10-20 % "
            "from one run to the next here.",
            "- lockstep: sim seconds per wall second over simd's whole run, recorder on; the "
            "floor is a bare zenoh-python lockstep of the same shape run in the same bench "
            "(one sim process and N agent processes; each tick one 300-byte sensor per agent, "
            "each agent answers in its callback with a command and a state and drains its "
            "two ring neighbours' states; no control law, no physics), once placed by the OS "
            "as the shared script runs it, once with all its processes on one CPU, both on "
            "Zenoh's default runtimes as the script runs, and once placed by the OS on the "
            "fleet's runtimes. N = 3 and "
            "10 and the floors are each run three times in a row and the median reported "
            "(the fleet's range in brackets): one run lasts a few wall seconds and moves by "
            "10-20 % from run to run here.",
            "- placement: every fleet runs as `fleet up` places it: agents in one agentd "
            "(N = 3, 10 here) with simd on the first CPU, router, recorder and viewers on "
            "the others; several hosts (N = 30, 100) one per CPU; one process per agent "
            "(the latency row) with simd on the first CPU and the agents round robin from "
            "the next (docs/architecture.md, 'Placement').",
            "- memory per hosted agent: RSS of an agentd hosting 50 agents minus one hosting "
            "1, over 49, both configured and idle.",
            "- security profile: the paper (N = 3, one agentd, no recorder) in lockstep and "
            "in real time, plain and then with `fleet secure init`'s profile (TLS, access "
            "control, signed configuration), each pair flown three times and the pair of "
            "median realtime ratio reported (every pair's ratios in brackets).",
            "- dashboard: CPU time of `fleet dash` in a 150x45 pseudo-terminal watching a "
            "realtime ring of 10 agents (and of 100: the fleet's own processes then share "
            "the two cores with it).",
            "- foxglove: CPU time of `fleet foxglove` beside a realtime ring of 10 (and of "
            "100) agents, with no client, then with one client subscribed to the 3D scene, "
            "the fleet metrics and agent 0's states.",
            "- recorder: a load process publishes synthetic states on 50 keys at a set rate "
            "(BLOCK, as agents do); a rate counts as sustained when the load achieved it "
            "(>= 95 %) and the recording holds every message with contiguous seq.", ""]
    return "\n".join(out)


def main() -> int:
    if len(sys.argv) == 3 and sys.argv[1] == "echo":
        return echo_main(sys.argv[2])
    if len(sys.argv) == 4 and sys.argv[1] == "echo-ping":
        return echo_ping_main(sys.argv[2], float(sys.argv[3]))
    if len(sys.argv) == 6 and sys.argv[1] == "load":
        return load_main(sys.argv[2], float(sys.argv[3]), float(sys.argv[4]), int(sys.argv[5]))
    if len(sys.argv) == 7 and sys.argv[1] == "floor-sim":
        return floor_sim(*map(int, sys.argv[2:6]), sys.argv[6])
    if len(sys.argv) == 5 and sys.argv[1] == "floor-agent":
        return floor_agent(int(sys.argv[2]), int(sys.argv[3]), sys.argv[4])
    print("usage: python -m fleetform.tools.bench echo|echo-ping|load|floor-sim|floor-agent ... "
          "(use 'fleet bench' to benchmark)")
    return 2


if __name__ == "__main__":
    raise SystemExit(main())

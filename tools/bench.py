"""``fleet bench``: measure the figures of BENCHMARKS.md on this machine and write them.

Measured, never assumed: the control step of one agent in-process; the sensor-to-command
latency of a realtime fleet at 100 Hz (measured by simd, where the sensor leaves and the
command arrives) beside a plain Zenoh echo round trip run at the same time in the same
topology; lockstep speed for N = 3 and N = 10; resident memory of each agent process.
Every process is started on its own loopback port and stopped by PID.
"""

from __future__ import annotations

import argparse
import os
import platform
import signal
import subprocess
import sys
import threading
import time
from importlib.metadata import version
from pathlib import Path

import numpy as np
import zenoh
from rich.console import Console
from rich.progress import Progress

from fleetform.agentd.core import AgentCore
from fleetform.bus.messages import DecodeError, SimStatus, decode
from fleetform.bus.session import make_config
from fleetform.scenarios import scenario as scenarios
from fleetform.scenarios.scenario import timeline
from fleetform.simd.physics import Physics, spawn_from
from fleetform.tools.client import FleetClient
from fleetform.tools.harness import Supervisor, module_argv, start_fleet

ECHO_PING, ECHO_PONG = "bench/echo/ping", "bench/echo/pong"


def control_step_us(ticks: int = 3000) -> tuple[float, float]:
    """p50, p99 of AgentCore.step over the paper scenario (3 agents), microseconds."""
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


def echo_main(endpoint: str) -> int:
    """The far end of the echo benchmark: republish every ping as a pong."""
    with zenoh.open(make_config(connect=[endpoint])) as s:
        pub = s.declare_publisher(ECHO_PONG, express=True,
                                  priority=zenoh.Priority.REAL_TIME)
        s.declare_subscriber(ECHO_PING, lambda smp: pub.put(smp.payload.to_bytes()))
        while True:
            time.sleep(1.0)


class StatusWatch:
    def __init__(self, session: zenoh.Session) -> None:
        self.last: SimStatus | None = None
        self.rtf_samples: list[tuple[float, float]] = []  # (wall, sim t)
        session.declare_subscriber("sim/status", self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        try:
            self.last = decode(sample.payload.to_bytes(), SimStatus)
        except DecodeError:
            return
        self.rtf_samples.append((time.monotonic(), self.last.t))


def _start_fleet(kids: Supervisor, ep: str, n: int, scenario: str, clock: str,
                 duration: float | None) -> None:
    extra = ["--duration", str(duration)] if duration else []
    start_fleet(kids, ep, n, simd_args=["--scenario", scenario, "--clock", clock, *extra])


def _publish_scenario(session: zenoh.Session, scenario: str, n: int) -> None:
    sc = scenarios.load(scenario)
    FleetClient(session).publish(timeline(sc, n))


def realtime_figures(port: int, seconds: float, log_dir: Path) -> dict:
    """Latency p50/p99 (simd's own measure) next to a concurrent echo round trip, and RSS."""
    ep = f"tcp/127.0.0.1:{port}"
    kids = Supervisor(log_dir)
    try:
        _start_fleet(kids, ep, 3, "paper", "realtime", None)
        kids.start("echo", module_argv("tools.bench") + ["echo", ep])
        with zenoh.open(make_config(connect=[ep])) as session:
            watch = StatusWatch(session)
            deadline = time.monotonic() + 30
            while (watch.last is None or len(watch.last.live_agents) < 3) \
                    and time.monotonic() < deadline:
                time.sleep(0.1)
            _publish_scenario(session, "paper", 3)
            # the echo: ping at 100 Hz, as the fleet's sensors go
            got = threading.Event()
            rtts: list[float] = []
            sent = [0]
            session.declare_subscriber(ECHO_PONG, lambda s: (
                rtts.append((time.perf_counter_ns() - sent[0]) / 1e3), got.set()))
            pub = session.declare_publisher(ECHO_PING, express=True,
                                            priority=zenoh.Priority.REAL_TIME)
            time.sleep(1.0)
            rtts.clear()
            payload = b"x" * 280  # about a sensor message
            end = time.monotonic() + seconds
            next_t = time.monotonic()
            while time.monotonic() < end:
                got.clear()
                sent[0] = time.perf_counter_ns()
                pub.put(payload)
                got.wait(0.05)
                next_t += 0.01
                time.sleep(max(next_t - time.monotonic(), 0))
            rss = [_rss_mb(kids.procs[f"agent{i}"].pid) for i in range(3)]
            st = watch.last
        echo50, echo99 = np.percentile(rtts, [50, 99]) / 1e3
        return {"latency_p50_ms": st.cmd_latency_p50_ms, "latency_p99_ms": st.cmd_latency_p99_ms,
                "echo_p50_ms": float(echo50), "echo_p99_ms": float(echo99),
                "echo_samples": len(rtts), "rss_mb": rss}
    finally:
        kids.stop()


def lockstep_speed(port: int, n: int, scenario: str, sim_seconds: float,
                   log_dir: Path) -> float:
    """Sim seconds per wall second of a lockstep fleet of n agents (simd's own count)."""
    ep = f"tcp/127.0.0.1:{port}"
    kids = Supervisor(log_dir)
    try:
        kids.start("router", module_argv("tools.cli") + ["router", "-l", ep])
        with zenoh.open(make_config(connect=[ep])) as session:
            watch = StatusWatch(session)
            for i in range(n):
                kids.start(f"agent{i}", module_argv("agentd.daemon") + ["--id", str(i), "-e", ep])
            time.sleep(1.0)
            _publish_scenario(session, scenario, n)
            time.sleep(0.5)
            kids.start("simd", module_argv("simd.daemon") + ["-n", str(n), "--scenario", scenario,
                                                    "--clock", "lockstep", "--duration",
                                                    str(sim_seconds), "-e", ep])
            if kids.procs["simd"].wait(600) != 0:
                raise RuntimeError(f"simd failed, see {log_dir}/simd.log")
            time.sleep(0.3)
            return watch.last.rtf if watch.last else float("nan")
    finally:
        kids.stop()


def load_main(endpoint: str, rate: float, seconds: float, n_keys: int) -> int:
    """Publish synthetic agent states on n_keys keys at ``rate`` msg/s (BLOCK, as agents do);
    print how many were sent and the rate achieved."""
    from fleetform.bus.messages import State, encode
    with zenoh.open(make_config(connect=[endpoint])) as s:
        pubs = [s.declare_publisher(f"fleet/{i}/state", express=True,
                                    congestion_control=zenoh.CongestionControl.BLOCK)
                for i in range(n_keys)]
        time.sleep(1.5)  # let the recorder's interest arrive
        seq = [0] * n_keys
        sent = 0
        t0 = time.monotonic()
        per_ms = rate / 1000.0
        owed = 0.0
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
        time.sleep(0.5)
    print(f"{sent} {sent / elapsed:.1f}", flush=True)
    return 0


def plain_writer_rate(n: int = 100_000) -> float:
    """Messages/s of the bare mcap writer on the same payloads (in memory, zstd)."""
    import io

    from mcap.writer import Writer

    from fleetform.bus.messages import State, encode
    payload = encode(State(seq=1, t=0.0, stamp=time.time_ns(), id=1, tick=1, pos=(1.0, 2.0, 1.0),
                           vel=(0.1, 0.0, 0.0), acc=(0.0, 0.0, 0.0), att=(0.01, 0.02, 0.0),
                           topology_version=1, formation_version=2))
    w = Writer(io.BytesIO())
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
    from fleetform.tools.mcapio import records
    ep = f"tcp/127.0.0.1:{port}"
    kids = Supervisor(log_dir)
    try:
        kids.start("router", module_argv("tools.cli") + ["router", "-l", ep])
        kids.module("recorder", "tools.cli", "record", "-o", str(out), "-q", "-e", ep)
        time.sleep(1.5)
        gen = subprocess.run(module_argv("tools.bench") + ["load", ep, str(rate), str(seconds),
                                                  str(n_keys)],
                             capture_output=True, text=True, timeout=seconds + 60,
                             start_new_session=True)
        sent, achieved = gen.stdout.split()
        time.sleep(1.0)
        kids.stop(["recorder"], timeout=60)
    finally:
        kids.stop()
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
    for rate in (5_000, 10_000, 15_000, 20_000, 30_000, 40_000, 60_000, 80_000):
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
             variants: dict[str, list[str]]) -> dict[str, float]:
    """Percent of one core used by ``fleet dash`` (in a 150x45 pseudo-terminal) watching a
    realtime fleet of 10 agents, once per variant (extra dash arguments) on the same fleet."""
    import fcntl
    import pty
    import struct
    import termios
    ep = f"tcp/127.0.0.1:{port}"
    kids = Supervisor(log_dir)
    out: dict[str, float] = {}
    try:
        _start_fleet(kids, ep, 10, "ring", "realtime", None)
        with zenoh.open(make_config(connect=[ep])) as session:
            time.sleep(3.0)
            _publish_scenario(session, "ring", 10)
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
            dash = subprocess.Popen(module_argv("tools.cli", "dash", "-e", ep, *extra),
                                    stdin=slave,
                                    stdout=slave, stderr=slave, env=env,
                                    start_new_session=True)
            kids.procs["dash-" + name] = dash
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
        return out
    finally:
        kids.stop()


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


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
            f"eclipse-zenoh {version('eclipse-zenoh')}, numpy {np.__version__}")


def add_parser(sub: argparse._SubParsersAction) -> None:
    b = sub.add_parser("bench", help="measure and write BENCHMARKS.md",
                       description="Benchmarks: control step time, sensor-to-command latency "
                                   "vs a zenoh echo, lockstep speed, memory per agent, recorder "
                                   "and dashboard cost. Run it alone: two fleets on two cores "
                                   "measure each other.")
    b.add_argument("-o", "--output", default="BENCHMARKS.md")
    b.add_argument("--quick", action="store_true", help="shorter runs")
    b.add_argument("--port-base", type=int, default=17800,
                   help="loopback ports used from here on (default 17800)")
    b.set_defaults(func=run_bench)


def run_bench(args: argparse.Namespace) -> int:
    console = Console()
    log_dir = Path(args.output).resolve().parent / ".bench-logs"
    sim_s = 10.0 if args.quick else 30.0
    rt_s = 8.0 if args.quick else 20.0
    port = args.port_base
    res: dict = {}
    with Progress(console=console, transient=True) as prog:
        task = prog.add_task("benchmarks", total=6)
        prog.update(task, description="control step")
        res["step"] = control_step_us()
        prog.advance(task)
        prog.update(task, description=f"realtime fleet, {rt_s:.0f} s")
        res["rt"] = realtime_figures(port, rt_s, log_dir)
        prog.advance(task)
        prog.update(task, description="lockstep N=3")
        res["ls3"] = lockstep_speed(port + 1, 3, "paper", sim_s, log_dir)
        prog.advance(task)
        prog.update(task, description="lockstep N=10")
        res["ls10"] = lockstep_speed(port + 2, 10, "ring", sim_s, log_dir)
        prog.advance(task)
        prog.update(task, description="recorder under synthetic load")
        res["rec"] = recorder_figures(port + 3, 5.0 if args.quick else 10.0, log_dir)
        prog.advance(task)
        prog.update(task, description="dashboard CPU, 10 agents")
        res["dash"] = dash_cpu(port + 20, 5.0 if args.quick else 10.0, log_dir, {
            "views": ["--refresh", "10"], "full": ["--refresh", "10", "--full-states"],
            "1fps": ["--refresh", "1"]})
        prog.advance(task)
    text = render(res, sim_s, rt_s)
    Path(args.output).write_text(text)
    console.print(text)
    console.print(f"written to {args.output}")
    return 0


def _mark(ok: bool) -> str:
    return "met" if ok else "**not met**"


def render(res: dict, sim_s: float, rt_s: float) -> str:
    s50, s99 = res["step"]
    rt = res["rt"]
    ratio = rt["latency_p50_ms"] / rt["echo_p50_ms"] if rt["echo_p50_ms"] else float("nan")
    rss = max(rt["rss_mb"])
    rows = [
        ("control step of one agent (AgentCore.step), p50 / p99", f"{s50:.1f} / {s99:.1f} us",
         "<= 100 us", _mark(s50 <= 100)),
        ("sensor-to-command latency, realtime 100 Hz, N=3, p50 / p99",
         f"{rt['latency_p50_ms']:.3f} / {rt['latency_p99_ms']:.3f} ms", "", ""),
        ("plain zenoh echo round trip, same run, 100 Hz, p50 / p99",
         f"{rt['echo_p50_ms']:.3f} / {rt['echo_p99_ms']:.3f} ms", "", ""),
        ("latency / echo at p50", f"{ratio:.2f}", "<= 1.5", _mark(ratio <= 1.5)),
        ("lockstep speed, N=3 (paper)", f"{res['ls3']:.1f}x real time", ">= 20x",
         _mark(res["ls3"] >= 20)),
        ("lockstep speed, N=10 (ring)", f"{res['ls10']:.1f}x real time", "", ""),
        ("resident memory per agent process (max of 3)", f"{rss:.1f} MB", "<= 40 MB",
         _mark(rss <= 40)),
    ]
    dash = res["dash"]
    rows.append(("fleet dash CPU, 10 agents, 10 refreshes/s", f"{dash['views']:.1f} % of a core",
                 "<= 10 %", _mark(dash["views"] <= 10)))
    rows.append(("fleet dash CPU, same, at 1 refresh/s (receiving, not drawing)",
                 f"{dash['1fps']:.1f} % of a core", "", ""))
    rows.append(("fleet dash CPU, 10 refreshes/s, --full-states (100 Hz states, thinned to "
                 "20 Hz by zenoh)", f"{dash['full']:.1f} % of a core", "", ""))
    rec = res["rec"]
    rec_ratio = rec["best"] / rec["plain"]
    rows += [
        ("recorder: highest sustained rate with zero loss (50 keys)",
         f"{rec['best']:,.0f} msg/s" + (" (limit of the offered load)" if rec["load_bound"]
                                        else ""), "", ""),
        ("plain mcap writer, same payloads, in-process", f"{rec['plain']:,.0f} msg/s", "", ""),
        ("recorder / plain writer", f"{rec_ratio:.2f}", ">= 0.4", _mark(rec_ratio >= 0.4)),
        ("keeps up with N = 50 agents at 100 Hz (15,000 msg/s)",
         "yes" if rec["best"] >= 15_000 else "no", "yes", _mark(rec["best"] >= 15_000)),
    ]
    out = ["# Benchmarks", "",
           f"Measured by `fleet bench` on {time.strftime('%Y-%m-%d')}: {_machine()}.",
           f"Realtime run {rt_s:.0f} s; lockstep runs {sim_s:.0f} sim s. Re-run "
           "`fleet bench` after changing anything on the hot path.", "",
           "| figure | measured | target | |", "|---|---|---|---|"]
    out += [f"| {a} | {b} | {c} | {d} |" for a, b, c, d in rows]
    out += ["", "How each is measured:", "",
            "- control step: `AgentCore.step` timed in-process over the paper scenario "
            "(3 agents, 3000 ticks).",
            "- latency: simd stamps each sensor as it publishes it and measures when the "
            "agent's command for that sensor arrives (p50/p99 of the last 1000), in a realtime "
            "fleet of router + simd + 3 agents flying the paper scenario. The echo runs at the "
            "same time: this process pings another over the same router at 100 Hz with a "
            "280-byte payload.",
            "- lockstep speed: sim seconds divided by wall seconds, counted by simd from its "
            "first tick to its last.",
            "- memory: VmRSS of each agent process during the realtime run.",
            "- dashboard: CPU time of the `fleet dash` process (utime + stime from /proc) over "
            "the measuring window, in a 150x45 pseudo-terminal whose output is read and "
            "discarded, watching a realtime ring of 10 agents at 100 Hz on the same machine; "
            "by default it reads each agent's 10 Hz `fleet/<id>/view`.",
            "- recorder: a load process publishes synthetic 280-byte states on 50 keys at a "
            "set rate (BLOCK, as agents do) for a few seconds while `fleet record` records; a "
            "rate counts as sustained when the load achieved it (>= 95 %) and the recording "
            "holds every message with contiguous seq. Rates tried: "
            + ", ".join(f"{t['rate']:,.0f} ({'ok' if t['lossless'] else 'loss'}, achieved "
                        f"{t['achieved']:,.0f})" for t in rec["trials"]) + ". The plain "
            "writer figure is `mcap.Writer.add_message` alone, in memory.", ""]
    return "\n".join(out)


def main() -> int:
    if len(sys.argv) == 3 and sys.argv[1] == "echo":
        return echo_main(sys.argv[2])
    if len(sys.argv) == 6 and sys.argv[1] == "load":
        return load_main(sys.argv[2], float(sys.argv[3]), float(sys.argv[4]), int(sys.argv[5]))
    print("usage: python -m tools.bench echo ENDPOINT (use 'fleet bench' to benchmark)")
    return 2


if __name__ == "__main__":
    raise SystemExit(main())

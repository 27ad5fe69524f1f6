"""The one fleet harness: start fleetform processes, know when they are ready, stop them.

``Supervisor`` starts each child in its own process group (so a terminal's Ctrl-C reaches
only the parent), logs each to a file, and stops them by PID (SIGTERM, then SIGKILL of the
group). Its own group, not its own session: the kernel schedules each session as a group of
its own (autogroup), and a bare zenoh lockstep whose every process is a session of its own
ran a quarter slower on this machine (measured). Readiness is observed, never slept for:
``Tokens`` follows liveliness tokens (an agent's token means "linked and configured"),
``wait_until`` any condition, each with a timeout and a check that nothing the caller
depends on has died; ``Fleet`` brings a whole fleet up in order.
Used by ``fleet up``, ``fleet bench`` and the tests.
"""

from __future__ import annotations

import os
import random
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path

import zenoh


def cpus_arg(cpus: set[int] | None) -> list[str]:
    """The ``--cpus`` flag of a daemon placed on ``cpus`` (none if not placed)."""
    return ["--cpus", ",".join(map(str, sorted(cpus)))] if cpus else []


@contextmanager
def on_cpus(cpus: set[int] | None) -> Iterator[None]:
    """This process (and what it starts, and the threads of a session it opens) on
    ``cpus`` while inside; as before afterwards. None: left where it is."""
    before = os.sched_getaffinity(0)
    if cpus:
        os.sched_setaffinity(0, cpus)
    try:
        yield
    finally:
        os.sched_setaffinity(0, before)


def module_argv(module: str, *args: str) -> list[str]:
    """The command line of a fleetform module (``tools.cli``, ``agentd.daemon``, ...) run
    with this interpreter: the installed package's, never a folder of the same name."""
    return [sys.executable, "-m", f"fleetform.{module}", *args]


_GIVEN: set[int] = set()


def _ephemeral_low() -> int:
    try:
        return int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768


def free_port() -> int:
    """A free loopback port for a fleet's meeting point, chosen below the kernel's ephemeral
    range: every fleetform peer listens on port 0, so a port the kernel handed out once
    (bind to 0) can be handed to one of them before the test's router binds it, and the
    test would then meet another fleet. Random, so parallel runs rarely pick the same."""
    low = _ephemeral_low()
    for _ in range(500):
        port = random.randrange(max(1024, low - 12000), low)
        if port in _GIVEN:
            continue
        with socket.socket() as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
        _GIVEN.add(port)
        return port
    raise RuntimeError("no free loopback port below the ephemeral range")


class ChildDiedError(RuntimeError):
    """A supervised process the caller depends on exited."""


class Supervisor:
    """Child processes, each in its own process group, stopped by PID."""

    def __init__(self, log_dir: Path | None = None) -> None:
        self.procs: dict[str, subprocess.Popen] = {}
        self.log_dir = Path(log_dir) if log_dir is not None else None
        self._logs: dict[str, object] = {}

    def __enter__(self) -> Supervisor:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.stop()

    def start(self, name: str, argv: list[str], **popen: object) -> subprocess.Popen:
        """Start ``argv`` as ``name`` (a name already used is replaced: a restart)."""
        out = popen.pop("stdout", None)
        if out is None and self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            out = open(self.log_dir / f"{name}.log", "ab")  # noqa: SIM115 - closed in stop
            self._logs[name] = out
        p = subprocess.Popen(argv, stdin=popen.pop("stdin", subprocess.DEVNULL), stdout=out,
                             stderr=popen.pop("stderr", subprocess.STDOUT if out else None),
                             process_group=0, **popen)
        self.procs[name] = p
        return p

    def module(self, name: str, module: str, *args: str) -> subprocess.Popen:
        return self.start(name, module_argv(module, *args))

    def log(self, name: str) -> str:
        if self.log_dir is None:
            return ""
        try:
            return (self.log_dir / f"{name}.log").read_text(errors="replace")
        except OSError:
            return ""

    def log_hint(self, name: str) -> str:
        return f" (see {self.log_dir}/{name}.log)" if self.log_dir is not None else ""

    def check(self, names: Iterable[str]) -> None:
        """Raise ChildDiedError if one of ``names`` (those started) has exited."""
        for n in names:
            p = self.procs.get(n)
            if p is not None and p.poll() is not None:
                raise ChildDiedError(f"{n} exited early with status {p.returncode}"
                                + self.log_hint(n))

    def kill(self, name: str, sig: int = signal.SIGKILL) -> None:
        """Send ``sig`` to ``name``'s process group (SIGKILL waits for it; SIGSTOP and
        SIGCONT hang and resume it in tests)."""
        p = self.procs[name]
        if p.poll() is None:
            try:
                os.killpg(p.pid, sig)
            except ProcessLookupError:
                pass
        if sig == signal.SIGKILL:
            p.wait(10)

    def stop(self, names: Iterable[str] | None = None, timeout: float = 5.0) -> None:
        """SIGTERM to each (by PID), then SIGKILL to the group of any still running."""
        names = list(self.procs) if names is None else [n for n in names if n in self.procs]
        for n in names:
            p = self.procs[n]
            if p.poll() is None:
                try:
                    os.kill(p.pid, signal.SIGCONT)  # a stopped process cannot handle SIGTERM
                    p.send_signal(signal.SIGTERM)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + timeout
        for n in names:
            p = self.procs[n]
            try:
                p.wait(max(deadline - time.monotonic(), 0.1))
            except subprocess.TimeoutExpired:
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                p.wait()
            log = self._logs.pop(n, None)
            if log is not None:
                log.close()


def wait_until(pred: Callable[[], bool], timeout: float, what: str,
               check: Callable[[], None] | None = None,
               should_stop: Callable[[], bool] | None = None, every: float = 0.02) -> bool:
    """Poll ``pred`` until true (True), ``should_stop()`` (False) or ``timeout`` s
    (TimeoutError naming ``what``); ``check()`` may raise (a child died)."""
    deadline = time.monotonic() + timeout
    while not pred():
        if check is not None:
            check()
        if should_stop is not None and should_stop():
            return False
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out after {timeout:.0f} s waiting for {what}")
        time.sleep(every)
    return True


class Tokens:
    """The liveliness tokens under a key expression, as a live set of their keys."""

    def __init__(self, session: zenoh.Session, key_expr: str) -> None:
        self.session, self.key_expr = session, key_expr
        self.keys: set[str] = set()
        self._lock = threading.Lock()
        self._sub = session.liveliness().declare_subscriber(key_expr, self._on, history=True)

    def _on(self, sample: zenoh.Sample) -> None:
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self.keys.add(str(sample.key_expr))
            else:
                self.keys.discard(str(sample.key_expr))

    def __contains__(self, key: str) -> bool:
        with self._lock:
            return key in self.keys

    def ids(self) -> set[int]:
        """The ids at the end of the keys (``fleet/alive/agent/<id>``)."""
        with self._lock:
            from fleetform.bus.keys import id_part

            found = (id_part(k.rsplit("/", 1)[-1]) for k in self.keys)
            return {i for i in found if i is not None}

    def heard_all(self, timeout: float = 0.5) -> bool:
        """Whether this set holds every token a liveliness query finds now (the query
        returns once the network has answered; the subscriber of a fresh session fills in
        over time: under load one had heard two of three agents' tokens)."""
        found = {str(r.ok.key_expr) for r in
                 self.session.liveliness().get(self.key_expr, timeout=timeout)
                 if r.ok is not None}
        with self._lock:
            return found <= self.keys

    def close(self) -> None:
        self._sub.undeclare()


def configs_held(session: zenoh.Session, timeout: float = 1.0) -> dict[int, set[int]]:
    """Per agent that answers ``fleet/<id>/config``: every configuration version it holds."""
    return {i: {v for vs in kinds.values() for v in vs}
            for i, kinds in configs_held_by_kind(session, timeout).items()}


def configs_held_by_kind(session: zenoh.Session,
                         timeout: float = 1.0) -> dict[int, dict[str, set[int]]]:
    """Per agent that answers ``fleet/<id>/config``: per kind, the versions it holds."""
    from fleetform.bus import keys
    from fleetform.bus.messages import ConfigHeld
    from fleetform.bus.node import ask_all

    out: dict[int, dict[str, set[int]]] = {}
    for held in ask_all(session, keys.ALL_CONFIG_HELD, ConfigHeld, timeout,
                        own_key=lambda h: keys.config_held(h.id)):
        mine = out.setdefault(held.id, {})
        for kind, vs in held.versions.items():
            mine.setdefault(kind, set()).update(vs)
    return out


def start_fleet(sup: Supervisor, endpoint: str, n: int, simd_args: Iterable[str] = (),
                agent_args: Iterable[str] = (), router: bool = True) -> None:
    """A router on ``endpoint`` (unless one is there), ``n`` agents and simd, each its own
    supervised process: ``router``, ``agent0`` .. ``agent<n-1>``, ``simd``."""
    if router:
        sup.module("router", "tools.cli", "router", "-l", endpoint)
    for i in range(n):
        sup.module(f"agent{i}", "agentd.daemon", "--id", str(i), *agent_args, "-e", endpoint)
    sup.module("simd", "simd.daemon", "-n", str(n), *simd_args, "-e", endpoint)


class Fleet:
    """A fleet brought up step by step on an open session, each step waiting for what
    makes the next one safe (``fleet up`` and ``fleet bench`` fly through this):
    ``router`` -> ``recorder`` (its token: its subscriptions are known) -> ``agents`` (their
    tokens: linked and configured) -> ``confirm`` (every agent holds the configuration)
    -> ``simd``. A vital child that dies, or ``should_stop()``, ends any wait."""

    def __init__(self, sup: Supervisor, session: zenoh.Session, meeting: str,
                 timeout: float = 30.0, should_stop: Callable[[], bool] | None = None,
                 secure: str | None = None) -> None:
        from fleetform.bus import keys

        self.sup = sup
        # every child runs with its own identity of the profile, or none
        self.profile = ["--secure", secure] if secure else []
        self.session = session
        self.meeting = meeting
        self.timeout = timeout
        self.should_stop = should_stop or (lambda: False)
        self.vital: list[str] = []
        self.hosts: list[str] = []
        self.agents = Tokens(session, keys.AGENT_ALIVE)

    def _wait(self, pred: Callable[[], bool], what: str) -> None:
        if not wait_until(pred, self.timeout, what, check=lambda: self.sup.check(self.vital),
                          should_stop=self.should_stop, every=0.05):
            raise InterruptedError(what)

    def router(self, name: str = "router", listen: str | None = None,
               connect: Iterable[str] = ()) -> None:
        """A router on ``listen`` (default the meeting point), linked to ``connect``."""
        links = [a for e in connect for a in ("-e", e)]
        self.sup.module(name, "tools.cli", "router", "-l", listen or self.meeting, *links,
                        *self.profile)
        self.vital.append(name)

    def recorder(self, path: str, *args: str, via: list[str] | None = None) -> None:
        """Start ``fleet record`` and wait for its token (declared after its
        subscriptions, so once seen here they are known to the fleet too)."""
        from fleetform.bus import keys

        # its own name: another recorder already running must not pass for it
        name = keys.new_recorder_name()
        token = keys.recorder_alive(name)
        # the caller chose the path (fleet up checked it before anything started)
        self.sup.module("recorder", "tools.cli", "record", "-o", str(path), "-q",
                        "--overwrite", "--name", name, *args,
                        *(via or ["-e", self.meeting]), *self.profile)
        self.vital.append("recorder")
        tokens = Tokens(self.session, token)
        try:
            self._wait(lambda: token in tokens, "the recorder to come up")
        finally:
            tokens.close()

    def foxglove(self, port: int, via: list[str] | None = None) -> None:
        """Start ``fleet foxglove`` on 127.0.0.1:``port`` (not vital: the fleet flies on
        without it)."""
        self.sup.module("foxglove", "tools.cli", "foxglove", "--port", str(port),
                        *(via or ["-e", self.meeting]), *self.profile)

    def start_agents(self, groups: list[list[int]], *args: str,
                     via: list[str] | None = None,
                     cpus: list[set[int] | None] | None = None) -> list[str]:
        """One agentd per group of ids (a lone agent or a host of several): their names.
        ``via``: session flags instead of ``-e MEETING`` (a simulated host's router);
        ``cpus``: per group, the CPUs it runs on (launcher.placement)."""
        from fleetform.bus import keys

        names = []
        for group, on in zip(groups, cpus or [None] * len(groups), strict=True):
            name = f"agent{group[0]}" if len(group) == 1 else f"agents{keys.ids_spec(group)}"
            self.sup.module(name, "agentd.daemon", "--id", keys.ids_spec(group), *args,
                            *cpus_arg(on), *(via or ["-e", self.meeting]), *self.profile)
            names.append(name)
        self.hosts += names
        return names

    def wait_agents(self, ids: Iterable[int]) -> None:
        want = set(ids)
        self._wait(lambda: self.agents.ids() >= want,
                   f"agents {sorted(want - self.agents.ids())} to come up")

    def confirm(self, publish: Callable[[], None], versions: set[int], ids: Iterable[int]
                ) -> None:
        """``publish()`` until every agent of ``ids`` holds every version."""
        ids = sorted(ids)

        def held() -> bool:
            publish()
            got = configs_held(self.session, timeout=0.5)
            return all(versions <= got.get(i, set()) for i in ids)
        self._wait(held, f"agents {ids} to confirm the configuration")

    def simd(self, *args: str, via: list[str] | None = None,
             cpus: set[int] | None = None) -> None:
        self.sup.module("simd", "simd.daemon", *args, *cpus_arg(cpus),
                        *(via or ["-e", self.meeting]), *self.profile)

    def stop(self) -> None:
        """The fleet first, the recorder once it has drained what they sent, the router
        last."""
        routers = [k for k in self.sup.procs if k.startswith("router")]
        self.sup.stop([k for k in self.sup.procs if k != "recorder" and k not in routers])
        self.sup.stop(["recorder"], timeout=30)
        self.sup.stop(routers)
        self.agents.close()

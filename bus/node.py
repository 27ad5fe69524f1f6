"""Pieces every daemon and tool share around a Zenoh session: logging, stop signals,
rejected-input counters, configuration fetch and serve (late joiners), waiting for a link,
CLI error handling."""

from __future__ import annotations

import argparse
import logging
import os
import re
import signal
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterable
from typing import TypeVar

import zenoh

from fleetform.bus import keys
from fleetform.bus.messages import (
    CONFIG_KINDS,
    KIND_NAMES,
    ConfigMessage,
    DecodeError,
    config_kind,
    decode,
    encode,
)
from fleetform.bus.session import place_process, set_zenoh_runtime
from fleetform.bus.signing import signed_bytes

T = TypeVar("T")


def setup_logging(name: str, level: str = "info") -> logging.Logger:
    logging.basicConfig(stream=sys.stderr, level=getattr(logging, level.upper(), logging.INFO),
                        format=f"%(asctime)s {name} %(levelname)s %(message)s",
                        datefmt="%H:%M:%S")
    return logging.getLogger(name)


class Stopper:
    """SIGINT/SIGTERM set an event the main loop polls, so sessions close cleanly
    (a session left open with callback subscribers hangs the interpreter at exit)."""

    def __init__(self) -> None:
        self.event = threading.Event()
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._handle)

    def _handle(self, *_: object) -> None:
        self.event.set()

    @property
    def stopped(self) -> bool:
        return self.event.is_set()


class Rejects:
    """Counts inputs dropped per key (bad JSON, bad shape, NaN, out-of-order seq...)."""

    def __init__(self, log: logging.Logger) -> None:
        self.counts: Counter[str] = Counter()
        self._log = log
        self._last_log = 0.0

    def reject(self, key: str, why: str) -> None:
        self.counts[str(key)] += 1
        now = time.monotonic()
        if now - self._last_log > 2.0:  # rate-limited: a flood must not flood the log
            self._last_log = now
            self._log.warning("rejected input on %s: %s (total %d)", key, why,
                              sum(self.counts.values()))

    def as_dict(self) -> dict[str, int]:
        return dict(self.counts)


def decode_config(kind: str, payload: bytes) -> ConfigMessage:
    return decode(payload, config_kind(kind).type)


def ask_all(session: zenoh.Session, key_expr: str, kind: type[T], timeout: float,
            own_key: Callable[[T], str] | None = None,
            on_reject: Callable[[str, str], None] | None = None) -> list[T]:
    """Every answer of every queryable on ``key_expr`` (none consolidated away), decoded as
    ``kind``. An answer that does not decode, or (with ``own_key``) comes on another key
    than its sender's own, is left out: told to ``on_reject(key, why)`` if given."""
    out: list[T] = []
    for reply in session.get(key_expr, timeout=timeout,
                             consolidation=zenoh.ConsolidationMode.NONE,
                             target=zenoh.QueryTarget.ALL):
        if reply.ok is None:
            continue
        key = str(reply.ok.key_expr)
        try:
            msg = decode(reply.ok.payload.to_bytes(), kind)
        except DecodeError as exc:
            if on_reject is not None:
                on_reject(key, str(exc))
            continue
        own = own_key(msg) if own_key is not None else key
        if key != own:
            if on_reject is not None:  # an answer on another's key is not its word
                on_reject(key, f"answer for another key ({own})")
            continue
        out.append(msg)
    return out


def fetch_configs(session: zenoh.Session, kinds: Iterable[str] = KIND_NAMES,
                  timeout: float = 1.0,
                  verify: Callable[[ConfigMessage], str | None] | None = None
                  ) -> dict[str, list[ConfigMessage]]:
    """Ask every peer serving configuration (agents, the launcher) what it knows, per kind,
    in version order; ``verify(msg)`` (a secured fleet's signature check) drops what it
    refuses.

    This is how a late joiner obtains the current topology, formation, reference and faults
    without anyone re-sending them. Answers of one version that differ are all kept (not the
    first that came), so an answer that the receiver refuses cannot hide the true one."""
    out: dict[str, list[ConfigMessage]] = {}
    for kind in kinds:
        seen: dict[tuple[int, str, bytes], ConfigMessage] = {}
        for msg in ask_all(session, config_kind(kind).key, config_kind(kind).type, timeout):
            if verify is None or verify(msg) is None:
                seen.setdefault((msg.version, msg.sig, signed_bytes(msg)), msg)
        out[kind] = sorted(seen.values(), key=lambda m: m.version)
    return out


def serve_configs(session: zenoh.Session,
                  known: Callable[[str], list[ConfigMessage]]) -> list[zenoh.Queryable]:
    """Answer config queries with every message ``known(kind)`` returns."""
    qs = []
    for kind, key in ((k.name, k.key) for k in CONFIG_KINDS):
        def answer(query: zenoh.Query, kind: str = kind, key: str = key) -> None:
            try:
                for msg in known(kind):
                    query.reply(key, encode(msg))
            except Exception:  # noqa: BLE001 - never let a reply error kill zenoh's thread
                logging.getLogger(__name__).exception("config query on %s failed", key)
        qs.append(session.declare_queryable(key, answer))
    return qs


def linked(session: zenoh.Session) -> bool:
    """Whether the session is linked to a router or a peer now."""
    return bool(list(session.info.routers_zid()) or list(session.info.peers_zid()))


def wait_linked(session: zenoh.Session, should_stop: Callable[[], bool],
                timeout: float | None = None, on_wait: Callable[[], None] | None = None,
                every: float = 5.0) -> bool:
    """Wait until the session is linked to a router or a peer (True), ``timeout`` s pass or
    ``should_stop()``; ``on_wait`` is called every ``every`` s of waiting (to say so)."""
    start = last = time.monotonic()
    while not linked(session):
        now = time.monotonic()
        if should_stop() or (timeout is not None and now - start >= timeout):
            return False
        if on_wait is not None and now - last >= every:
            last = now
            on_wait()
        time.sleep(0.02)
    return True


# What a liveliness query of the fleet's tokens answers (measured, three or ten peers, with
# and without two busy loops beside): nothing for the first ~0.05 s after linking, then
# mostly every token; but now and then nothing at all (about one answer in forty under load,
# also between two full ones), and rarely only some (a lone agent's token, not the simd's
# held by another peer: once in about six hundred answers, 0.9 s after linking; more often
# within 0.3 s of it). So an empty answer never counts, and a token is taken as absent only
# when two answers in a row that name others lack it, asked HELD_SETTLE s or more after
# linking. A token of one's own identity found is given HELD_WAIT s to go (a process killed
# a moment ago, as in a restart after a crash, loses its tokens when the router sees its
# link close).
HELD_SETTLE = 0.3
HELD_WAIT = 3.0
HELD_QUIET = 1.0  # s after linking with no token heard at all: nobody holds one


def alive_tokens(session: zenoh.Session, prefix: str = "", timeout: float = 0.5) -> set[str]:
    """The keys of the liveliness tokens under ``prefix`` + ``fleet/alive/**`` now."""
    return {str(r.ok.key_expr) for r in
            session.liveliness().get(prefix + keys.ALIVE_PREFIX + "/**", timeout=timeout)
            if r.ok is not None}


def held_elsewhere(session: zenoh.Session, mine: Callable[[str], bool], linked: float,
                   should_stop: Callable[[], bool], settle: float = HELD_SETTLE,
                   wait: float = HELD_WAIT, quiet: float = HELD_QUIET,
                   ask: Callable[[], set[str]] | None = None,
                   now: Callable[[], float] = time.monotonic,
                   sleep: Callable[[float], None] = time.sleep) -> list[str]:
    """The keys of the fleet's liveliness tokens (``fleet/alive/**``) that ``mine`` accepts:
    held by another process, since this one asks before declaring its own.

    Asked every 0.1 s from ``linked`` (monotonic time, when the session linked). Only an
    answer naming some token of the fleet counts (an empty one reached nobody), and an
    answer may lack tokens that are there (HELD_SETTLE's note): ``mine`` is absent, [], once
    two answers in a row asked ``settle`` s or more after linking lack it, or when nothing
    at all is heard for ``quiet`` s (an empty fleet). A token found is given ``wait`` s
    more to go. ``ask``, ``now`` and ``sleep`` stand in for the session's query and the
    clock in tests."""
    ask = ask or (lambda: alive_tokens(session))
    held: list[str] = []  # mine, in the last answer that counts
    absent = 0  # answers in a row that count and hold none of mine
    heard = False
    while True:
        asked = now() - linked
        seen = ask()
        waited = now() - linked
        if seen:
            heard = True
            held = sorted(k for k in seen if mine(k))
            absent = 0 if held else absent + (asked >= settle)
        if should_stop() or waited >= settle + wait:
            return held
        if (waited >= settle and absent >= 2) or (not heard and waited >= quiet):
            return []
        sleep(0.1)


CLAIMS_PENDING = 16  # older claims on their grace at once (each a timer thread): a peer
# inventing claims cannot make more; the first of them to stay decides anyway


class Claims:
    """This process's claims on roles only one process may hold: for each of ``roles`` (role
    tokens: ``fleet/alive/simd``, or agents' such as ``fleet/alive/agent/3``) a token
    ``<role>/<instance>`` (``keys.claim_instance``: when this process claimed, its Zenoh id),
    and a watch for the others' (``keys.claims`` of its one role, or every agent's claims
    for a host of several agents: one subscriber).

    ``held_elsewhere`` keeps a process from starting beside one that holds the role's token,
    but two that start at the same moment (or before their meeting point exists, and link
    together when it comes) both miss each other's: Zenoh tells no one of a second copy of a
    token. Their claims differ, so each sees the other's within milliseconds of linking. An
    older claim (``keys.older_claim``) is given ``grace`` s to go, as ``held_elsewhere``
    gives a token (a process killed a moment ago); one still there then makes this process
    the loser: ``lost`` is set and ``on_lost`` called. A process waits for that verdict
    (``settle``) before it sends anything."""

    def __init__(self, session: zenoh.Session, roles: Iterable[str],
                 on_lost: Callable[[], None], started_ns: int | None = None,
                 grace: float = HELD_WAIT) -> None:
        self.instance = keys.claim_instance(time.time_ns() if started_ns is None
                                            else started_ns, str(session.info.zid()))
        self.roles = frozenset(roles)
        self.lost: tuple[str, str] | None = None  # (role, the instance that holds it)
        self._on_lost = on_lost
        self._grace = grace
        self._lock = threading.Lock()
        self._older: dict[str, threading.Timer] = {}  # older claims seen, each on its grace
        self._tokens = [session.liveliness().declare_token(f"{r}/{self.instance}")
                        for r in sorted(self.roles)]
        watch = keys.claims(*self.roles) if len(self.roles) == 1 else keys.AGENT_CLAIMS
        self._sub = session.liveliness().declare_subscriber(watch, self._on_claim,
                                                            history=True)

    def _on_claim(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        claim = keys.claim_of(key)
        if claim is None or claim[0] not in self.roles or claim[1] == self.instance:
            return
        with self._lock:
            if sample.kind != zenoh.SampleKind.PUT:
                timer = self._older.pop(key, None)
                if timer is not None:
                    timer.cancel()  # it went in time
            elif self.lost is None and key not in self._older and \
                    len(self._older) < CLAIMS_PENDING and \
                    keys.older_claim(claim[1], self.instance):
                timer = self._older[key] = threading.Timer(self._grace, self._still_there,
                                                           (key, claim))
                timer.daemon = True
                timer.start()

    def _still_there(self, key: str, claim: tuple[str, str]) -> None:
        with self._lock:
            if self._older.pop(key, None) is None or self.lost is not None:
                return
            self.lost = claim
        self._on_lost()

    def settle(self, should_stop: Callable[[], bool]) -> None:
        """Wait while an older claim is on its grace: until it went, or this process lost."""
        while self._older and self.lost is None and not should_stop():
            time.sleep(0.02)

    def why(self, meeting: str) -> str:
        """What a process that lost says, in one line (``meeting``: its meeting point)."""
        role, other = self.lost or ("", "")
        what, harm = ("simd", "two would both feed every vehicle's agent") \
            if role == keys.SIMD_ALIVE else \
            (f"agent {keys.id_of(role)}", "two agents of one id would both command its vehicle")
        return (f"{what} also runs in another process at {meeting}, which claimed it first "
                f"({role}/{other}): stopping this one: {harm}")

    def check(self, meeting: str) -> None:
        """A one-line ValueError (``why``) if this process lost one of its roles."""
        if self.lost is not None:
            raise ValueError(self.why(meeting))

    def undeclare(self) -> None:
        with self._lock:
            for timer in self._older.values():
                timer.cancel()
            self._older.clear()
        for tok in self._tokens:
            tok.undeclare()
        self._sub.undeclare()


def wait_queryable(session: zenoh.Session, key_exprs: str | Iterable[str],
                   timeout: float) -> bool:
    """Wait until a queryable on each of ``key_exprs`` is known to this session (True) or
    ``timeout`` s pass. A fresh session learns the others' queryables a moment after it
    links; a query sent before reaches no one and returns empty, as if nobody knew.

    Give concrete keys (``fleet/3/vehicle``, not ``fleet/*/vehicle``): a querier on a
    wildcard never reports a match with queryables on the keys inside it (zenoh 1.10),
    though its queries reach them."""
    queriers = [session.declare_querier(k) for k in
                ([key_exprs] if isinstance(key_exprs, str) else key_exprs)]
    try:
        deadline = time.monotonic() + timeout
        while not all(q.matching_status.matching for q in queriers):
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.01)
        return True
    finally:
        for q in queriers:
            q.undeclare()


_RUST_SOURCE = re.compile(r"\s+at /\S+?\.rs:\d+\.?")


def zenoh_message(exc: zenoh.ZError) -> str:
    """Zenoh's error for a user: its first line without the Rust source locations it names
    (``at /root/.cargo/.../tcp.rs:61.``), with what to do when an address is taken."""
    text = _RUST_SOURCE.sub("", str(exc).splitlines()[0] if str(exc) else repr(exc))
    if "Address already in use" in text:
        text += " (another router or fleet holds it: stop it, or pick another port)"
    return text


class _Version(argparse.Action):
    """``--version``: fleetform's version and the Zenoh it flies on, looked up only when
    asked (importlib.metadata would add about 2 MB to every process: fleetform/__init__)."""

    def __init__(self, option_strings: list[str], dest: str, **kw: object) -> None:
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS,
                         help="print the version of fleetform and of eclipse-zenoh, and exit")

    def __call__(self, parser: argparse.ArgumentParser, *_: object) -> None:
        from importlib.metadata import PackageNotFoundError, version

        import fleetform
        try:
            z = version("eclipse-zenoh")
        except PackageNotFoundError:
            z = "?"
        print(f"{parser.prog} (fleetform) {fleetform.__version__}, eclipse-zenoh {z}, "
              f"Python {sys.version.split()[0]}")
        parser.exit()


def cli_main(run: Callable[[argparse.Namespace], int], parser: argparse.ArgumentParser,
             argv: list[str] | None = None) -> int:
    """Parse (with ``--version``), place the process (``--cpus``, ``--nice``), set Zenoh's
    runtimes, run, and turn expected errors into one line on stderr and exit status 2."""
    try:
        parser.add_argument("--version", action=_Version)
    except argparse.ArgumentError:
        pass  # the same parser run again (tests), or one with a --version of its own
    args = parser.parse_args(argv)
    set_zenoh_runtime()
    try:
        place_process(getattr(args, "cpus", None), getattr(args, "nice", 0))
        return run(args)
    except zenoh.ZError as exc:
        print(f"{parser.prog}: error: {zenoh_message(exc)}", file=sys.stderr)
        return 2
    except (ValueError, OSError) as exc:
        print(f"{parser.prog}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


class KeyRoutes:
    """Declares each key a wildcard subscription receives on, the first time a sample
    arrives on it (at most ``limit`` keys: a peer inventing keys cannot grow it further).

    Zenoh (1.10) routes a sample whose key its session holds no resource for by matching
    that key against every resource it knows, sample after sample, on its receive threads
    (a bare session with 300 queryables: 40-50 us of CPU per sample here, 6 us with the key
    declared). For a declared key the route is computed once and kept until the
    declarations change."""

    def __init__(self, session: zenoh.Session, limit: int = 4096) -> None:
        self._session = session
        self._limit = limit
        self._keys: dict[str, zenoh.KeyExpr | None] = {}

    def seen(self, key: str) -> None:
        if key in self._keys or len(self._keys) >= self._limit:
            return
        try:
            self._keys[key] = self._session.declare_keyexpr(key)
        except zenoh.ZError:
            self._keys[key] = None  # not a key Zenoh declares (or closing): routed as before

    def __len__(self) -> int:
        return len(self._keys)


def let_transport_send() -> None:
    """Give up the CPU for a moment right after a realtime put that another process waits
    on (a command for simd, a sensor for an agent), before going on with work that nobody
    waits on.

    A put only hands the message to a Zenoh transmit thread, which the put has just woken.
    When every CPU is busy, Linux's fair scheduler (EEVDF since 6.6) lets the running thread
    finish its time slice before the woken thread runs. On this 2-CPU machine that held a
    command back by up to about a millisecond, while the host built the next agents'
    commands. Yielding lets the transmit thread run now. It costs one system call when
    nothing else waits to run (docs/architecture.md, "Threads")."""
    os.sched_yield()


class TransmitBatching:
    """Batched: Zenoh's transmit threads (``tx-*``) run as ``SCHED_BATCH``, so a put no
    longer preempts the thread that put it. What a tick puts then leaves together, when that
    thread blocks for the next tick (or at a yield, ``let_transport_send``), instead of a
    switch to the transmit thread and back after every put (docs/architecture.md,
    "Threads"). Lockstep daemons batch, and so does a realtime host of several agents (its
    states); otherwise they are normal threads again, and a realtime put is sent at the
    yield after it.

    ``keep`` is called every tick. Zenoh starts its transmit runtime only with the first
    link, so while batching it looks for new threads at most once every ``every`` seconds;
    otherwise one pass resets what was batched (threads born later are normal ones)."""

    def __init__(self, every: float = 1.0) -> None:
        self.every = every
        self._batch: bool | None = None
        self._next = 0.0
        self._set: set[int] = set()  # threads already given the policy in force

    def keep(self, batch: bool, now: float) -> None:
        if batch == self._batch and (not batch or now < self._next):
            return
        if batch != self._batch:
            self._batch, self._set = batch, set()
        self._next = now + self.every
        policy = getattr(os, "SCHED_BATCH" if batch else "SCHED_OTHER", None)
        if policy is None:  # not Linux
            return
        for tid in transmit_threads():
            if tid not in self._set:
                try:
                    os.sched_setscheduler(tid, policy, os.sched_param(0))
                    self._set.add(tid)
                except OSError:
                    pass  # a thread that just ended


def thread_names(pid: int | str = "self") -> dict[int, str]:
    """Thread id -> name of every thread of process ``pid`` (Linux; else none)."""
    out: dict[int, str] = {}
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return out
    for tid in tids:
        try:
            with open(f"/proc/{pid}/task/{tid}/comm") as f:
                out[int(tid)] = f.read().strip()
        except OSError:
            pass  # a thread that just ended
    return out


def transmit_threads() -> list[int]:
    """The thread ids of this process's Zenoh transmit runtime (Linux; else none)."""
    return [tid for tid, name in thread_names().items() if name.startswith("tx-")]


class Inbox:
    """A FIFO subscription received on the calling thread: no hand-off from a callback
    thread to the loop that acts (a thread wake-up costs more than the control step).

    ``get()`` blocks until a sample arrives, or until a wake-up: a session-local empty put
    on the same key every ``wake_every`` s (it never leaves this process), so the loop can
    time out, do periodic work and see a stop request between samples."""

    def __init__(self, session: zenoh.Session, key_expr: str, wake_key: str | None = None,
                 wake_every: float = 0.05, size: int = 4096) -> None:
        self.session = session
        self.sub = session.declare_subscriber(key_expr, zenoh.handlers.FifoChannel(size))
        self._wake_key = wake_key or key_expr
        self._every = wake_every
        self._stop = threading.Event()
        self._ticker = threading.Thread(target=self._wake_loop, name=f"wake {key_expr}",
                                        daemon=True)
        self._ticker.start()

    def _wake_loop(self) -> None:
        while not self._stop.wait(self._every):
            self.wake()

    def wake(self) -> None:
        """Make a blocked ``get`` return None now."""
        try:
            self.session.put(self._wake_key, b"", allowed_destination=zenoh.Locality.SESSION_LOCAL)
        except zenoh.ZError:
            pass  # session closing

    def get(self) -> zenoh.Sample | None:
        """The next sample, or None for a wake-up."""
        sample = self.sub.recv()
        if len(sample.payload) == 0:
            return None  # a wake-up (or an empty payload: never a valid message)
        return sample

    def try_get(self) -> zenoh.Sample | None:
        """The next sample already waiting, without blocking (None: none, or a wake-up)."""
        while (sample := self.sub.try_recv()) is not None:
            if len(sample.payload):
                return sample
        return None

    def close(self) -> None:
        """Stop the wake-ups and undeclare (from the thread that calls ``get``)."""
        self._stop.set()
        self._ticker.join(1.0)
        self.sub.undeclare()

"""``fleet replay``: re-publish a recording's payloads, byte for byte, on their keys (or under
a prefix), with the recorded timing scaled by ``--rate``.

Liveliness channels are replayed as liveliness tokens (declared and undeclared when they
were recorded), so a dashboard sees agents appear and leave as in the live run. The
recorder's own Foxglove channel is not re-published.
"""

from __future__ import annotations

import argparse
import fnmatch
import os
import select
import sys
import termios
import time
import tty
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from operator import attrgetter

import msgspec
import zenoh
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

from fleetform.bus import keys
from fleetform.bus.argtypes import nonneg, positive
from fleetform.bus.messages import Liveliness
from fleetform.bus.node import Stopper, alive_tokens
from fleetform.bus.session import (
    add_zenoh_args,
    config_holding_meeting_point,
    meeting_point,
    role_file,
)
from fleetform.tools.mcapio import Record, first_log_time, read_in_log_order, repeats_until

# s between the last put and the session's close: closed at once, the last messages can be
# lost (measured: after 30 000 puts to a subscriber in another process, 2 of 37 closes lost
# the last ~200; with 0.3 s between, 0 of 30), since Zenoh's close does not wait until
# the peer has read them
CLOSE_LINGER = 0.5


TIMINGS = ("log", "publish")  # which of a record's times a replay follows (--timing)


def time_of(timing: str, start_ns: int = 0) -> Callable[[Record], int]:
    """A record's time (ns) under ``timing``: ``log``, when the recorder took it (its lag
    included), or ``publish``, when its sender stamped it (the fleet's own timing), and no
    earlier than ``start_ns``, the recording's first log time: what was stamped before the
    recording began (the configuration a later part repeats) plays at its start, not after
    a wait."""
    if timing == "log":
        return attrgetter("log_time")
    if timing != "publish":
        raise ValueError(f"--timing is one of {', '.join(TIMINGS)}, got {timing!r}")
    return lambda r: max(r.publish_time, start_ns)


def replay_clock(timing: str, paths: str | list[str]) -> Callable[[Record], int]:
    """``time_of`` for a recording of one or several parts: the same whatever is selected
    from it (topics, a start offset), since its start is the files' (their summaries)."""
    paths = [paths] if isinstance(paths, str) else paths
    return time_of(timing, min(first_log_time(p) for p in paths) if timing != "log" else 0)


def select_records(paths: str | list[str], topics: list[str] | None, start_offset: float,
                   timing: str = "log") -> list[Record]:
    """The records to replay: of one file, or of several that follow each other in time (a
    split recording's FILE_0.mcap, FILE_1.mcap, ...), played in the order they were
    recorded whatever the order given (a shell sorts FILE_10.mcap before FILE_2.mcap). A
    later part's repeated configuration (tools.recorder.SplitSink) is replayed when the
    part is played alone, not after the part it repeats. With ``timing`` ``publish`` they
    are put in the order of their senders' stamps (stable: one sender's messages, stamped
    in order, keep it), and ``start_offset`` counts on those."""
    recs: list[Record] = []
    prev = ""
    paths = [paths] if isinstance(paths, str) else paths
    if len(paths) > 1:
        paths = sorted(paths, key=first_log_time)
    for path in paths:
        these = read_in_log_order(path, lambda recs: [r for r in recs
                                                      if r.topic not in keys.DERIVED])
        if recs:
            until = repeats_until(path)
            these = [r for r in these if r.log_time >= until]
        if recs and these and these[0].log_time < recs[-1].log_time:
            raise ValueError(f"{path} starts before {prev} ends: these are not parts of "
                             "one recording that follow each other")
        recs += these
        prev = path
    if topics:
        recs = [r for r in recs if any(fnmatch.fnmatchcase(r.topic, p) for p in topics)]
    at = replay_clock(timing, paths)
    if timing != "log":
        recs.sort(key=at)
    if recs and start_offset > 0:
        t0 = at(recs[0]) + int(start_offset * 1e9)
        recs = [r for r in recs if at(r) >= t0]
    return recs


@contextmanager
def keypress() -> Iterator[Callable[[], str | None]]:
    """Non-blocking single-key reads from a TTY stdin (cbreak); yields a poll function."""
    if not sys.stdin.isatty():
        yield lambda: None
        return
    fd = sys.stdin.fileno()
    old = termios.tcgetattr(fd)
    tty.setcbreak(fd)
    try:
        def poll() -> str | None:
            if select.select([fd], [], [], 0)[0]:
                return os.read(fd, 1).decode(errors="ignore")
            return None
        yield poll
    finally:
        termios.tcsetattr(fd, termios.TCSADRAIN, old)


def publishers(session: zenoh.Session, recs: list[Record], prefix: str
               ) -> dict[str, zenoh.Publisher]:
    """One publisher per replayed key (liveliness keys are replayed as tokens)."""
    names = sorted({prefix + r.topic for r in recs
                    if not r.topic.startswith(keys.ALIVE_PREFIX + "/")})
    return {n: session.declare_publisher(n, congestion_control=zenoh.CongestionControl.BLOCK)
            for n in names}


def wait_for_listener(pubs: dict[str, zenoh.Publisher], stopper: Stopper,
                      say: Callable[[str], None],
                      timeout: float | None = None) -> bool:
    """Until someone subscribes to any replayed key (True), a stop, or ``timeout``; says
    every 5 s what it waits for. Nothing is published to nobody."""
    start = time.monotonic()
    said: float | None = None
    while not any(p.matching_status.matching for p in pubs.values()):
        now = time.monotonic()
        if stopper.stopped or (timeout is not None and now - start >= timeout):
            return False
        if (said is None and now - start >= 0.5) or (said is not None and now - said >= 5.0):
            said = now
            say()
        time.sleep(0.05)
    return True


def flying_under(session: zenoh.Session, prefix: str, timeout: float = 1.0) -> list[str]:
    """The live tokens of a fleet's simd, agents and hosts under ``prefix``: a replay onto
    their keys would hand the recording to them (its commands to the vehicles, its old
    states to the agents as their neighbours'). Recorders and viewers do not count."""
    live = (keys.SIMD_ALIVE, keys.AGENT_ALIVE, keys.HOST_ALIVE)
    return sorted(k for k in alive_tokens(session, prefix, timeout)
                  if any(zenoh.KeyExpr(prefix + e).intersects(zenoh.KeyExpr(k)) for e in live))


def replay(session: zenoh.Session, recs: list[Record], rate: float, prefix: str,
           stopper: Stopper,
           on_progress: Callable[[int, float, bool], None] | None = None,
           poll_key: Callable[[], str | None] = lambda: None,
           pubs: dict[str, zenoh.Publisher] | None = None,
           at: Callable[[Record], int] = attrgetter("log_time")) -> int:
    """Publish ``recs`` once with their timing (``at``: ``replay_clock``; ``recs`` in that
    order, as ``select_records`` gives them); returns how many were replayed (puts, and the
    token changes made)."""
    pubs = {} if pubs is None else pubs
    tokens: dict[str, zenoh.LivelinessToken] = {}
    live_dec = msgspec.json.Decoder(Liveliness)
    if not recs:
        return 0
    t_rec0 = at(recs[0])
    wall0 = time.monotonic()
    paused_at: float | None = None
    sent = 0
    try:
        for k, r in enumerate(recs):
            target = wall0 + (at(r) - t_rec0) / 1e9 / rate
            while True:
                key = poll_key()
                if key == " ":
                    if paused_at is None:
                        paused_at = time.monotonic()
                    else:
                        wall0 += time.monotonic() - paused_at
                        target += time.monotonic() - paused_at
                        paused_at = None
                if stopper.stopped:
                    return sent
                now = time.monotonic()
                if paused_at is None and now >= target:
                    break
                time.sleep(min(0.05, max(target - now, 0.0005)) if paused_at is None else 0.05)
            name = prefix + r.topic
            if r.topic.startswith(keys.ALIVE_PREFIX + "/"):
                try:
                    ev = live_dec.decode(r.data)
                except (msgspec.DecodeError, msgspec.ValidationError):
                    continue
                if ev.alive and name not in tokens:
                    tokens[name] = session.liveliness().declare_token(name)
                    sent += 1
                elif not ev.alive and name in tokens:
                    tokens.pop(name).undeclare()
                    sent += 1
                continue
            pub = pubs.get(name)
            if pub is None:
                pub = pubs[name] = session.declare_publisher(
                    name, congestion_control=zenoh.CongestionControl.BLOCK)
            pub.put(r.data)
            sent += 1
            if on_progress and k % 50 == 0:
                on_progress(k + 1, (at(r) - t_rec0) / 1e9, paused_at is not None)
        if on_progress:
            on_progress(len(recs), (at(recs[-1]) - t_rec0) / 1e9, False)
    finally:
        for tok in tokens.values():
            tok.undeclare()
    return sent


def unpermitted(recs: list[Record], prefix: str, config_file: str
                ) -> tuple[list[str], list[str]]:
    """Under a security profile the replay speaks as the operator, whose access control
    drops every put and token outside its keys without a word: (the keys it may not put,
    the liveliness keys it may not declare), of ``recs`` under ``prefix``."""
    from fleetform.tools.secure import permitted

    def refused(what: str, alive: bool) -> list[str]:
        allowed = [zenoh.KeyExpr(k) for k in permitted(config_file, "operator", what)]
        return sorted({prefix + r.topic for r in recs
                       if r.topic.startswith(keys.ALIVE_PREFIX + "/") == alive
                       and not any(a.includes(zenoh.KeyExpr(prefix + r.topic))
                                   for a in allowed)})
    return refused("put", False), refused("token", True)


def add_parser(sub: argparse._SubParsersAction) -> None:
    rp = sub.add_parser("replay", help="re-publish a recording",
                        description="Re-publish a recording's payloads byte for byte on their "
                                    "keys with the recorded timing; space pauses on a TTY.")
    rp.add_argument("file", metavar="FILE.mcap", nargs="+",
                    help="a recording, or the parts of a split one (FILE_*.mcap: played in "
                         "the order recorded, whatever the order given)")
    rp.add_argument("--rate", type=positive, default=1.0, help="speed factor (default 1)")
    rp.add_argument("--loop", action="store_true", help="start again at the end")
    rp.add_argument("--start-offset", type=nonneg, default=0.0, metavar="S",
                    help="skip the first S seconds")
    rp.add_argument("--timing", choices=TIMINGS, default="log",
                    help="whose clock the replay follows: log (default), when the recorder "
                         "took each message (a recorder that fell behind, as at lockstep "
                         "N = 100, took them bunched); publish, when each sender stamped it "
                         "(the fleet's own timing; senders' clocks must agree, as on one "
                         "machine)")
    rp.add_argument("--topics", nargs="+", metavar="PATTERN",
                    help="only keys matching these shell patterns, e.g. 'fleet/*/state'")
    rp.add_argument("--prefix", default="", metavar="P",
                    help="publish under P + key, e.g. 'replay/' (default: the recorded keys)")
    rp.add_argument("--wait-listener", type=nonneg, default=3600.0, metavar="S",
                    help="wait up to S s for a subscriber before replaying (default an hour; "
                         "0 = replay at once, even to nobody)")
    rp.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    add_zenoh_args(rp)
    rp.set_defaults(func=run_replay)


def run_replay(args: argparse.Namespace) -> int:
    recs = select_records(args.file, args.topics, args.start_offset, args.timing)
    if not recs:
        raise ValueError(f"nothing to replay in {' '.join(args.file)} (check --topics / "
                         "--start-offset)")
    console = Console(stderr=True)
    if args.secure:
        puts, tokens = unpermitted(recs, args.prefix, role_file(args, "operator"))
        if puts:
            raise ValueError(
                f"under --secure the replay speaks as the operator, which may not publish "
                f"{puts[0]}{f' and {len(puts) - 1} other keys' if len(puts) > 1 else ''} of "
                f"this recording (its access control would drop them): replay with "
                f"--prefix replay/ and watch with 'fleet dash --secure DIR --prefix replay/'")
        if tokens:  # a profile made before the operator could declare replay/** tokens
            console.print(f"replay: not replaying {len(tokens)} liveliness tokens (this "
                          f"profile's operator may not declare them; 'fleet secure init "
                          f"--force' makes one that may)")
            skip = set(tokens)
            recs = [r for r in recs if args.prefix + r.topic not in skip]
    stopper = Stopper()
    at = replay_clock(args.timing, args.file)
    span = (at(recs[-1]) - at(recs[0])) / 1e9
    total = 0
    conf, holds = config_holding_meeting_point(args)
    sec = f" --secure {args.secure}" if args.secure else ""
    record = f" or 'fleet record{sec}'"  # it records fleet/**, not a prefix
    with zenoh.open(conf) as session, keypress() as poll:
        meet = meeting_point(args)
        pubs = publishers(session, recs, args.prefix)
        if args.wait_listener > 0 and not wait_for_listener(
                pubs, stopper, lambda: console.print(
                    f"replay: waiting for a subscriber to {args.prefix or ''}fleet/... "
                    f"({'holding the meeting point ' if holds else 'at '}{meet}: start "
                    f"'fleet dash{sec}{' --prefix ' + args.prefix if args.prefix else ''}'"
                    f"{'' if args.prefix else record} there)"),
                timeout=args.wait_listener):
            if stopper.stopped:
                return 130
            raise ValueError(f"nobody subscribed to the replayed keys within "
                             f"{args.wait_listener:g} s at {meet}: nothing replayed")
        flying = [] if holds else flying_under(session, args.prefix)
        if flying:
            where = f"under {args.prefix!r}" if args.prefix else "on the fleet's own keys"
            raise ValueError(
                f"a fleet is flying at {meet} {where} ({', '.join(flying[:3])}"
                f"{', ...' if len(flying) > 3 else ''}): the replay would feed its vehicles "
                f"the recording's commands and its agents old states; replay with --prefix "
                f"replay/ and watch with 'fleet dash{sec} --prefix replay/'")
        console.print(f"replay: {len(recs)} messages, {span:.1f} s recorded, at x{args.rate:g}")
        show = console.is_terminal and not args.quiet
        while True:
            with Progress(TextColumn("[bold]replay"), BarColumn(),
                          TextColumn("{task.fields[state]} {task.completed:.1f}/{task.total:.1f}"
                                     " s"), TimeRemainingColumn(), console=console,
                          disable=not show, transient=True) as prog:
                task = prog.add_task("replay", total=span, state="")

                def progress(n, t, paused, task=task, prog=prog):
                    prog.update(task, completed=t, state="paused (space)" if paused else
                                f"x{args.rate:g}")
                total += replay(session, recs, args.rate, args.prefix, stopper, progress,
                                poll, pubs, at)
            if not args.loop or stopper.stopped:
                break
        if not stopper.stopped:
            time.sleep(CLOSE_LINGER)
    print(f"replayed {total} messages from {' '.join(args.file)}", file=sys.stderr)
    return 130 if stopper.stopped else 0

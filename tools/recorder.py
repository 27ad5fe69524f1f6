"""``fleet record``: every message on ``fleet/**`` and ``sim/**`` (and liveliness changes)
into an MCAP file, one channel per key.

Schema encoding ``jsonschema`` generated from the msgspec Struct of the key (root
``type: object``), message encoding ``json``, payload bytes exactly as received,
log_time = receive time, publish_time = the message's ``stamp``, sequence = its ``seq``.
Chunked and zstd-compressed, flushed at least once a second (a ``kill -9`` loses at most
about a second; ``fleet mcap recover`` rewrites such a file), finished cleanly on SIGINT and
SIGTERM once what is still arriving has been drained. Samples wait in Zenoh FIFO channels
drained by one loop (no Python callback per message); a full channel pushes back on the
publishers rather than dropping.
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import re
import sys
import time
from collections.abc import Callable
from contextlib import nullcontext
from dataclasses import dataclass, field
from importlib.metadata import version
from typing import BinaryIO

import msgspec
import zenoh
from foxglove import messages as fm

from fleetform import __version__
from fleetform.bus import keys
from fleetform.bus.argtypes import count, positive
from fleetform.bus.messages import (
    DecodeError,
    FleetMetrics,
    FoxglovePose,
    FoxglovePosesInFrame,
    FoxgloveQuaternion,
    FoxgloveTime,
    FoxgloveVector3,
    Header,
    Liveliness,
    config_kind_of_key,
    decode,
    encode,
    json_schema,
    message_type,
)
from fleetform.bus.node import KeyRoutes, Stopper
from fleetform.bus.session import add_zenoh_args, config_from_args
from fleetform.scenarios.book import ConfigBook
from fleetform.tools.mcapio import REPEATS_UNTIL, check_output, mcap_writer, split_name
from fleetform.tools.scene.draw import SceneFromMessages
from fleetform.tools.scene.draw import quaternion as euler_quaternion

FIFO = 1 << 16  # samples buffered per subscription before zenoh pushes back
IDLE = 0.005  # s the loop sleeps when nothing was waiting
QUIET = 0.2  # s without a sample after a stop request: what was in flight has arrived
DRAIN_MAX = 1.0  # s at most of draining after a stop request (a flood never goes quiet)
# messages written between two yields of the CPU: niceness sets the recorder's share, not how
# long it keeps a CPU once it has it (a slice, about 1.5 ms here), and a host of agents that
# woke meanwhile waited for it (measured: docs/architecture.md, "Recording")
YIELD_EVERY = 4
FOXGLOVE_SCHEMA = "foxglove.PosesInFrame"
# ticks between two Foxglove pose frames (10 Hz at 100 Hz, the view rate the 3D scene is
# drawn at): a frame of every agent at every tick was a quarter of the recorder's work per
# state at N = 100 (docs/architecture.md, "Recording")
POSES_EVERY = 10
BEHIND_WARN = 2.0  # s behind the fleet at which the recorder says it cannot keep up
NICE = 10  # scheduling niceness added by default: an observer yields to the control loops


class _Pose(msgspec.Struct):
    """The part of a State the recorder needs: its header and what the Foxglove poses
    channel shows (one decode of a state, of only these fields)."""

    id: int
    tick: int
    t: float
    pos: tuple[float, float, float]
    att: tuple[float, float, float]
    seq: int = 0
    stamp: int = 0


@dataclass
class RecorderStats:
    messages: int = 0
    bytes: int = 0
    gaps: int = 0  # messages missing from a key's seq sequence (lost before us)
    per_key: dict[str, int] = field(default_factory=dict)
    # How far behind the fleet the recorder is (ns): each message's delay (taken minus
    # stamped) above the least delay seen on its key, so a publisher's clock offset (another
    # machine) and the network's own latency do not count, only a backlog. Past its buffer
    # (FIFO samples) a recorder that falls behind makes the publishers wait: the fleet's
    # ticks come late (docs/architecture.md, "Recording").
    behind_ns: int = 0  # of the last message
    max_behind_ns: int = 0
    least_delay: dict[str, int] = field(default_factory=dict)

    def took(self, key: str, stamp: int, log_time: int) -> None:
        """A message of ``key`` stamped ``stamp`` was taken at ``log_time`` (ns)."""
        delay = log_time - stamp
        least = self.least_delay.get(key)
        if least is None or delay < least:
            self.least_delay[key] = least = delay
        self.behind_ns = delay - least
        if self.behind_ns > self.max_behind_ns:
            self.max_behind_ns = self.behind_ns


def quaternion(roll: float, pitch: float, yaw: float) -> FoxgloveQuaternion:
    x, y, z, w = euler_quaternion(roll, pitch, yaw)
    return FoxgloveQuaternion(x=x, y=y, z=z, w=w)


class McapSink:
    """The MCAP side: schemas and channels registered on first sight of a key; the derived
    Foxglove channels (poses at every ``poses_every``-th tick, the 3D scene at every round
    of views)."""

    def __init__(self, stream: BinaryIO, metadata: dict[str, str],
                 chunk_size: int = 1 << 20, scene: SceneFromMessages | None = None,
                 stats: RecorderStats | None = None, last_seq: dict[str, int] | None = None,
                 poses_every: int = POSES_EVERY) -> None:
        self.stream = stream
        self.writer = mcap_writer(stream, chunk_size)
        self.writer.start(profile="", library=f"fleetform {__version__}")
        self.writer.add_metadata("fleetform", metadata)
        self.schemas: dict[str, int] = {}
        self.channels: dict[str, int] = {}
        self.stats = stats if stats is not None else RecorderStats()
        self._last_seq: dict[str, int] = last_seq if last_seq is not None else {}
        self._header = msgspec.json.Decoder(Header)
        self._pose = msgspec.json.Decoder(_Pose)
        self._poses: dict[int, _Pose] = {}
        self._poses_max_tick = -1
        self._poses_seq = 1
        self.poses_every = poses_every
        # a split recording hands its scene on, so each file's scene starts complete
        self.scene = scene if scene is not None else SceneFromMessages()
        self._scene_seq = 1
        self.first_log_time: int | None = None

    def _schema(self, kind: type | None, name: str | None = None) -> int:
        """The schema of a Struct, generated from it (0: a key fleetform does not know)."""
        if kind is None:
            return 0
        name = name or f"fleetform.{kind.__name__}"
        if name not in self.schemas:
            self.schemas[name] = self.writer.register_schema(
                name=name, encoding="jsonschema", data=json.dumps(json_schema(kind)).encode())
        return self.schemas[name]

    def channel(self, key: str, kind: type | None = None, schema_name: str | None = None
                ) -> int:
        ch = self.channels.get(key)
        if ch is None:
            schema = self._schema(kind or message_type(key), schema_name)
            ch = self.channels[key] = self.writer.register_channel(
                topic=key, message_encoding="json", schema_id=schema)
        return ch

    def write(self, key: str, data: bytes, log_time: int) -> None:
        if self.first_log_time is None:
            self.first_log_time = log_time
        ch = self.channel(key)
        state = key.endswith("/state")
        pose = self._decode_pose(data) if state else None
        try:
            h = pose if pose is not None else self._header.decode(data)
            stamp, seq = h.stamp, h.seq
        except (msgspec.DecodeError, msgspec.ValidationError):
            stamp, seq = log_time, 0  # hostile or foreign payload: keep it, bytes as received
        st = self.stats
        if not 0 < stamp < 1 << 63:
            stamp = log_time
        elif seq > 0:  # a fleetform message's own stamp (seq 0: no header of ours)
            st.took(key, stamp, log_time)
        self.writer.add_message(ch, log_time=log_time, data=data, publish_time=stamp,
                                sequence=seq & 0xFFFFFFFF)
        st.messages += 1
        st.bytes += len(data)
        st.per_key[key] = st.per_key.get(key, 0) + 1
        last = self._last_seq.get(key)
        if last is not None and seq > last + 1:
            st.gaps += seq - last - 1
        if seq > 0:
            self._last_seq[key] = seq
        if state:
            if pose is not None:  # one that does not decode is recorded as it came, not drawn
                self._foxglove(pose, log_time)
        elif not key.endswith(("/sensor", "/cmd")):  # views, configuration, status, tokens
            drawn = self.scene.take(key, data, log_time / 1e9)
            if drawn is not None:
                self._write_scene(*drawn, log_time)

    def _write_scene(self, scene: fm.SceneUpdate, metrics: FleetMetrics, log_time: int
                     ) -> None:
        ch = self.channels.get(keys.FOXGLOVE_SCENE)
        if ch is None:
            s = fm.SceneUpdate.get_schema()  # foxglove's own protobuf schema, from the SDK
            sid = self.writer.register_schema(name=s.name, encoding=s.encoding, data=s.data)
            ch = self.channels[keys.FOXGLOVE_SCENE] = self.writer.register_channel(
                topic=keys.FOXGLOVE_SCENE, message_encoding="protobuf", schema_id=sid)
        self.writer.add_message(ch, log_time=log_time, data=scene.encode(),
                                publish_time=log_time, sequence=self._scene_seq)
        ch = self.channel(keys.FOXGLOVE_METRICS, FleetMetrics)
        self.writer.add_message(ch, log_time=log_time, data=encode(metrics),
                                publish_time=log_time, sequence=self._scene_seq)
        self._scene_seq += 1

    def repeat(self, key: str, data: bytes, stamp: int, seq: int, log_time: int) -> None:
        """A configuration message received before this file began, written again at its
        start (not counted: it was counted when it arrived)."""
        self.writer.add_message(self.channel(key), log_time=log_time, data=data,
                                publish_time=stamp, sequence=seq & 0xFFFFFFFF)

    def _decode_pose(self, data: bytes) -> _Pose | None:
        try:
            return self._pose.decode(data)
        except (msgspec.DecodeError, msgspec.ValidationError):
            return None

    def _foxglove(self, s: _Pose, log_time: int) -> None:
        """One foxglove.PosesInFrame per ``poses_every``-th tick with every agent's latest
        pose, written once a later tick begins (by tick, so a lockstep recording is the same
        run after run)."""
        if self._poses and s.tick > self._poses_max_tick and \
                self._poses_max_tick % self.poses_every == 0:
            sec, nsec = divmod(int(round(max(p.t for p in self._poses.values()) * 1e9)), 10**9)
            msg = FoxglovePosesInFrame(
                timestamp=FoxgloveTime(sec=sec, nsec=nsec), frame_id="world",
                poses=[FoxglovePose(position=FoxgloveVector3(*p.pos),
                                    orientation=quaternion(*p.att))
                       for _, p in sorted(self._poses.items())])
            ch = self.channel(keys.FOXGLOVE_POSES, FoxglovePosesInFrame, FOXGLOVE_SCHEMA)
            self.writer.add_message(ch, log_time=log_time, data=encode(msg),
                                    publish_time=log_time, sequence=self._poses_seq)
            self._poses_seq += 1
        self._poses[s.id] = s
        self._poses_max_tick = max(self._poses_max_tick, s.tick)

    def flush(self) -> None:
        self.writer.flush()

    def finish(self) -> None:
        self.writer.finish()


class SplitSink:
    """Numbered files, each a complete MCAP (its own schemas, channels, summary and
    metadata): a new one once the current file holds ``split_size`` bytes or spans
    ``split_duration`` s of log time. Counts, sequence gaps and the scene carry across.

    Configuration is state, not an event: each later file begins with the configuration
    messages received so far that an agent would hold (a ConfigBook of its own decides:
    valid ones, the newest of each kind, the first of a version), as they came, logged just
    before its first message and marked by REPEATS_UNTIL in its metadata, so a later part
    alone knows the graph and formation its states fly on (as rosbag2 repeats
    transient-local topics in each split file)."""

    CHECK_EVERY = 256  # writes between size checks (a tell() per message is not free)

    def __init__(self, path: str, metadata: dict[str, str], chunk_size: int,
                 split_size: int | None, split_duration: float | None,
                 poses_every: int = POSES_EVERY) -> None:
        self.path, self.metadata = path, metadata
        self.poses_every = poses_every
        self.split_size, self.split_duration = split_size, split_duration
        # chunks no larger than a file, so a small split size still splits
        self.chunk_size = (min(chunk_size, max(split_size // 2, 4096)) if split_size
                           else chunk_size)
        self.stats = RecorderStats()
        self._last_seq: dict[str, int] = {}
        self._scene = SceneFromMessages()
        # the configuration an agent would hold, and each message's bytes as received:
        # (key, version) -> (payload, stamp, seq), in the order received
        self._book = ConfigBook()
        self._config: dict[tuple[str, int], tuple[bytes, int, int]] = {}
        self.files: list[str] = []
        self._writes = 0
        self._open()

    def _open(self, first_log_time: int | None = None) -> None:
        name = split_name(self.path, len(self.files))
        self.files.append(name)
        meta = {**self.metadata, "split_index": str(len(self.files) - 1)}
        repeat = first_log_time is not None and bool(self._config)
        if repeat:
            meta[REPEATS_UNTIL] = str(first_log_time)
        self._stream = open(name, "wb")  # noqa: SIM115 - closed in _close
        self.sink = McapSink(self._stream, meta, self.chunk_size, self._scene, self.stats,
                             self._last_seq, self.poses_every)
        if repeat:
            for (key, _), (data, stamp, seq) in self._config.items():
                self.sink.repeat(key, data, stamp, seq, first_log_time - 1)

    def _remember(self, key: str, data: bytes) -> None:
        kind = config_kind_of_key(key)
        if kind is None:
            return
        try:
            msg = decode(data, kind.type)
        except DecodeError:
            return  # what no agent would hold is not repeated (it is recorded as it came)
        before = self._book.changes
        self._book.add(msg)
        if self._book.changes == before:
            return  # known, invalid, or a version held with other content
        self._config[key, msg.version] = (data, msg.stamp, msg.seq)
        held = {m.version for m in self._book.messages[kind.name]}
        for k, v in [kv for kv in self._config if kv[0] == key and kv[1] not in held]:
            del self._config[k, v]  # the book let it go (it keeps the newest per kind)

    def _close(self) -> None:
        self.sink.finish()
        self._stream.close()

    def _full(self, log_time: int) -> bool:
        first = self.sink.first_log_time
        if self.split_duration and first is not None and \
                log_time - first >= self.split_duration * 1e9:
            return True
        if self.split_size:
            self._writes += 1
            if self._writes % self.CHECK_EVERY == 0 and self._stream.tell() >= self.split_size:
                return True
        return False

    def write(self, key: str, data: bytes, log_time: int) -> None:
        if self._full(log_time):
            self._close()
            self._open(log_time)
        self.sink.write(key, data, log_time)
        self._remember(key, data)

    def flush(self) -> None:
        self.sink.flush()

    def finish(self) -> None:
        self._close()


class TokenChanges:
    """Liveliness changes as the recorder writes them: each token's key numbers its own
    changes 1, 2, ... (as every other key's seq counts its messages), so a token that comes
    and goes is not read as messages missing on its key."""

    def __init__(self) -> None:
        self._seq: dict[str, int] = {}

    def change(self, key: str, alive: bool, stamp_ns: int) -> Liveliness:
        seq = self._seq[key] = self._seq.get(key, 0) + 1
        return Liveliness(seq=seq, t=0.0, stamp=stamp_ns, key=key, alive=alive)


class LogClock:
    """The recorder's clock for log times (ns): the wall clock when it starts, carried on by
    the monotonic clock. So log times never go back, however the wall clock is stepped while
    it records (a step back made the file go back in time, and every reader then took the
    slower log-time merge, tools/mcapio.py), and they stay on wall time within the clocks'
    drift: a NTP step of the wall clock is not followed, a slew is (Linux slews the
    monotonic clock with it)."""

    def __init__(self, wall_ns: Callable[[], int] = time.time_ns,
                 monotonic_ns: Callable[[], int] = time.monotonic_ns) -> None:
        self._monotonic_ns = monotonic_ns
        self._offset = wall_ns() - monotonic_ns()

    def __call__(self) -> int:
        return self._monotonic_ns() + self._offset


def record(session: zenoh.Session, sink: McapSink | SplitSink,
           should_stop: Callable[[], bool], on_status: Callable[[RecorderStats, float], None]
           | None = None, flush_period: float = 1.0, duration: float | None = None,
           on_ready: Callable[[], None] | None = None, name: str | None = None
           ) -> RecorderStats:
    """Record into ``sink`` until ``should_stop()`` (or ``duration`` s); returns the counts.
    Its token, ``fleet/alive/recorder/<name>`` (default a random name), is declared once
    its subscriptions are.

    The loop takes everything waiting, then sleeps IDLE s when there was nothing: waking
    for each message (blocking on the channel) or every half millisecond cost a third more
    CPU here, and the recorder shares two cores with the fleet it records. log_time is when
    the loop took the message, so within about IDLE of its arrival, on a LogClock."""
    now_ns = LogClock()
    fleet = session.declare_subscriber("fleet/**", zenoh.handlers.FifoChannel(FIFO))
    sim = session.declare_subscriber("sim/**", zenoh.handlers.FifoChannel(FIFO))
    alive_q: queue.SimpleQueue[tuple[str, bool, int]] = queue.SimpleQueue()
    alive_sub = session.liveliness().declare_subscriber(
        "fleet/alive/**", lambda s: alive_q.put(
            (str(s.key_expr), s.kind == zenoh.SampleKind.PUT, now_ns())), history=True)
    own = keys.recorder_alive(name or keys.new_recorder_name())
    token = session.liveliness().declare_token(own)
    if on_ready is not None:
        on_ready()
    changes = TokenChanges()
    start = time.monotonic()
    last_flush = last_status = start
    last_count = 0

    routes = KeyRoutes(session)

    def take(sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        routes.seen(key)
        sink.write(key, sample.payload.to_bytes(), now_ns())

    def take_changes() -> int:
        n = 0
        while not alive_q.empty():
            # stamped when it happened, logged when taken, like every other message: log
            # times then rise with the writes, so a split file never reaches back into
            # the one before it (a change taken after 20 000 messages was logged up to
            # half a second before them, and replaying the parts failed)
            key, alive, t_ns = alive_q.get_nowait()
            sink.write(key, encode(changes.change(key, alive, t_ns)), now_ns())
            n += 1
        return n

    def drain_all(limit: int) -> int:
        n = 0
        while n < limit and (sample := fleet.try_recv()) is not None:
            take(sample)
            n += 1
            if not n % YIELD_EVERY:
                os.sched_yield()  # give way to a control loop waiting for this CPU
        while (sample := sim.try_recv()) is not None:
            take(sample)
            n += 1
        return n

    try:
        while not should_stop() and (duration is None or time.monotonic() - start < duration):
            take_changes()
            if not drain_all(20_000):
                time.sleep(IDLE)
            now = time.monotonic()
            if now - last_flush >= flush_period:
                sink.flush()
                last_flush = now
            if on_status and now - last_status >= 0.5:
                on_status(sink.stats, (sink.stats.messages - last_count) / (now - last_status))
                last_count, last_status = sink.stats.messages, now
        # what is queued or still in flight belongs to the recording, token changes too (a
        # fleet that stopped while the recorder worked through a backlog lost every
        # deletion): drain until quiet
        quiet_since = stop_at = time.monotonic()
        while time.monotonic() - quiet_since < QUIET and time.monotonic() - stop_at < DRAIN_MAX:
            if take_changes() + drain_all(1 << 30):
                quiet_since = time.monotonic()
            time.sleep(0.005)
        # its own token goes with the file: written here, as no change of it can arrive
        # once the file is closed
        end = now_ns()
        sink.write(own, encode(changes.change(own, False, end)), end)
    finally:
        token.undeclare()
        alive_sub.undeclare()
        fleet.undeclare()
        sim.undeclare()
        sink.finish()
    return sink.stats


def add_parser(sub: argparse._SubParsersAction) -> None:
    rec = sub.add_parser("record", help="record every fleet message to MCAP",
                         description="Record every message on fleet/** and sim/** plus "
                                     "liveliness changes to an MCAP file (one channel per key, "
                                     "JSON with jsonschema schemas, Foxglove-ready). Stops "
                                     "cleanly on Ctrl-C/SIGTERM; flushed every second.")
    rec.add_argument("-o", "--output", required=True, metavar="FILE.mcap")
    rec.add_argument("--duration", type=positive, default=None, help="stop after S wall seconds")
    rec.add_argument("--name", type=recorder_name, default=None,
                     help="this recorder's liveliness token is fleet/alive/recorder/NAME "
                          "(default a random name): a launcher waits for its own recorder, "
                          "not for another one already running")
    rec.add_argument("--scenario", default=None, help="scenario name for the metadata")
    rec.add_argument("--split-size", type=byte_size, default=None, metavar="SIZE",
                     help="start a new file once one holds SIZE bytes (e.g. 500K, 100M, 2G): "
                          "FILE_0.mcap, FILE_1.mcap, ..., each a complete MCAP")
    rec.add_argument("--split-duration", type=float, default=None, metavar="S",
                     help="start a new file every S seconds (numbered as --split-size)")
    rec.add_argument("--nice", type=int, default=NICE, metavar="N",
                     help=f"run N steps nicer than the caller (default {NICE}, 0 = as the "
                          "caller): the recorder yields the CPU to the fleet it records, "
                          "whose control loops it must not delay; it stays lossless by "
                          "pushing back on publishers, not by priority (applied with --cpus, "
                          "before the session opens)")
    rec.add_argument("--overwrite", action="store_true",
                     help="replace FILE.mcap (or FILE_0.mcap, ... with a split) if it exists "
                          "(default: refuse, as losing a recording is never a side effect)")
    rec.add_argument("--poses-every", type=count, default=POSES_EVERY, metavar="K",
                     help=f"write the Foxglove poses channel (fleet/foxglove/poses, every "
                          f"agent's pose) every K ticks (default {POSES_EVERY}: 10 Hz at "
                          "100 Hz, the rate of the 3D scene; 1 = every tick, which costs the "
                          "recorder a quarter more per state at 100 agents). The fleet's own "
                          "states are recorded at every tick either way")
    rec.add_argument("-q", "--quiet", action="store_true", help="no status line")
    add_zenoh_args(rec)
    rec.set_defaults(func=run_record, gains_json=None)


def behind_warning(st: RecorderStats) -> str:
    """A line for a recorder that fell BEHIND_WARN s or more behind the fleet ("" if not)."""
    behind = st.max_behind_ns / 1e9
    if behind < BEHIND_WARN:
        return ""
    return (f"fleet record: fell {behind:.1f} s behind the fleet: it cannot keep up on this "
            f"machine, and once its buffer ({FIFO} messages) is full the publishers wait for "
            f"it, so the fleet's ticks come late (docs/architecture.md, \"Recording\")")


def run_record(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.live import Live
    from rich.text import Text

    stopper = Stopper()
    meta = {"fleetform_version": __version__, "command_line": " ".join(sys.argv),
            "zenoh_version": version("eclipse-zenoh"), "scenario": args.scenario or "",
            "gains": args.gains_json or "{}"}
    console = Console(stderr=True)
    live = Live(Text("recording..."), console=console, transient=False) \
        if console.is_terminal and not args.quiet else None
    last_print = [0.0]
    warned = [False]

    def status(st: RecorderStats, rate: float) -> None:
        line = (f"recording {args.output}: {st.messages} messages ({rate:,.0f}/s), "
                f"{st.bytes / 1e6:.1f} MB, {len(st.per_key)} keys, gaps {st.gaps}"
                f"{f', {st.behind_ns / 1e9:.1f} s behind' if st.behind_ns >= 5e8 else ''}")
        if live is not None:
            live.update(Text(line))
        elif not args.quiet and time.monotonic() - last_print[0] > 5:
            last_print[0] = time.monotonic()
            print(line, file=sys.stderr, flush=True)
        warning = behind_warning(st)
        if warning and not warned[0]:  # once, quiet or not: it says why the fleet is late
            warned[0] = True
            console.print(warning, markup=False, highlight=False)

    if args.split_duration is not None and not args.split_duration > 0:
        raise ValueError(f"--split-duration must be > 0, got {args.split_duration}")
    split = bool(args.split_size or args.split_duration)
    check_output(args.output, split, args.overwrite)
    with zenoh.open(config_from_args(args, "viewer")) as session, \
            (nullcontext(None) if split else open(args.output, "wb")) as f:
        sink = SplitSink(args.output, meta, 1 << 20, args.split_size, args.split_duration,
                         args.poses_every) \
            if split else McapSink(f, meta, poses_every=args.poses_every)
        if live:
            live.start()
        try:
            st = record(session, sink, lambda: stopper.stopped, status, name=args.name,
                        duration=args.duration,
                        on_ready=None if args.quiet else lambda: print(
                            f"fleet record: recording to {args.output}"
                            f"{' (split)' if split else ''}; Ctrl-C stops", file=sys.stderr,
                            flush=True))
        finally:
            if live:
                live.stop()
    where = args.output if not split else \
        f"{len(sink.files)} files {sink.files[0]} .. {sink.files[-1]}"
    print(last_line(st, where), file=sys.stderr)
    return 0


def last_line(st: RecorderStats, where: str) -> str:
    """What a recorder says when it ends: counts, gaps, and the most it fell behind the
    fleet (``behind_in_last_line`` reads that back, for the bench)."""
    return (f"recorded {st.messages} messages on {len(st.per_key)} keys to {where} "
            f"({st.gaps} missing by seq; at most {st.max_behind_ns / 1e9:.1f} s behind the "
            f"fleet)")


LAST_LINE_BEHIND = re.compile(r"; at most ([0-9.]+) s behind the fleet\)$", re.M)


def behind_in_last_line(log: str) -> float | None:
    """The s behind the fleet a recorder's log says in its last line (None: no such line,
    e.g. it was killed)."""
    found = LAST_LINE_BEHIND.findall(log)
    return float(found[-1]) if found else None


def recorder_name(text: str) -> str:
    if not re.fullmatch(r"[A-Za-z0-9_-]{1,64}", text):
        raise argparse.ArgumentTypeError(f"a recorder name is 1-64 letters, digits, _ or -; "
                                         f"got {text!r}")
    return text


def byte_size(text: str) -> int:
    """``500K``, ``100M``, ``2G`` or a number of bytes (at least 64 KiB)."""
    units = {"": 1, "K": 1 << 10, "M": 1 << 20, "G": 1 << 30}
    t = text.strip().upper().removesuffix("B").removesuffix("I")
    num, unit = (t[:-1], t[-1]) if t and t[-1] in units else (t, "")
    try:
        n = int(float(num) * units[unit])
    except ValueError:
        raise argparse.ArgumentTypeError(f"a size is a number of bytes or 500K, 100M, 2G; got "
                                         f"{text!r}") from None
    if n < 64 << 10:
        raise argparse.ArgumentTypeError(f"a split size must be at least 64K, got {text!r}")
    return n

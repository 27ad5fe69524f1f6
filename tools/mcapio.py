"""Reading fleetform recordings: raw records, a decoded run, and recovery of a cut file;
and the MCAP writer every fleetform recording is written with (``mcap_writer``)."""

from __future__ import annotations

import argparse
import io
import os
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO, TypeVar

import mcap.writer
import zstandard
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Statistics
from mcap.stream_reader import CRCValidationError, StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

from fleetform.bus import keys
from fleetform.bus.messages import (
    Command,
    CommandBatch,
    DecodeError,
    Faults,
    Formation,
    Reference,
    Sensor,
    SensorBatch,
    SimStatus,
    State,
    Topology,
    config_kind_of_key,
    decode,
)

# metadata of a later part of a split recording (tools.recorder.SplitSink): its messages
# logged before this log time (ns) are configuration repeated from the parts before it
REPEATS_UNTIL = "config_repeats_until"

# zstd level of every chunk fleetform writes. Measured on a recording of the ring at N = 100
# (1 MiB chunks of fleet JSON): level 1 compresses 2.5 times faster than zstandard's default,
# level 3 (2.0 against 5.5 ms per MiB), and the file is no larger (5.3 against 4.9 times
# smaller than the raw chunks). The recorder shares the fleet's cores (docs/architecture.md,
# "Recording").
ZSTD_LEVEL = 1


class _LevelledZstd:
    """The ``zstandard`` that mcap's writer sees: ``compress`` at ZSTD_LEVEL, the rest the
    real module. mcap's Python ``Writer`` compresses each chunk with
    ``zstandard.compress(data)``, at zstandard's default level, and has no setting for it;
    tests/tools/test_mcapio.py fails if a later mcap stops compressing through it."""

    def __init__(self, level: int) -> None:
        self.level = level

    def compress(self, data: bytes) -> bytes:
        # a compressor per chunk (one chunk is about a MiB): it costs nothing measurable and
        # is safe from any thread, where one shared ZstdCompressor is not
        return zstandard.ZstdCompressor(level=self.level).compress(data)

    def __getattr__(self, name: str):
        return getattr(zstandard, name)


def mcap_writer(stream: BinaryIO, chunk_size: int = 1 << 20) -> Writer:
    """An MCAP writer of zstd chunks at ZSTD_LEVEL (every fleetform recording uses one)."""
    if not isinstance(mcap.writer.zstandard, _LevelledZstd):
        mcap.writer.zstandard = _LevelledZstd(ZSTD_LEVEL)
    return Writer(stream, chunk_size=chunk_size, compression=CompressionType.ZSTD)


MCAP_MAGIC = b"\x89MCAP0\r\n"  # the first (and last) bytes of every MCAP file


def split_name(path: str, index: int) -> str:
    """``run.mcap`` -> ``run_0.mcap``, ``run_1.mcap``, ... (as rosbag2 numbers its files)."""
    stem, dot, ext = path.rpartition(".")
    return f"{stem}_{index}.{ext}" if dot and "/" not in ext else f"{path}_{index}"


def check_output(path: str, split: bool = False, overwrite: bool = False) -> None:
    """Refuse in one line (ValueError) a recording that cannot be written there, or one that
    would replace an existing file without ``overwrite`` (``ros2 bag record`` refuses an
    existing output too)."""
    folder = Path(path).absolute().parent
    if not folder.is_dir():
        raise ValueError(f"{path}: no directory {folder} to write it in")
    first = split_name(path, 0) if split else path
    if not overwrite and Path(first).exists():
        raise ValueError(f"{first} exists: pick another name, or pass --overwrite to "
                         "replace it")


class RecordingError(ValueError):
    """A file that is not a readable MCAP recording; one-line reason."""

    @classmethod
    def unreadable(cls, path: str | Path, exc: Exception) -> RecordingError:
        """The one line for a file that cannot be opened or is not a complete MCAP (an
        OSError raised by ``open`` names why it cannot be opened; one raised while reading,
        such as a seek before the start of a file too short for an MCAP's footer, does not)."""
        if isinstance(exc, FileNotFoundError | PermissionError | IsADirectoryError):
            return cls(f"cannot open {path}: {exc.strerror}")
        try:
            with open(path, "rb") as f:
                start = f.read(len(MCAP_MAGIC))
        except OSError as err:
            return cls(f"cannot open {path}: {err.strerror}")
        if start != MCAP_MAGIC:  # not a recording at all: recover could not help
            return cls(f"{path} is not an MCAP file (it does not begin as one)")
        why = "too short for its footer" if isinstance(exc, OSError) else str(exc)
        return cls(f"{path} is not a complete MCAP file ({why}); try 'fleet mcap recover'")


@dataclass
class Record:
    topic: str
    log_time: int
    publish_time: int
    sequence: int
    data: bytes


@dataclass
class Damage:
    """A chunk of a recording that cannot be read as written: its CRC does not match, or
    it does not decompress. Times are the chunk's message log times, ns."""

    index: int  # the chunk's place in the file, from 1
    start: int
    end: int
    reason: str
    messages: int = 0  # messages it held (from its message indexes), when known

    def describe(self, t0: int) -> str:
        return (f"chunk {self.index} (messages logged {(self.start - t0) / 1e9:.1f}-"
                f"{(self.end - t0) / 1e9:.1f} s into the recording) is damaged: {self.reason}")


def _chunk_damage(chunk, index: int) -> Damage | None:
    """None if the chunk decompresses and matches its CRC."""
    try:
        breakup_chunk(chunk, validate_crc=True)
    except CRCValidationError:
        return Damage(index, chunk.message_start_time, chunk.message_end_time,
                      "its CRC does not match its content")
    except Exception as exc:  # noqa: BLE001 - zstd/lz4 raise their own types
        return Damage(index, chunk.message_start_time, chunk.message_end_time,
                      f"it does not decompress ({str(exc).splitlines()[0][:60]})")
    return None


def check(path: str | Path) -> list[Damage]:
    """Every damaged chunk of an indexed recording (each chunk read and CRC-checked once).
    RecordingError if the file cannot be opened or is not a complete MCAP file."""
    try:
        f = open(path, "rb")  # noqa: SIM115 - closed below
    except OSError as exc:
        raise RecordingError.unreadable(path, exc) from None
    out: list[Damage] = []
    with f:
        try:
            summary = make_reader(f).get_summary()
        except (McapError, ValueError, EOFError, OSError) as exc:
            raise RecordingError.unreadable(path, exc) from None
        if summary is None:
            raise RecordingError(f"{path} has no summary (cut by a crash?); try 'fleet mcap "
                                 "recover'")
        for k, ci in enumerate(sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset),
                               start=1):
            f.seek(ci.chunk_start_offset)
            raw = f.read(ci.chunk_length)
            try:
                chunk = next(iter(StreamReader(io.BytesIO(raw), skip_magic=True,
                                               emit_chunks=True).records))
            except Exception as exc:  # noqa: BLE001 - a damaged record header
                out.append(Damage(k, ci.message_start_time, ci.message_end_time,
                                  f"its record is unreadable ({exc})"))
                continue
            dmg = _chunk_damage(chunk, k)
            if dmg is not None:
                out.append(dmg)
        return out


def records(path: str | Path, checked: bool = True, file_order: bool = False
            ) -> Iterator[Record]:
    """Every message of an indexed recording, in log-time order. Every chunk's CRC is checked
    as it is read: a damaged file stops the read in one line naming its first bad chunk, not
    read as if nothing happened (so a caller that acts on each record should collect them
    first, as every reader here does). ``checked=False`` skips the CRCs, for a file just
    checked. ``file_order``: as written instead, which for the recorder's files is log-time
    order too (it stamps each message as it writes it), without the mcap library's merge
    (a third of reading a large file)."""
    try:
        f = open(path, "rb")  # noqa: SIM115 - closed below
    except OSError as exc:
        raise RecordingError.unreadable(path, exc) from None
    with f:
        try:
            # One pass: the reader decompresses each chunk once and checks its CRC then
            # (a separate check() pass first cost a fifth of reading a large file).
            reader = make_reader(f, validate_crcs=checked)
            for _schema, channel, msg in reader.iter_messages(log_time_order=not file_order):
                yield Record(channel.topic, msg.log_time, msg.publish_time, msg.sequence,
                             bytes(msg.data))
        except Exception as exc:  # noqa: BLE001 - zstd/lz4 raise their own types on a bad chunk
            if checked:
                _refuse_damaged(path)
            if isinstance(exc, (McapError, ValueError, EOFError, OSError)):
                raise RecordingError.unreadable(path, exc) from None
            raise


def _refuse_damaged(path: str | Path) -> None:
    """Raise the one-line refusal naming the first damaged chunk, if ``check`` finds one."""
    damage = check(path)
    if not damage:
        return
    try:
        t0 = first_log_time(path)
    except RecordingError:  # no summary to read it from: time from the damage
        t0 = damage[0].start
    more = f" (and {len(damage) - 1} more)" if len(damage) > 1 else ""
    raise RecordingError(f"{path}: {damage[0].describe(t0)}{more}; 'fleet mcap "
                         f"recover {path} -o FIXED.mcap' keeps every intact chunk") from None


def _statistics(path: str | Path) -> Statistics | None:
    """A recording's summary statistics (None: it has no summary that holds them)."""
    try:
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
    except (OSError, McapError, ValueError, EOFError) as exc:
        raise RecordingError.unreadable(path, exc) from None
    return summary.statistics if summary is not None else None


def first_log_time(path: str | Path) -> int:
    """The log time of a recording's first message, from its summary (0: none)."""
    stats = _statistics(path)
    return stats.message_start_time if stats else 0


def vehicle_messages(recs: Iterable[Record], what: str) -> Iterator[Sensor | Command]:
    """Every sensor (``what="sensor"``) or command (``"cmd"``) recorded, one per vehicle
    and tick, whether it crossed the wire alone (``fleet/<id>/...``) or in a host's batch
    (``fleet/<ids>/...``); in recorded order. Undecodable payloads are skipped."""
    lone, batch = (Sensor, SensorBatch) if what == "sensor" else (Command, CommandBatch)
    for r in recs:
        parts = r.topic.split("/")
        if len(parts) != 3 or parts[0] != "fleet" or parts[2] != what:
            continue
        try:
            if keys.id_part(parts[1]) is not None:
                yield decode(r.data, lone)
            else:
                b = decode(r.data, batch)
                yield from (b.sensors if what == "sensor" else b.commands)
        except DecodeError:
            continue


def metadata(path: str | Path) -> dict[str, dict[str, str]]:
    with open(path, "rb") as f:
        reader = make_reader(f)
        return {m.name: dict(m.metadata) for m in reader.iter_metadata()}


def repeats_until(path: str | Path) -> int:
    """The log time before which ``path``'s messages are repeated configuration (0: none)."""
    return int(metadata(path).get("fleetform", {}).get(REPEATS_UNTIL, 0))


@dataclass
class Run:
    """A recording decoded: states by tick, configuration messages, statuses."""

    states: dict[int, dict[int, State]] = field(default_factory=dict)
    topologies: list[Topology] = field(default_factory=list)
    formations: list[Formation] = field(default_factory=list)
    references: list[Reference] = field(default_factory=list)
    faults: list[Faults] = field(default_factory=list)
    statuses: list[SimStatus] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)
    undecodable: dict[str, int] = field(default_factory=dict)
    # states heard on a key that is not their agent's (fleet/1/state holding agent 0's):
    # nobody's, as the agents and viewers treat them; not used
    foreign: dict[str, int] = field(default_factory=dict)

    @property
    def ids(self) -> list[int]:
        return sorted({i for row in self.states.values() for i in row})


def message_count(path: str | Path) -> int:
    """How many messages a recording holds, from its summary (0: no summary says)."""
    stats = _statistics(path)
    return stats.message_count if stats else 0


PROGRESS_EVERY = 5000  # records between two calls of load_run's progress


T = TypeVar("T")


class _NotInLogOrderError(Exception):
    """A recording whose file order is not its log-time order (merged or rewritten)."""


def _rising(recs: Iterable[Record]) -> Iterator[Record]:
    last = 0
    for r in recs:
        if r.log_time < last:
            raise _NotInLogOrderError
        last = r.log_time
        yield r


def read_in_log_order(path: str | Path, consume: Callable[[Iterable[Record]], T]) -> T:
    """``consume`` (which must only collect) of a recording's records in log-time order.
    Read in file order: the recorder's files are in log-time order as written, and the mcap
    library's merge is a third of a read. A file that goes back in log time somewhere (a
    merged one) is consumed again from a log-time read, so the result is that of a log-time
    read either way."""
    try:
        return consume(_rising(records(path, file_order=True)))
    except _NotInLogOrderError:
        return consume(records(path))


def load_run(path: str | Path, progress: Callable[[int], None] | None = None) -> Run:
    """The states, configuration and statuses of a recording, decoded; ``progress(k)`` is
    told every ``PROGRESS_EVERY`` records how many were read."""
    return read_in_log_order(path, lambda recs: _load_run(recs, progress))


def _load_run(recs: Iterable[Record], progress: Callable[[int], None] | None) -> Run:
    run = Run()
    seen_versions: set[tuple[str, int]] = set()
    for k, r in enumerate(recs):
        if progress is not None and not k % PROGRESS_EVERY:
            progress(k)
        run.counts[r.topic] = run.counts.get(r.topic, 0) + 1
        try:
            if r.topic.endswith("/state"):
                st = decode(r.data, State)
                if keys.is_own_state_key(r.topic, st.id):
                    run.states.setdefault(st.tick, {})[st.id] = st
                else:
                    run.foreign[r.topic] = run.foreign.get(r.topic, 0) + 1
            elif (kind := config_kind_of_key(r.topic)) is not None:
                m = decode(r.data, kind.type)
                if (r.topic, m.version) not in seen_versions:  # republished: keep one
                    seen_versions.add((r.topic, m.version))
                    getattr(run, kind.plural).append(m)
            elif r.topic == "sim/status":
                run.statuses.append(decode(r.data, SimStatus))
        except DecodeError:
            run.undecodable[r.topic] = run.undecodable.get(r.topic, 0) + 1
    return run


def load_run_shown(path: str | Path, console: Console | None = None,
                   show_from: int = 100_000) -> Run:
    """``load_run`` with a progress bar on ``console`` (default stderr) while it reads, when
    that is a terminal and the recording holds at least ``show_from`` messages (a minute of
    a hundred agents is over a million, tens of seconds to read)."""
    console = console if console is not None else Console(stderr=True)
    total = message_count(path)
    if not console.is_terminal or total < show_from:
        return load_run(path)
    with Progress(TextColumn(f"[bold]reading[/] {Path(path).name}"), BarColumn(),
                  TextColumn("{task.completed:,} / {task.total:,} messages"),
                  TimeRemainingColumn(), console=console, transient=True) as prog:
        task = prog.add_task("read", total=total)
        run = load_run(path, lambda k: prog.update(task, completed=k))
    return run


def add_parser(sub: argparse._SubParsersAction) -> None:
    mc = sub.add_parser("mcap", help="MCAP file tools")
    mcs = mc.add_subparsers(dest="mcap_command", required=True, metavar="COMMAND")
    rv = mcs.add_parser("recover", help="rewrite a recording cut by a crash",
                        description="Rewrite a recording cut by a crash (kill -9) into a valid "
                                    "indexed MCAP file, keeping every complete chunk.")
    rv.add_argument("file", metavar="BROKEN.mcap")
    rv.add_argument("-o", "--output", required=True, metavar="FIXED.mcap")
    rv.set_defaults(func=run_recover)


def run_recover(args: argparse.Namespace) -> int:
    r = recover(args.file, args.output)
    print(f"recovered {r.saved} messages from {args.file} into {args.output}")
    if r.damaged:
        t0 = min(d.start for d in r.damaged)
        print(f"skipped {len(r.damaged)} damaged chunk(s) holding {r.lost} messages: "
              + "; ".join(f"chunk {d.index}, log times {(d.start - t0) / 1e9:+.1f} to "
                          f"{(d.end - t0) / 1e9:+.1f} s from the first damaged one"
                          for d in r.damaged))
    if r.torn:
        print("the file ended in a cut record (written by a process that was killed)")
    return 0


@dataclass
class Recovered:
    saved: int = 0
    damaged: list[Damage] = field(default_factory=list)
    torn: bool = False  # the file ended in a cut record (kill -9)

    @property
    def lost(self) -> int:
        return sum(d.messages for d in self.damaged)


def recover(src: str | Path, dst: str | Path) -> Recovered:
    """Rewrite a recording cut by a crash, or with damaged chunks, into a valid indexed
    file: every intact chunk kept, every damaged one skipped (and counted). ``dst`` is
    written whole or not at all (a .part file renamed at the end), and never over ``src``:
    opening it for writing would empty the recording being rescued."""
    dst = Path(dst)
    if dst.exists() and Path(src).exists() and os.path.samefile(src, dst):
        raise RecordingError(f"-o {dst} is {src} itself: write the recovered copy to another "
                             "file (the original is what is being rescued)")
    part = dst.with_name(dst.name + ".part")
    try:
        out = _recover_into(src, part)
        os.replace(part, dst)
    finally:
        part.unlink(missing_ok=True)
    return out


def _recover_into(src: str | Path, dst: Path) -> Recovered:
    out = Recovered()
    with open(src, "rb") as fin, open(dst, "wb") as fout:
        w = mcap_writer(fout)
        started = False
        schema_map: dict[int, int] = {}
        channel_map: dict[int, int] = {}
        chunks = 0
        last_bad: Damage | None = None

        def take(rec) -> None:
            nonlocal started
            kind = type(rec).__name__
            if kind == "Header":
                w.start(profile=rec.profile, library=rec.library)
                started = True
            elif not started:
                return
            elif kind == "Schema":
                if rec.id not in schema_map:
                    schema_map[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
            elif kind == "Channel":
                if rec.id not in channel_map:
                    channel_map[rec.id] = w.register_channel(
                        rec.topic, rec.message_encoding, schema_map.get(rec.schema_id, 0),
                        dict(rec.metadata))
            elif kind == "Message":
                if rec.channel_id in channel_map:
                    w.add_message(channel_map[rec.channel_id], rec.log_time, rec.data,
                                  rec.publish_time, rec.sequence)
                    out.saved += 1
            elif kind == "Metadata":
                w.add_metadata(rec.name, dict(rec.metadata))

        try:
            for rec in StreamReader(fin, skip_magic=False, emit_chunks=True).records:
                kind = type(rec).__name__
                if kind == "Chunk":
                    chunks += 1
                    last_bad = _chunk_damage(rec, chunks)
                    if last_bad is not None:
                        out.damaged.append(last_bad)
                        continue
                    for inner in breakup_chunk(rec, validate_crc=True):
                        take(inner)
                elif kind == "MessageIndex":
                    if last_bad is not None:  # the damaged chunk's index: what it held
                        last_bad.messages += len(rec.records)
                else:
                    last_bad = None
                    take(rec)
        except Exception:  # noqa: BLE001 - a cut file ends in a torn record, whatever kind
            out.torn = True
        if not started:
            raise RecordingError(f"{src} has no MCAP header: nothing to recover")
        w.finish()
    return out



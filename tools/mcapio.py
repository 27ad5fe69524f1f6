"""Reading fleetform recordings: raw records, a decoded run, and recovery of a cut file."""

from __future__ import annotations

import argparse
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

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


class RecordingError(ValueError):
    """A file that is not a readable MCAP recording; one-line reason."""


@dataclass
class Record:
    topic: str
    log_time: int
    publish_time: int
    sequence: int
    data: bytes


def records(path: str | Path) -> Iterator[Record]:
    """Every message of an indexed recording, in log-time order."""
    try:
        f = open(path, "rb")  # noqa: SIM115 - closed below
    except OSError as exc:
        raise RecordingError(f"cannot open {path}: {exc.strerror}") from None
    with f:
        try:
            reader = make_reader(f)
            for _schema, channel, msg in reader.iter_messages(log_time_order=True):
                yield Record(channel.topic, msg.log_time, msg.publish_time, msg.sequence,
                             bytes(msg.data))
        except (McapError, ValueError, EOFError) as exc:
            raise RecordingError(f"{path} is not a complete MCAP file ({exc}); try "
                                 "'fleet mcap recover'") from None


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
            if parts[1].isdigit():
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

    @property
    def ids(self) -> list[int]:
        return sorted({i for row in self.states.values() for i in row})


def load_run(path: str | Path) -> Run:
    run = Run()
    seen_versions: set[tuple[str, int]] = set()
    for r in records(path):
        run.counts[r.topic] = run.counts.get(r.topic, 0) + 1
        try:
            if r.topic.endswith("/state"):
                st = decode(r.data, State)
                run.states.setdefault(st.tick, {})[st.id] = st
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
    n = recover(args.file, args.output)
    print(f"recovered {n} messages from {args.file} into {args.output}")
    return 0


def recover(src: str | Path, dst: str | Path) -> int:
    """Rewrite a recording cut by a crash into a valid indexed file; messages saved."""
    saved = 0
    with open(src, "rb") as fin, open(dst, "wb") as fout:
        w = Writer(fout, compression=CompressionType.ZSTD)
        started = False
        schema_map: dict[int, int] = {}
        channel_map: dict[int, int] = {}
        try:
            for rec in StreamReader(fin, skip_magic=False).records:
                kind = type(rec).__name__
                if kind == "Header":
                    w.start(profile=rec.profile, library=rec.library)
                    started = True
                elif not started:
                    continue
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
                        saved += 1
                elif kind == "Metadata":
                    w.add_metadata(rec.name, dict(rec.metadata))
        except Exception:  # noqa: BLE001 - a cut file ends in a torn record, whatever kind
            pass
        if not started:
            raise RecordingError(f"{src} has no MCAP header: nothing to recover")
        w.finish()
    return saved

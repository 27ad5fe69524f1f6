"""Damaged recordings: every reader checks chunk CRCs and refuses a damaged file in one line
naming the chunk; recover skips the damaged chunks and keeps every intact one."""

import subprocess

import pytest
from mcap.reader import make_reader

from fleetform.bus.messages import State, encode
from fleetform.tools.harness import module_argv
from fleetform.tools.mcapio import RecordingError, check, records, recover
from fleetform.tools.recorder import McapSink


def state(i, seq, tick):
    return State(seq=seq, t=tick / 100, stamp=10**18 + tick * 10**7, id=i, tick=tick,
                 pos=(float(tick), 0.0, 1.0), vel=(0.0, 0.0, 0.0), acc=(0.0, 0.0, 0.0),
                 att=(0.0, 0.0, 0.0), topology_version=1, formation_version=2)


@pytest.fixture
def recording(tmp_path):
    """3000 states of 3 agents in small chunks (about 30)."""
    path = tmp_path / "run.mcap"
    with open(path, "wb") as f:
        sink = McapSink(f, {"scenario": "test"}, chunk_size=8 << 10)
        for tick in range(1000):
            for i in range(3):
                sink.write(f"fleet/{i}/state", encode(state(i, tick + 1, tick)),
                           10**18 + tick * 10**7)
        sink.finish()
    return path


def chunk_offsets(path):
    with open(path, "rb") as f:
        s = make_reader(f).get_summary()
    return sorted((c.chunk_start_offset, c.chunk_length) for c in s.chunk_indexes)


def damage(path, which, nbytes=10, flip=False):
    """Change bytes inside the compressed payload of chunk ``which`` (0-based)."""
    offset, length = chunk_offsets(path)[which]
    data = bytearray(path.read_bytes())
    at = offset + length // 2
    for k in range(nbytes):
        data[at + k] = (data[at + k] ^ 0x01) if flip else 0x55
    path.write_bytes(bytes(data))


def test_an_intact_recording_checks_clean(recording):
    assert check(recording) == []
    # states, and a Foxglove pose frame every POSES_EVERY (10) ticks: 0, 10, ..., 990
    assert len(list(records(recording))) == 3000 + 100


def test_an_intact_recording_is_read_in_one_pass(recording, monkeypatch):
    """The CRCs are checked as the chunks are read; the separate pass runs only to name the
    damage of a file that failed."""
    from fleetform.tools import mcapio

    def second_pass(path):
        raise AssertionError("an intact file was read twice")
    monkeypatch.setattr(mcapio, "check", second_pass)
    assert len(list(records(recording))) == 3100


@pytest.mark.parametrize("flip", [False, True], ids=["bytes overwritten", "one bit each"])
def test_a_damaged_chunk_is_named_and_refused(recording, flip):
    n_chunks = len(chunk_offsets(recording))
    bad = n_chunks * 2 // 5  # 40 % into the file
    damage(recording, bad, nbytes=10 if not flip else 1, flip=flip)
    found = check(recording)
    assert [d.index for d in found] == [bad + 1]
    with pytest.raises(RecordingError) as exc:
        list(records(recording))
    msg = str(exc.value)
    assert f"chunk {bad + 1}" in msg and "damaged" in msg and "fleet mcap recover" in msg
    assert "\n" not in msg


def test_recover_keeps_every_intact_chunk(recording, tmp_path):
    offsets = chunk_offsets(recording)
    bad = len(offsets) * 2 // 5
    with open(recording, "rb") as f:
        want = [(c.topic, m.sequence) for _, c, m in make_reader(f).iter_messages()]
    damage(recording, bad)
    fixed = tmp_path / "fixed.mcap"
    r = recover(recording, fixed)
    assert len(r.damaged) == 1 and r.damaged[0].index == bad + 1 and not r.torn
    got = [(rec.topic, rec.sequence) for rec in records(fixed)]
    assert check(fixed) == []
    assert r.saved == len(got) and r.lost == len(want) - len(got) > 0
    # everything before and after the bad chunk is there, in order
    missing = [x for x in want if x not in set(got)]
    assert len(missing) == r.lost
    states_got = {(t, s) for t, s in got if t.endswith("/state")}
    assert min(s for t, s in missing if t.endswith("/state")) > 1
    assert max(s for _, s in states_got) == 1000  # the tail survived


@pytest.mark.parametrize("command", [["report", "{f}"], ["plot", "{f}", "-o", "{out}"],
                                     ["replay", "{f}", "-q", "-e", "tcp/127.0.0.1:1"]])
def test_every_reader_refuses_a_damaged_file_in_one_line(recording, tmp_path, command):
    damage(recording, len(chunk_offsets(recording)) // 2)
    argv = [a.format(f=recording, out=tmp_path / "fig.png") for a in command]
    r = subprocess.run(module_argv("tools.cli", *argv), capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2, r.stderr
    assert "damaged" in r.stderr and "fleet mcap recover" in r.stderr
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("content,why", [
    (b"not a recording at all\n", "is not an MCAP file (it does not begin as one)"),
    (b"", "is not an MCAP file"),
    # the magic and nothing else: a seek before the start of the file, an OSError that
    # read "[Errno 22] Invalid argument" with no file named
    (b"\x89MCAP0\r\n", "is not a complete MCAP file (too short for its footer); try "
                        "'fleet mcap recover'"),
])
def test_a_file_that_is_no_recording_is_named_as_such(tmp_path, content, why):
    """Not an MCAP at all (recover cannot help, so it is not suggested), or an MCAP cut
    before its footer: one line naming the file, from every reader."""
    f = tmp_path / "x.mcap"
    f.write_bytes(content)
    for argv in (["report", str(f)], ["plot", str(f), "-o", str(tmp_path / "x.png")]):
        r = subprocess.run(module_argv("tools.cli", *argv), capture_output=True, text=True,
                           timeout=60)
        assert r.returncode == 2, r.stderr
        assert f"{f} {why}" in r.stderr, r.stderr
        assert "recover" in why or "recover" not in r.stderr
        assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1
    with pytest.raises(RecordingError, match="MCAP file"):
        list(records(f))


def test_fleet_mcap_recover_says_what_was_lost(recording, tmp_path):
    damage(recording, 3)
    fixed = tmp_path / "fixed.mcap"
    r = subprocess.run(module_argv("tools.cli", "mcap", "recover", str(recording), "-o",
                                   str(fixed)), capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "skipped 1 damaged chunk(s) holding" in r.stdout and "chunk 4" in r.stdout


def test_recover_never_writes_over_the_recording_it_rescues(recording, tmp_path):
    """-o naming the input (here through a symlink) opened it for writing first, emptying
    the file being rescued; a recovery that fails leaves an existing -o as it was."""
    before = recording.read_bytes()
    alias = tmp_path / "alias.mcap"
    alias.symlink_to(recording)
    for out in (recording, alias):
        with pytest.raises(RecordingError, match="itself: write the recovered copy"):
            recover(recording, out)
    assert recording.read_bytes() == before
    empty, kept = tmp_path / "empty.mcap", tmp_path / "kept.mcap"
    empty.write_bytes(b"")
    kept.write_bytes(b"an earlier recovery")
    with pytest.raises(RecordingError, match="no MCAP header"):
        recover(empty, kept)
    assert kept.read_bytes() == b"an earlier recovery"
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.endswith(".part")) == []


def chunks_of(path):
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader
    with open(path, "rb") as f:
        return [r for r in StreamReader(f, emit_chunks=True).records
                if isinstance(r, Chunk)]


def test_recordings_are_written_at_the_fleets_zstd_level(recording, tmp_path):
    """Each chunk is exactly what zstd at ZSTD_LEVEL makes of its contents (the recorder's
    and recover's): mcap's writer would use zstandard's default level, 3, on its own."""
    import zstandard

    from fleetform.tools.mcapio import ZSTD_LEVEL
    fixed = tmp_path / "fixed.mcap"
    recover(recording, fixed)
    differs = 0
    for path in (recording, fixed):
        chunks = chunks_of(path)
        assert chunks and all(c.compression == "zstd" for c in chunks)
        for c in chunks:
            raw = zstandard.ZstdDecompressor().decompress(c.data,
                                                           max_output_size=c.uncompressed_size)
            assert c.data == zstandard.ZstdCompressor(level=ZSTD_LEVEL).compress(raw)
            differs += c.data != zstandard.compress(raw)
    assert differs  # the check can tell the levels apart on these chunks


def test_a_recorded_state_on_another_agents_key_is_not_used(tmp_path):
    """fleet report / plot read a recording as the agents read the bus: agent 0's state
    recorded on fleet/1/state (a peer's forgery, kept as it came) is counted, not used."""
    from fleetform.tools.mcapio import load_run
    from fleetform.tools.report import report

    path = tmp_path / "run.mcap"
    with open(path, "wb") as f:
        sink = McapSink(f, {"scenario": "test"})
        for tick in range(50):
            for i in range(3):
                sink.write(f"fleet/{i}/state", encode(state(i, tick + 1, tick)),
                           10**18 + tick * 10**7)
        forged = state(0, 10**6, 10)
        forged.pos = (99.0, 99.0, 99.0)
        sink.write("fleet/1/state", encode(forged), 10**18 + 10 * 10**7 + 1)
        sink.finish()
    run = load_run(path)
    assert run.states[10][0].pos == (10.0, 0.0, 1.0)  # its own
    assert run.foreign == {"fleet/1/state": 1}
    assert report(str(path))["foreign_states"] == {"fleet/1/state": 1}


def test_reading_a_run_tells_its_progress_and_shows_a_bar_on_a_terminal(recording):
    """3100 records (3000 states, a pose frame every 10th tick): progress at 0, 5000 would
    be past the end, so one call; a terminal
    gets a 'reading' bar when the file is large enough (here: from 1000 messages), a pipe
    none, and the run read is the same either way."""
    import io

    from rich.console import Console

    from fleetform.tools import mcapio
    seen = []
    plain = mcapio.load_run(recording, seen.append)
    assert seen == [0] and mcapio.message_count(recording) == 3100
    term = io.StringIO()
    shown = mcapio.load_run_shown(recording, Console(file=term, force_terminal=True),
                                  show_from=1000)
    assert "reading" in term.getvalue() and "run.mcap" in term.getvalue()
    pipe = io.StringIO()
    mcapio.load_run_shown(recording, Console(file=pipe, force_terminal=False), show_from=1000)
    assert pipe.getvalue() == ""
    assert shown.counts == plain.counts
    assert plain.counts == {**{f"fleet/{i}/state": 1000 for i in range(3)},
                            "fleet/foxglove/poses": 100}
    assert sorted(shown.states) == sorted(plain.states) == list(range(1000))


def test_a_run_is_read_once_in_file_order_when_that_is_log_order(recording, monkeypatch):
    """The recorder's files are in log-time order as written: one pass, without the mcap
    library's merge, giving what a log-time read gives."""
    from fleetform.tools import mcapio

    calls = []
    real = mcapio.records

    def counted(path, checked=True, file_order=False):
        calls.append(file_order)
        return real(path, checked, file_order)

    monkeypatch.setattr(mcapio, "records", counted)
    run = mcapio.load_run(recording)
    assert calls == [True]
    ordered = mcapio._load_run(real(recording), None)
    assert run.states == ordered.states and run.counts == ordered.counts


def test_a_file_out_of_log_order_is_read_in_log_order(tmp_path):
    """Written out of order (as a merge could): the state recorded last in log time wins, as
    in a log-time read, although the file holds it first."""
    from fleetform.tools.mcapio import load_run

    path = tmp_path / "run.mcap"
    later, earlier = state(0, 2, 5), state(0, 1, 5)
    later.pos = (7.0, 7.0, 1.0)
    with open(path, "wb") as f:
        sink = McapSink(f, {"scenario": "test"})
        sink.write("fleet/0/state", encode(later), 10**18 + 2)
        sink.write("fleet/0/state", encode(earlier), 10**18 + 1)
        sink.finish()
    assert load_run(path).states[5][0].pos == (7.0, 7.0, 1.0)

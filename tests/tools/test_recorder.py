"""The MCAP side of the recorder and recovery, on synthetic messages (no Zenoh but for a
session-local one in the loop test)."""

import io
import json

from mcap.reader import make_reader

from fleetform.bus.messages import State, encode
from fleetform.tools.mcapio import recover
from fleetform.tools.recorder import McapSink


def state(i, seq, tick):
    return State(seq=seq, t=tick / 100, stamp=1_700_000_000_000_000_000 + tick, id=i, tick=tick,
                 pos=(float(i), 0.5, 1.0), vel=(0.0, 0.0, 0.0), acc=(0.0, 0.0, 0.0),
                 att=(0.0, 0.1, 0.0), topology_version=1, formation_version=2)


def test_channels_schemas_times_and_bytes():
    buf = io.BytesIO()
    sink = McapSink(buf, {"command_line": "test"})
    sent = []
    for tick in range(5):
        for i in range(2):
            b = encode(state(i, tick + 1, tick))
            sent.append((f"fleet/{i}/state", b))
            sink.write(f"fleet/{i}/state", b, log_time=10**18 + tick)
    sink.write("fleet/3/state", b"{not json", log_time=10**18 + 9)
    sink.finish()
    buf.seek(0)
    r = make_reader(buf)
    got = [(c.topic, bytes(m.data), m.publish_time, m.sequence, s) for s, c, m in
           r.iter_messages(log_time_order=True)]
    raw = [(t, d) for t, d, *_ in got if not t.startswith("fleet/foxglove")]
    assert raw[:10] == sent and raw[10] == ("fleet/3/state", b"{not json")
    for topic, data, pub, seq, schema in got:
        if topic.startswith("fleet/foxglove"):
            assert schema.name == "foxglove.PosesInFrame"
            assert len(json.loads(data)["poses"]) == 2
            continue
        assert schema.encoding == "jsonschema"
        assert json.loads(schema.data)["type"] == "object"
        if data != b"{not json":
            msg = json.loads(data)
            assert pub == msg["stamp"] and seq == msg["seq"]
    summary = r.get_summary()
    topics = {c.topic for c in summary.channels.values()}
    assert {"fleet/0/state", "fleet/1/state", "fleet/foxglove/poses"} <= topics
    assert {m.name for m in r.iter_metadata()} == {"fleetform"}


def pose_frames(buf):
    buf.seek(0)
    return [json.loads(m.data) for _, c, m in make_reader(buf).iter_messages(
        topics=["fleet/foxglove/poses"], log_time_order=True)]


def test_poses_are_a_frame_of_every_agent_every_poses_every_ticks():
    """The poses channel holds one frame per POSES_EVERY-th tick (by tick: the same in every
    lockstep run), each with every agent's pose of that tick; --poses-every 1 is every tick."""
    def run(**kw):
        buf = io.BytesIO()
        sink = McapSink(buf, {}, **kw)
        for tick in range(35):
            for i in range(3):
                s = state(i, tick + 1, tick)
                s.pos = (float(i), float(tick), 1.0)
                sink.write(f"fleet/{i}/state", encode(s), 10**18 + tick * 10**7 + i)
        sink.finish()
        return pose_frames(buf)
    frames = run()  # default: every 10th tick, written once the next tick begins
    assert [f["poses"][0]["position"]["y"] for f in frames] == [0.0, 10.0, 20.0, 30.0]
    assert all([p["position"]["x"] for p in f["poses"]] == [0.0, 1.0, 2.0] for f in frames)
    assert [f["timestamp"]["nsec"] for f in frames] == [0, 100_000_000, 200_000_000,
                                                       300_000_000]
    assert len(run(poses_every=1)) == 34  # every tick but the last (no later tick began)
    assert len(run(poses_every=7)) == 5  # ticks 0, 7, 14, 21, 28


def test_gaps_are_counted():
    sink = McapSink(io.BytesIO(), {})
    for seq in (1, 2, 5, 6):
        sink.write("fleet/0/state", encode(state(0, seq, seq)), 10**18 + seq)
    assert sink.stats.gaps == 2 and sink.stats.messages == 4


def test_tokens_that_come_and_go_are_no_gaps():
    """Each token's key numbers its own changes: two agents' tokens going and coming back
    in turn are 0 messages missing (one count for all keys read as 2 missing per key)."""
    from fleetform.tools.recorder import TokenChanges

    sink, changes = McapSink(io.BytesIO(), {}), TokenChanges()
    for k, (i, alive) in enumerate([(0, True), (1, True), (0, False), (1, False), (0, True),
                                    (1, True)]):
        key = f"fleet/alive/agent/{i}"
        sink.write(key, encode(changes.change(key, alive, 10**18 + k)), 10**18 + k)
    assert sink.stats.messages == 6 and sink.stats.gaps == 0


def test_recover_keeps_every_flushed_message(tmp_path):
    path = tmp_path / "cut.mcap"
    with open(path, "wb") as f:
        sink = McapSink(f, {}, chunk_size=1 << 20)
        for tick in range(300):
            sink.write("fleet/0/state", encode(state(0, tick + 1, tick)), 10**18 + tick)
        sink.flush()
        flushed = f.tell()
        for tick in range(300, 400):  # in the open chunk when the writer is killed
            sink.write("fleet/0/state", encode(state(0, tick + 1, tick)), 10**18 + tick)
    data = path.read_bytes()
    cut = tmp_path / "killed.mcap"
    cut.write_bytes(data[:flushed + 100])  # a torn record after the last flush
    fixed = tmp_path / "fixed.mcap"
    n = recover(cut, fixed).saved
    with open(fixed, "rb") as f:
        seqs = [m.sequence for _, c, m in make_reader(f).iter_messages()
                if c.topic == "fleet/0/state"]
    assert n >= 300 and seqs[:300] == list(range(1, 301))  # nothing flushed was lost


def test_memory_stays_flat_however_long_it_records(tmp_path):
    import tracemalloc

    payloads = [encode(state(i, 1, 1)) for i in range(50)]
    with open(tmp_path / "long.mcap", "wb") as f:
        sink = McapSink(f, {})
        tracemalloc.start()
        for k in range(150_000):
            sink.write(f"fleet/{k % 50}/state", payloads[k % 50], 10**18 + k)
            if k == 50_000:
                early = tracemalloc.get_traced_memory()[0]
            if k % 20_000 == 0:
                sink.flush()
        late = tracemalloc.get_traced_memory()[0]
        tracemalloc.stop()
        sink.finish()
    assert late - early < 1_000_000  # 100k more messages, under 1 MB more (chunk indexes)


def views(ticks, n=3):
    from tests.tools.test_dash import HLINE, L1
    yield "fleet/topology", encode(L1)
    yield "fleet/formation", encode(HLINE)
    for tick in ticks:
        for i in range(n):
            yield f"fleet/{i}/view", encode(state(i, tick + 1, tick))


def test_the_scene_is_recorded_next_to_the_poses_in_foxglove_s_schema():
    from mcap_protobuf.decoder import DecoderFactory

    buf = io.BytesIO()
    sink = McapSink(buf, {})
    for k, (key, data) in enumerate(views(range(0, 50, 10))):
        sink.write(key, data, 10**18 + k)
    sink.finish()
    buf.seek(0)
    r = make_reader(buf, decoder_factories=[DecoderFactory()])
    scenes = [(s, dec) for s, _c, _m, dec in
              r.iter_decoded_messages(topics=["fleet/foxglove/scene"])]
    assert len(scenes) == 4  # rounds 0..30, each drawn when the next began
    schema, msg = scenes[-1]
    assert schema.name == "foxglove.SceneUpdate" and schema.encoding == "protobuf"
    ids = {e.id for e in msg.entities}
    assert {"vehicle/0", "vehicle/1", "vehicle/2", "links", "info"} <= ids
    v1 = next(e for e in msg.entities if e.id == "vehicle/1").cubes[0].pose.position
    assert (v1.x, v1.y, v1.z) == (1.0, 0.5, 1.0)  # where agent 1's view put it
    buf.seek(0)
    metrics = [json.loads(m.data) for _s, c, m in make_reader(buf).iter_messages(
        topics=["fleet/foxglove/metrics"])]
    assert len(metrics) == 4 and metrics[-1]["formation"] == "hline"
    assert [ln["link"] for ln in metrics[-1]["links"]] == ["1->0", "2->1", "0->2"]


def test_a_split_recording_is_complete_files_that_add_up(tmp_path):
    from fleetform.tools.mcapio import check, records
    from fleetform.tools.recorder import SplitSink, split_name

    sink = SplitSink(str(tmp_path / "run.mcap"), {"scenario": "t"}, 1 << 20, 64 << 10, None)
    sent = []
    for tick in range(3000):
        for i in range(3):
            key, data = f"fleet/{i}/state", encode(state(i, tick + 1, tick))
            sink.write(key, data, 10**18 + tick * 10 + i)
            sent.append((key, data))
    sink.finish()
    assert len(sink.files) >= 3 and sink.files[1] == split_name(str(tmp_path / "run.mcap"), 1)
    assert sink.files[1].endswith("run_1.mcap")
    got = []
    for f in sink.files:
        assert check(f) == []  # each a complete MCAP with its summary
        r = make_reader(open(f, "rb"))
        assert r.get_summary().statistics.message_count > 0
        got += [(x.topic, x.data) for x in records(f) if not x.topic.startswith("fleet/foxglove")]
    assert got == sent and sink.stats.messages == len(sent)


def test_split_by_duration_and_sizes_parse(tmp_path):
    import argparse

    import pytest

    from fleetform.tools.recorder import SplitSink, byte_size

    sink = SplitSink(str(tmp_path / "d.mcap"), {}, 1 << 20, None, 1.0)
    for k in range(35):  # 3.4 s of log time
        sink.write("fleet/0/state", encode(state(0, k + 1, k)), 10**18 + k * 10**8)
    sink.finish()
    assert len(sink.files) == 4
    assert byte_size("500K") == 500 << 10 and byte_size("2g") == 2 << 30
    assert byte_size("100MiB") == 100 << 20 and byte_size("70000") == 70000
    for bad in ("abc", "10", "1K"):
        with pytest.raises(argparse.ArgumentTypeError):
            byte_size(bad)


def test_each_later_part_begins_with_the_configuration_received_before_it(tmp_path):
    from fleetform.scenarios.scenario import load, timeline
    from fleetform.tools.mcapio import check, load_run, records, repeats_until
    from fleetform.tools.recorder import SplitSink
    from fleetform.tools.replay import select_records

    msgs = timeline(load("paper"), 3)  # the paper's graphs, formations and references
    sink = SplitSink(str(tmp_path / "run.mcap"), {}, 1 << 20, None, 1.0)
    sent = []
    log_time = 10**18
    for m in msgs:
        key, data = f"fleet/{type(m).__name__.lower()}", encode(m)
        sink.write(key, data, log_time)
        sent.append((key, data))
        log_time += 1000
    sink.write("fleet/topology", b"{not a topology", log_time)  # recorded, never repeated
    sent.append(("fleet/topology", b"{not a topology"))
    for k in range(25):  # 2.4 s of states: three files
        key, data = "fleet/0/state", encode(state(0, k + 1, k))
        log_time = 10**18 + 10**6 + k * 10**8
        sink.write(key, data, log_time)
        sent.append((key, data))
    sink.write("fleet/formation", encode(msgs[1]), log_time + 1)  # republished: once
    sent.append(("fleet/formation", encode(msgs[1])))
    sink.finish()
    assert len(sink.files) == 3
    assert sink.stats.messages == len(sent) and sink.stats.per_key["fleet/topology"] == 4
    whole = load_run(sink.files[0])
    for f in sink.files:
        assert check(f) == []
    for f in sink.files[1:]:
        until = repeats_until(f)
        recs = [r for r in records(f) if not r.topic.startswith("fleet/foxglove")]
        repeated = [(r.topic, r.data) for r in recs if r.log_time < until]
        # every configuration message decoded before the part began, each once, in order
        assert repeated == sent[:len(msgs)]
        assert all(r.log_time >= until for r in recs[len(repeated):])
        alone = load_run(f)  # a later part alone knows the graphs and formations in force
        assert alone.topologies == whole.topologies and len(alone.topologies) == 3
        assert alone.formations == whole.formations and alone.references == whole.references
    assert repeats_until(sink.files[0]) == 0
    # played in order, the parts give what was received, each message once
    joined = [(r.topic, r.data) for r in select_records(sink.files, None, 0.0)]
    assert joined == sent
    # a later part played alone begins with the configuration
    alone = select_records(sink.files[2], None, 0.0)
    assert [(r.topic, r.data) for r in alone[:len(msgs)]] == sent[:len(msgs)]


def test_parts_replay_in_recorded_order_whatever_the_order_given(tmp_path):
    """A shell sorts run_10.mcap before run_2.mcap: the parts still play as recorded."""
    import pytest

    from fleetform.tools.mcapio import RecordingError
    from fleetform.tools.recorder import SplitSink
    from fleetform.tools.replay import select_records

    sink = SplitSink(str(tmp_path / "run.mcap"), {}, 1 << 20, None, 1.0)
    sent = []
    for k in range(120):  # 11.9 s of log time: 12 files
        data = encode(state(0, k + 1, k))
        sink.write("fleet/0/state", data, 10**18 + k * 10**8)
        sent.append(data)
    sink.finish()
    assert len(sink.files) == 12
    shell_order = sorted(sink.files)  # ..._0, _1, _10, _11, _2, ...
    assert shell_order != sink.files
    assert [r.data for r in select_records(shell_order, None, 0.0)] == sent
    # two files that overlap in time are not parts of one recording
    other = SplitSink(str(tmp_path / "other.mcap"), {}, 1 << 20, None, None)
    other.write("fleet/0/state", sent[0], 10**18 + 5 * 10**8)
    other.finish()
    with pytest.raises(ValueError, match="starts before"):
        select_records([sink.files[0], other.files[0]], None, 0.0)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file")
    with pytest.raises(RecordingError, match="bad.mcap"):
        select_records([sink.files[0], str(bad)], None, 0.0)


def record_states(sink: McapSink, n: int) -> None:
    """``record`` into ``sink`` of ``n`` states of agent 0, put on a session-local Zenoh
    session once the recorder is ready (10 s at most)."""
    import time

    import zenoh

    from fleetform.bus.session import make_config
    from fleetform.tools import recorder

    with zenoh.open(make_config(connect=[], listen=[])) as session:
        pub = session.declare_publisher("fleet/0/state")

        def publish() -> None:
            for tick in range(n):
                pub.put(encode(state(0, tick + 1, tick)))
        deadline = time.monotonic() + 10
        recorder.record(session, sink, lambda: sink.stats.messages >= n or
                        time.monotonic() > deadline, on_ready=publish)


def test_the_loop_gives_way_every_few_messages(monkeypatch):
    """Niceness sets the recorder's share of a CPU, not how long it keeps one: it yields
    the CPU every YIELD_EVERY messages it writes (a session-local Zenoh session, 40 states)."""
    from fleetform.tools import recorder

    yields: list[int] = []
    monkeypatch.setattr(recorder.os, "sched_yield", lambda: yields.append(1))
    sink = McapSink(io.BytesIO(), {"command_line": "test"})
    record_states(sink, 40)
    states = sink.stats.per_key.get("fleet/0/state", 0)
    assert states == 40
    assert len(yields) >= states // recorder.YIELD_EVERY


def test_how_far_behind_the_fleet_is_a_backlog_not_a_clock_offset():
    """Behind = a message's delay (taken minus stamped) above the least delay seen on its
    key: a publisher whose clock is 40 s off (another machine) is not behind; a recorder
    that takes each message later than the one before is, by how much later."""
    sink = McapSink(io.BytesIO(), {})
    base = 1_700_000_000_000_000_000
    for tick in range(5):  # agent 0: stamped 40 s ahead of the recorder's clock, no backlog
        st = state(0, tick + 1, tick)
        st.stamp = base + tick * 10**7 + 40 * 10**9
        sink.write("fleet/0/state", encode(st), base + tick * 10**7 + 10**6)
    assert sink.stats.max_behind_ns == 0
    for tick in range(5):  # agent 1: each taken 0.5 s later than the one before
        st = state(1, tick + 1, tick)
        st.stamp = base + tick * 10**7
        sink.write("fleet/1/state", encode(st), st.stamp + 10**6 + tick * 500_000_000)
    assert sink.stats.max_behind_ns == sink.stats.behind_ns == 4 * 500_000_000
    sink.write("fleet/2/state", b"{not json", base + 10**12)  # no stamp of its own
    assert sink.stats.max_behind_ns == 2 * 10**9 and sink.stats.behind_ns == 2 * 10**9


def test_a_recorder_behind_the_fleet_says_so():
    from fleetform.tools.recorder import BEHIND_WARN, RecorderStats, behind_warning
    st = RecorderStats(max_behind_ns=int((BEHIND_WARN - 0.1) * 1e9))
    assert behind_warning(st) == ""
    st.max_behind_ns = int(6.4e9)
    line = behind_warning(st)
    assert "6.4 s behind the fleet" in line and "ticks come late" in line


def test_token_changes_during_the_last_drain_and_its_own_token_are_recorded():
    """A token that goes after the stop request (a fleet stopping while the recorder still
    drains) is recorded going, and the recorder's own token ends the file gone: before,
    changes were taken only in the main loop, and a lockstep run of 100 agents, which
    stopped during the recorder's backlog, had no deletion at all."""
    import time

    import zenoh

    from fleetform.bus.messages import Liveliness, decode
    from fleetform.bus.session import make_config
    from fleetform.tools import recorder

    buf = io.BytesIO()
    sink = McapSink(buf, {"command_line": "test"})
    stop = []
    key = "fleet/alive/agent/7"
    with zenoh.open(make_config(connect=[], listen=[])) as session:
        token = session.liveliness().declare_token(key)

        def should_stop() -> bool:
            if not stop and sink.stats.per_key.get(key):
                stop.append(time.monotonic())
                token.undeclare()  # goes only after the stop was asked for
            return bool(stop) or time.monotonic() > deadline
        deadline = time.monotonic() + 10
        recorder.record(session, sink, should_stop, name="probe")
    buf.seek(0)
    changes = [(c.topic, decode(m.data, Liveliness).alive)
               for _, c, m in make_reader(buf).iter_messages(log_time_order=True)
               if c.topic.startswith("fleet/alive/")]
    assert (key, True) in changes and (key, False) in changes
    assert changes[-1] == ("fleet/alive/recorder/probe", False)
    assert sink.stats.gaps == 0


def test_log_clock_starts_on_the_wall_clock_and_never_goes_back():
    from fleetform.tools.recorder import LogClock
    wall = iter([5_000, 1_000])  # read once; a later step back is never seen
    mono = iter([100, 100, 150, 900])
    clock = LogClock(lambda: next(wall), lambda: next(mono))
    assert [clock(), clock(), clock()] == [5_000, 5_050, 5_800]


def test_log_times_rise_while_the_wall_clock_steps_back(monkeypatch):
    """Log times come from the recorder's LogClock: a wall clock stepped back while it
    records (here by a millisecond at every reading) leaves the file in log-time order, as
    readers expect (before, each log time was the wall clock's, and the file went back)."""
    from fleetform.tools import recorder

    falling = iter(range(2_000_000_000_000_000_000, 0, -1_000_000))
    monkeypatch.setattr(recorder.time, "time_ns", lambda: next(falling))
    buf = io.BytesIO()
    sink = McapSink(buf, {"command_line": "test"})
    record_states(sink, 40)
    assert sink.stats.per_key.get("fleet/0/state") == 40
    buf.seek(0)
    logged = [m.log_time for _, _, m in make_reader(buf).iter_messages(log_time_order=False)]
    assert len(logged) > 40 and logged == sorted(logged)

"""The MCAP side of the recorder and recovery, on synthetic messages (no Zenoh)."""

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


def test_gaps_are_counted():
    sink = McapSink(io.BytesIO(), {})
    for seq in (1, 2, 5, 6):
        sink.write("fleet/0/state", encode(state(0, seq, seq)), 10**18 + seq)
    assert sink.stats.gaps == 2 and sink.stats.messages == 4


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

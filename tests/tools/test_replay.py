"""``fleet replay``'s timing loop: recorded spacing kept (scaled by the rate), and a space
press pauses and resumes it. A fake session stands in for zenoh; bounds are lower bounds
only, which a loaded machine cannot break."""

import time

from fleetform.bus.node import Stopper
from fleetform.tools.mcapio import Record
from fleetform.tools.replay import replay, time_of

SPACING_NS = 50_000_000  # 50 ms between recorded messages


class FakeSession:
    def __init__(self) -> None:
        self.puts: list[tuple[float, str, bytes]] = []
        self.tokens: list[tuple[str, str]] = []  # ("+" declared / "-" undeclared, key)

    def declare_publisher(self, name, **_kw):
        session = self

        class Pub:
            def put(self, data):
                session.puts.append((time.monotonic(), name, data))
        return Pub()

    def liveliness(self):
        session = self

        class Liveliness:
            def declare_token(self, name):
                session.tokens.append(("+", name))

                class Token:
                    def undeclare(self):
                        session.tokens.append(("-", name))
                return Token()
        return Liveliness()


def recording(n=20):
    return [Record("fleet/0/state", 10**18 + k * SPACING_NS, 0, k + 1, b"%d" % k)
            for k in range(n)]


def test_replays_every_payload_with_its_spacing():
    s = FakeSession()
    t0 = time.monotonic()
    assert replay(s, recording(), rate=2.0, prefix="replay/", stopper=Stopper()) == 20
    assert [p[2] for p in s.puts] == [b"%d" % k for k in range(20)]
    assert {p[1] for p in s.puts} == {"replay/fleet/0/state"}
    assert time.monotonic() - t0 >= 19 * 0.025 * 0.95  # rate 2: half the recorded time


def test_token_changes_count_as_replayed():
    """The count said at the end is that of the messages announced at the start: a
    recording's token changes are replayed too (as tokens), and counted."""
    from fleetform.bus.messages import Liveliness, encode

    def change(k, alive):
        ev = Liveliness(seq=k, t=0.0, stamp=10**18, key="fleet/alive/agent/0", alive=alive)
        return Record("fleet/alive/agent/0", 10**18 + k, 0, k, encode(ev))
    s = FakeSession()
    recs = [change(1, True), *recording(3), change(2, False)]
    assert replay(s, recs, rate=100.0, prefix="", stopper=Stopper()) == len(recs) == 5
    assert s.tokens == [("+", "fleet/alive/agent/0"), ("-", "fleet/alive/agent/0")]


def test_space_pauses_and_resumes():
    s = FakeSession()
    pressed: list[float] = []

    def poll_key():
        # press space once the 6th message is out, and again 0.6 s later
        if len(s.puts) >= 6 and not pressed:
            pressed.append(time.monotonic())
            return " "
        if len(pressed) == 1 and time.monotonic() - pressed[0] >= 0.6:
            pressed.append(time.monotonic())
            return " "
        return None

    replay(s, recording(), rate=1.0, prefix="", stopper=Stopper(), poll_key=poll_key)
    assert len(pressed) == 2 and len(s.puts) == 20
    times = [p[0] for p in s.puts]
    assert all(t < pressed[0] for t in times[:6])
    assert all(t >= pressed[1] for t in times[6:])  # nothing went out while paused
    # after resuming, the recorded spacing goes on from where it stopped (no burst)
    assert times[-1] - times[6] >= 13 * 0.05 * 0.95


def test_under_a_profile_what_the_operator_may_not_publish_is_named(tmp_path):
    """The access control would drop these without a word: the replay names them instead."""
    import json

    from fleetform.tools.replay import unpermitted
    from fleetform.tools.secure import init

    init(tmp_path / "p", 2, [[0, 1]], ["127.0.0.1"], "tls/127.0.0.1:7447")
    conf = tmp_path / "p" / "operator.json5"
    recs = [Record(t, 10**18 + k, 0, 1, b"") for k, t in enumerate(
        ["fleet/0/state", "fleet/0-1/cmd", "fleet/formation", "fleet/alive/agent/0"])]
    assert unpermitted(recs, "", str(conf)) == (["fleet/0-1/cmd", "fleet/0/state"],
                                                 ["fleet/alive/agent/0"])
    assert unpermitted(recs, "replay/", str(conf)) == ([], [])
    # a profile whose operator may not declare replay/** tokens (made before it could)
    raw = json.loads(conf.read_text())
    raw["access_control"]["rules"] = [r for r in raw["access_control"]["rules"]
                                      if r["id"] != "operator/token"]
    conf.write_text(json.dumps(raw))
    assert unpermitted(recs, "replay/", str(conf)) == ([], ["replay/fleet/alive/agent/0"])


def test_the_session_stays_open_a_moment_after_the_last_put(monkeypatch):
    """Zenoh's close does not wait until the peer has read what was put just before it
    (the last ~200 of 30 000 were lost in 2 of 37 closes), so the session lingers first."""
    import argparse
    from contextlib import contextmanager

    from fleetform.tools import replay as rp

    events: list = []

    class Session:
        def __enter__(self):
            return self

        def __exit__(self, *exc):
            events.append("close")

    @contextmanager
    def no_keys():
        yield lambda: None

    monkeypatch.setattr(rp, "select_records", lambda *a: recording(3))
    monkeypatch.setattr(rp.zenoh, "open", lambda conf: Session())
    monkeypatch.setattr(rp, "keypress", no_keys)
    monkeypatch.setattr(rp, "config_holding_meeting_point", lambda args: (None, True))
    monkeypatch.setattr(rp, "meeting_point", lambda args: "tcp/127.0.0.1:1")
    monkeypatch.setattr(rp, "publishers", lambda *a: {})
    monkeypatch.setattr(rp, "replay", lambda *a: events.append("puts") or 3)
    monkeypatch.setattr(rp.time, "sleep", lambda s: events.append(("sleep", s)))
    args = argparse.Namespace(rate=1.0, file=["x.mcap"], topics=None, start_offset=0.0,
                              secure=None, wait_listener=0.0, prefix="replay/", quiet=True,
                              loop=False, timing="log")
    assert rp.run_replay(args) == 0
    assert events == ["puts", ("sleep", rp.CLOSE_LINGER), "close"]
    assert rp.CLOSE_LINGER > 0


def test_by_publish_time_a_replay_keeps_the_senders_spacing_not_the_recorder_s():
    """A recorder that fell behind took messages bunched (here all at one log time); by
    their senders' stamps (``timing="publish"``) the replay spaces them as they were sent."""
    bunched = [Record("fleet/0/state", 10**18, 10**18 + k * SPACING_NS, k + 1, b"%d" % k)
               for k in range(20)]
    s = FakeSession()
    t0 = time.monotonic()
    assert replay(s, bunched, rate=2.0, prefix="", stopper=Stopper(),
                  at=time_of("publish")) == 20
    assert [p[2] for p in s.puts] == [b"%d" % k for k in range(20)]
    assert s.puts[-1][0] - t0 >= 19 * 0.025 * 0.95


def test_by_publish_time_records_are_in_stamp_order_and_offset_on_stamps(tmp_path):
    """Agent 0's states reached the recorder late (logged after agent 1's); by publish time
    they interleave as stamped, and --start-offset counts on the stamps."""
    from fleetform.bus.messages import State, encode
    from fleetform.tools.recorder import McapSink
    from fleetform.tools.replay import select_records

    def st(i, k):  # agent 1 stamps each tick 5 ns before agent 0
        return State(seq=k + 1, t=k / 100, stamp=10**18 + k * 10**7 + 5 * (1 - i), id=i, tick=k,
                     pos=(0.0, 0.0, 1.0), vel=(0.0, 0.0, 0.0), acc=(0.0, 0.0, 0.0),
                     att=(0.0, 0.0, 0.0), topology_version=1, formation_version=1)
    path = tmp_path / "late.mcap"
    with open(path, "wb") as f:
        sink = McapSink(f, {"command_line": "test"})
        for k in range(10):  # agent 1 first, taken as stamped
            sink.write("fleet/1/state", encode(st(1, k)), 10**18 + k * 10**7)
        for k in range(10):  # agent 0 taken a second late, all at once
            sink.write("fleet/0/state", encode(st(0, k)), 10**18 + 10**9 + k)
        sink.finish()
    by_log = select_records(str(path), None, 0.0)
    assert [r.topic[6] for r in by_log] == ["1"] * 10 + ["0"] * 10
    by_stamp = select_records(str(path), None, 0.0, "publish")
    assert [r.topic[6] for r in by_stamp] == ["1", "0"] * 10
    assert [r.publish_time for r in by_stamp] == sorted(r.publish_time for r in by_stamp)
    later = select_records(str(path), None, 0.05, "publish")  # from the 6th tick's stamps
    assert len(later) == 10 and later[0].publish_time == 10**18 + 5 * 10**7
    assert len(select_records(str(path), None, 0.05)) == 15  # by log time: agent 0's all late


def test_by_publish_time_what_was_stamped_before_the_recording_plays_at_its_start():
    """A configuration stamped an hour before the recording began (a later part's repeat)
    is played first and at once, not after an hour: by publish time nothing is earlier
    than the first message taken."""
    old = Record("fleet/formation", 10**18, 10**18 - 3600 * 10**9, 1, b"f")
    recs = [old, *recording(3)]
    at = time_of("publish", 10**18)  # the recording's first log time
    assert [at(r) for r in recs] == [10**18, 10**18, 10**18, 10**18]  # recording()'s stamps
    # are 0: all from its start
    s = FakeSession()
    t0 = time.monotonic()
    assert replay(s, recs, rate=1.0, prefix="", stopper=Stopper(), at=at) == 4
    assert s.puts[0][2] == b"f" and s.puts[0][0] - t0 < 3600

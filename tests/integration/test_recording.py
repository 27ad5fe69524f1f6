"""Recording real fleets to MCAP: nothing lost, crash recovery, replay, plot and report."""

import json
import os
import signal
import subprocess
import time

import msgspec
import numpy as np
import pytest
import zenoh
from mcap.reader import make_reader

from fleetform.bus.messages import State, decode
from fleetform.bus.session import make_config
from fleetform.tools.mcapio import records, recover, vehicle_messages
from fleetform.topology.formations import formation_error, formation_offsets
from tests.conftest import FLEET, Procs, free_port

pytestmark = pytest.mark.integration


def seqs_by_key(path):
    out = {}
    for r in records(path):
        out.setdefault(r.topic, []).append(r.sequence)
    return out


def assert_contiguous(by_key, pattern_keys):
    for key in pattern_keys:
        s = by_key[key]
        assert s == list(range(1, len(s) + 1)), f"{key}: seq not contiguous"


def per_vehicle_seqs(path, what):
    """Per vehicle, the seqs of its sensors (or commands), alone or in a host's batch."""
    out = {}
    for m in vehicle_messages(records(path), what):
        out.setdefault(m.id, []).append(m.seq)
    return out


def test_lockstep_run_recorded_without_loss(lockstep_recording):
    by_key = seqs_by_key(lockstep_recording)
    assert_contiguous(by_key, [k for k in by_key if k.split("/")[-1] in ("sensor", "cmd",
                                                                           "state")])
    for i in range(3):
        assert len(by_key[f"fleet/{i}/state"]) == 4500, i  # every tick of the 45 s scenario
    for what in ("sensor", "cmd"):
        seqs = per_vehicle_seqs(lockstep_recording, what)
        assert sorted(seqs) == [0, 1, 2]
        assert all(s == list(range(1, 4501)) for s in seqs.values()), what
    assert "sim/status" in by_key and "fleet/topology" in by_key
    assert any(k.startswith("fleet/alive/agent/") for k in by_key)  # liveliness changes


def test_every_key_counts_from_one_and_the_recorder_says_nothing_is_missing(
        lockstep_recording):
    """Every key of a lossless run, its configuration and tokens too, is seq 1, 2, ...: the
    operator counts each configuration key apart, the recorder each token's changes (one
    count for all had the recorder's last line read "10 missing by seq" for a perfect run)."""
    by_key = seqs_by_key(lockstep_recording)
    assert {"fleet/topology", "fleet/formation", "fleet/reference"} <= set(by_key)
    assert len(by_key["fleet/formation"]) > 1  # the paper changes its formation
    assert_contiguous(by_key, list(by_key))
    last = (lockstep_recording.parent / "logs" / "recorder.log").read_text().splitlines()[-1]
    assert "(0 missing by seq;" in last, last


def test_view_stream_is_every_tenth_state(lockstep_recording):
    """fleet/<id>/view: the state of every 10th tick, field for field, with its own seq.
    Views give way to congestion (a viewer must never hold up an agent), so a recording
    made under load may miss a few; each one there is exact."""
    states, views = {}, {}
    for r in records(lockstep_recording):
        if r.topic.endswith("/state") or r.topic.endswith("/view"):
            s = decode(r.data, State)
            (views if r.topic.endswith("/view") else states)[(s.id, s.tick)] = s
    for i in range(3):
        ticks = sorted(k for j, k in views if j == i)
        assert set(ticks) <= set(range(0, 4500, 10)) and len(ticks) >= 440, i
        for k in ticks:
            assert views[i, k].seq == k // 10 + 1  # a dropped view still took its seq
            assert views[i, k] == msgspec.structs.replace(states[i, k], seq=views[i, k].seq)


def test_metadata_and_foxglove_channel(lockstep_recording):
    with open(lockstep_recording, "rb") as f:
        r = make_reader(f)
        meta = {m.name: m.metadata for m in r.iter_metadata()}
        summary = r.get_summary()
    assert {"fleetform_version", "command_line", "zenoh_version", "scenario", "gains"} \
        <= set(meta["fleetform"])
    assert meta["fleetform"]["scenario"] == "paper"
    names = {s.name for s in summary.schemas.values()}
    assert "foxglove.PosesInFrame" in names and "fleetform.State" in names


def test_report_matches_raw_messages(lockstep_recording):
    r = subprocess.run([*FLEET, "report", str(lockstep_recording),
                        "--json"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    rep = json.loads(r.stdout)
    # recompute the first phase's steady RMS from the raw state payloads, independently
    states = {}
    with open(lockstep_recording, "rb") as f:
        for _, ch, m in make_reader(f).iter_messages():
            if ch.topic.endswith("/state"):
                s = decode(m.data, State)
                states.setdefault(s.tick, {})[s.id] = s
    hline = np.array(list(formation_offsets("hline", 3).values()))
    ticks = [k for k in sorted(states) if 1000 <= k < 1500]  # the last 5 s of the first hold
    errs = [formation_error(np.array([states[k][i].pos for i in range(3)]), hline) for k in ticks]
    phase0 = rep["phases"][0]
    assert phase0["start"] == 0.0 and "hline" in phase0["phase"]
    assert phase0["steady_rms"] == pytest.approx(float(np.sqrt(np.mean(np.square(errs)))),
                                                 rel=1e-9, abs=1e-12)
    assert len(rep["phases"]) == 3
    links = {row["link"]: row for row in rep["links"]}
    assert set(links) == {"1->0", "2->1", "0->2", "2->0", "0->1", "1->2"}
    used_1_0 = sum(1 for k in states if 1 in states[k][0].neighbours)
    assert links["1->0"]["used"] == used_1_0 and links["1->0"]["lost"] == 0


def test_plot_writes_a_figure(lockstep_recording, tmp_path):
    out = tmp_path / "fig.png"
    r = subprocess.run([*FLEET, "plot", str(lockstep_recording),
                        "-o", str(out)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert out.stat().st_size > 20_000 and out.read_bytes()[:4] == b"\x89PNG"
    assert "3 phases" in r.stdout


def test_replay_is_byte_for_byte(lockstep_recording, tmp_path):
    want: dict[str, list[bytes]] = {}
    for r in records(lockstep_recording):
        if r.topic.endswith("/state"):
            want.setdefault("replay/" + r.topic, []).append(r.data)
    expected = sum(map(len, want.values()))
    ep = f"tcp/127.0.0.1:{free_port()}"
    ps = Procs(tmp_path)
    got: dict[str, list[bytes]] = {}

    def take_waiting() -> int:
        """Every state waiting in ``sub``, into ``got``; how many."""
        n = 0
        while (smp := sub.try_recv()) is not None:
            got.setdefault(str(smp.key_expr), []).append(smp.payload.to_bytes())
            n += 1
        return n
    try:
        ps.module("router", "tools.cli", "router", "-l", ep)
        with zenoh.open(make_config(connect=[ep])) as s:
            sub = s.declare_subscriber("replay/**", zenoh.handlers.FifoChannel(1 << 17))
            deadline = time.monotonic() + 15
            while not list(s.info.routers_zid()) and time.monotonic() < deadline:
                time.sleep(0.05)
            p = ps.module("replay", "tools.cli", "replay", str(lockstep_recording), "--rate", "50",
                         "--prefix", "replay/", "--topics", "fleet/*/state", "-q", "-e", ep)
            assert p.wait(120) == 0, ps.log("replay")
            # what the replay sent may still be on its way when it exits (a loaded machine's
            # receive thread works through megabytes of states): taken until all is in
            deadline, n = time.monotonic() + 60, 0
            while n < expected and time.monotonic() < deadline:
                taken = take_waiting()
                n += taken
                if not taken:
                    time.sleep(0.05)
            time.sleep(0.5)  # and nothing more than the recording holds
            take_waiting()
    finally:
        ps.stop()
    assert got == want


def test_a_replay_onto_a_flying_fleet_is_refused(lockstep_recording, tmp_path):
    """Replayed onto the fleet's own keys, a recording's commands would reach the live
    vehicles and its states the live agents. A fleet's simd token on the bus: refused in
    one line, nothing published; a recorder's token alone is no fleet: replayed."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    ps = Procs(tmp_path)
    try:
        ps.module("router", "tools.cli", "router", "-l", ep)
        with zenoh.open(make_config(connect=[ep])) as s:
            deadline = time.monotonic() + 15
            while not list(s.info.routers_zid()) and time.monotonic() < deadline:
                time.sleep(0.05)
            sub = s.declare_subscriber("fleet/**", zenoh.handlers.FifoChannel(1 << 17))
            argv = ["replay", str(lockstep_recording), "--rate", "50", "--topics",
                    "fleet/*/state", "-q", "-e", ep]
            token = s.liveliness().declare_token("fleet/alive/simd")
            r = subprocess.run([*FLEET, *argv], capture_output=True, text=True, timeout=60)
            assert r.returncode == 2, r.stderr
            assert "a fleet is flying" in r.stderr and "fleet/alive/simd" in r.stderr
            assert "--prefix replay/" in r.stderr and len(r.stderr.strip().splitlines()) == 1
            assert sub.try_recv() is None  # nothing reached the fleet
            token.undeclare()
            recorder = s.liveliness().declare_token("fleet/alive/recorder/probe")
            r = subprocess.run([*FLEET, *argv], capture_output=True, text=True, timeout=60)
            assert r.returncode == 0, r.stderr
            assert sub.try_recv() is not None
            recorder.undeclare()
    finally:
        ps.stop()


def test_realtime_20s_recorded_without_loss_and_recovered_after_kill9(procs, tmp_path):
    ep = f"tcp/127.0.0.1:{free_port()}"
    full, cut = tmp_path / "full.mcap", tmp_path / "killed.mcap"
    procs.module("router", "tools.cli", "router", "-l", ep)
    procs.module("rec_full", "tools.cli", "record", "-o", str(full), "-q", "-e", ep)
    procs.module("rec_cut", "tools.cli", "record", "-o", str(cut), "-q", "-e", ep)
    time.sleep(2.0)
    for i in range(3):
        procs.module(f"agent{i}", "agentd.daemon", "--id", str(i), "-e", ep)
    time.sleep(1.0)
    sim = procs.module("simd", "simd.daemon", "-n", "3", "--seed", "7", "--duration", "20",
                      "-e", ep)
    r = subprocess.run([*FLEET, "scenario", "paper", "--no-wait", "--timeout", "40",
                        "-e", ep], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    time.sleep(8.0)
    kill_wall = time.time_ns()
    os.killpg(procs.procs["rec_cut"].pid, signal.SIGKILL)  # mid-run, no chance to finish
    procs.procs["rec_cut"].wait(10)
    assert sim.wait(60) == 0, procs.log("simd")
    time.sleep(0.5)
    os.killpg(procs.procs["rec_full"].pid, signal.SIGINT)  # SIGINT finishes the file
    assert procs.procs["rec_full"].wait(30) == 0, procs.log("rec_full")

    by_key = seqs_by_key(full)
    keys = [f"fleet/{i}/{k}" for i in range(3) for k in ("sensor", "cmd", "state")]
    assert_contiguous(by_key, keys)  # three agentd processes: each its own keys
    assert len(by_key["fleet/0/sensor"]) == 2000  # 20 s at 100 Hz, every one recorded

    fixed = tmp_path / "fixed.mcap"
    n = recover(cut, fixed).saved
    assert n > 0
    kept = [r for r in records(fixed)]
    full_before = [r for r in records(full) if r.log_time < kill_wall - 1_500_000_000]
    got = {(r.topic, r.sequence) for r in kept}
    missing = [r for r in full_before if (r.topic, r.sequence) not in got]
    # everything published up to about a second before the kill survived (liveliness and
    # Foxglove records carry the recorder's own counters, so they are compared by count)
    published = [r for r in missing if r.topic.startswith("fleet/")
                 and not r.topic.startswith(("fleet/alive/", "fleet/foxglove/"))]
    assert not published, published[:5]
    n_alive = sum(1 for r in full_before if r.topic.startswith("fleet/alive/"))
    assert sum(1 for r in kept if r.topic.startswith("fleet/alive/")) >= n_alive


def test_a_launcher_waits_for_its_own_recorder_not_another(tmp_path):
    """Another recorder already on the bus must not pass for the one fleet up starts: it
    waits for its own token, and a recorder of its own that fails is an error."""
    from fleetform.bus import keys
    from fleetform.tools.harness import ChildDiedError, Fleet, Supervisor, Tokens, wait_until

    meeting = f"tcp/127.0.0.1:{free_port()}"
    ps = Procs(tmp_path)
    try:
        ps.module("router", "tools.cli", "router", "-l", meeting)
        ps.module("other", "tools.cli", "record", "-o", str(tmp_path / "other.mcap"), "-q",
                  "--name", "other", "-e", meeting)
        with zenoh.open(make_config(connect=[meeting])) as s, \
                Supervisor(tmp_path / "own") as kids:
            tokens = Tokens(s, keys.ALL_RECORDERS)
            assert wait_until(lambda: keys.recorder_alive("other") in tokens, 30, "other")
            fleet = Fleet(kids, s, meeting, timeout=30)
            with pytest.raises(ChildDiedError, match="recorder exited"):
                fleet.recorder(str(tmp_path / "no such dir" / "run.mcap"))
            fleet.recorder(str(tmp_path / "own.mcap"))  # a working one: its own token seen
            assert wait_until(lambda: len(tokens.keys - {keys.recorder_alive("other")}) == 1,
                              30, "its own token")
            tokens.close()
    finally:
        ps.stop()

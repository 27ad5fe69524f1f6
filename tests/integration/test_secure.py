"""A fleet flown with the security profile: only the right process may speak for an agent.

One secured lockstep paper run, with an impostor (agent 2's identity, publishing agent 1's
state) and a process with no certificate trying to join while it flies: the run is bit for
bit the undisturbed one, the impostor's messages reach no one (not even the recorder), the
certificate-less process cannot connect. Then, on a secured realtime fleet, the operator
may change the formation and the viewer may not."""

import os
import stat
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import zenoh

from fleetform.bus import keys
from fleetform.bus.messages import State, decode
from fleetform.bus.session import make_config
from fleetform.scenarios import scenario as scenarios
from fleetform.tools.harness import configs_held_by_kind, module_argv
from fleetform.tools.mcapio import records, vehicle_messages
from fleetform.tools.offline import fly
from tests.conftest import Procs, free_port
from tests.integration.test_crashes import HOLD, hline_error

pytestmark = pytest.mark.integration


@pytest.fixture(scope="module")
def profile(tmp_path_factory):
    d = tmp_path_factory.mktemp("secure") / "profile"
    r = subprocess.run(module_argv("tools.cli", "secure", "init", str(d), "-n", "3"),
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    return d


def test_profile_files_are_owner_only_and_complete(profile):
    assert stat.S_IMODE(os.stat(profile).st_mode) == 0o700
    for name in ("ca", "router", "simd", "operator", "viewer", "agent-0", "agent-2",
                 "agents-0-2"):
        for ext in ([".pem", ".key"] if name == "ca" else [".pem", ".key", ".json5"]):
            f = profile / f"{name}{ext}"
            assert f.is_file(), f
            assert stat.S_IMODE(os.stat(f).st_mode) == 0o600, f


@pytest.fixture(scope="module")
def secured_run(profile, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("securerun")
    out = tmp / "secure.mcap"
    port = free_port()
    ep = f"tls/127.0.0.1:{port}"
    ps = Procs(tmp)
    try:
        fleet = ps.module("fleet", "tools.cli", "up", "--clock", "lockstep", "-q", "--secure",
                          str(profile), "--meeting", f"tcp/127.0.0.1:{port}", "--record",
                          str(out), "--log-dir", str(tmp / "logs"))
        imp = ps.start("impostor", [sys.executable, "-m", "tests.secure_probe", "impostor",
                                    str(profile), "agent-2", ep, "60"])
        time.sleep(3.0)  # while the fleet is starting and flying
        nocert = subprocess.run([sys.executable, "-m", "tests.secure_probe", "nocert",
                                 str(profile), ep], capture_output=True, text=True,
                                timeout=60)
        assert fleet.wait(300) == 0, ps.log("fleet")
        impostor_was_running = imp.poll() is None
        yield out, nocert.stdout, impostor_was_running, ps.log("impostor")
    finally:
        ps.stop()


def test_no_certificate_no_connection(secured_run):
    _, nocert, _, _ = secured_run
    assert "tls: refused" in nocert and "tcp: refused" in nocert, nocert


def test_an_impostor_changes_nothing(secured_run):
    """agent 2's identity publishing fleet/1/state: denied by every receiver; the run is bit
    for bit the in-process fleet's, and nothing forged was recorded."""
    out, _, impostor_running, log = secured_run
    assert impostor_running, log  # it was there for the whole flight
    states = {}
    for r in records(out):
        if r.topic == "fleet/1/state":
            st = decode(r.data, State)
            assert st.seq < 10**9  # no forged state reached the recorder
        if r.topic.endswith("/state"):
            st = decode(r.data, State)
            states.setdefault(st.tick, {})[st.id] = st
    ticks = sorted(states)
    assert ticks == list(range(4500))
    pos = np.array([[states[k][i].pos for i in range(3)] for k in ticks])
    ref = fly(scenarios.load("paper"))
    assert np.array_equal(pos, ref.pos)


def test_the_recorder_records_every_message(secured_run):
    out, _, _, _ = secured_run
    seqs = {}
    for r in records(out):
        seqs.setdefault(r.topic, []).append(r.sequence)
    for i in range(3):
        assert seqs[f"fleet/{i}/state"] == list(range(1, 4501))
    for what in ("sensor", "cmd"):
        per = {}
        for m in vehicle_messages(records(out), what):
            per.setdefault(m.id, []).append(m.seq)
        assert all(per[i] == list(range(1, 4501)) for i in range(3)), what


def test_the_profile_lets_every_claim_through(secured_run):
    """simd's and each agent's claim token (bus/node.py: Claims) reach the recorder: the
    access control allows them, so two processes of one role started together are seen in
    a secured fleet too."""
    out, _, _, _ = secured_run
    claimed = {c[0] for r in records(out) if (c := keys.claim_of(r.topic)) is not None}
    assert claimed == {keys.SIMD_ALIVE, *(keys.agent_alive(i) for i in range(3))}


def secured_router(profile, procs, tmp_path):
    """A secured router on a free port and the 600 s hold scenario's file: (endpoint,
    scenario file, the --secure arguments)."""
    ep = f"tls/127.0.0.1:{free_port()}"
    sc = tmp_path / "hold.toml"
    sc.write_text(HOLD)
    sec = ["--secure", str(profile)]
    procs.module("router", "tools.cli", "router", "-l", ep, *sec)
    return ep, sc, sec


def test_operator_may_change_the_formation_viewer_may_not(profile, procs, watcher_factory,
                                                        tmp_path):
    ep, sc, sec = secured_router(profile, procs, tmp_path)
    procs.module("agents", "agentd.daemon", "--id", "0-2", "-e", ep, *sec)
    procs.module("simd", "simd.daemon", "--scenario", str(sc), "-e", ep, *sec)
    w = watcher_factory(ep, secure=str(profile))
    w.wait_connected()
    w.wait_agents(range(3))
    r = subprocess.run(module_argv("tools.cli", "scenario", str(sc), "--no-wait", "-e", ep, *sec),
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "applied by 3/3 agents" in r.stdout, r.stdout + r.stderr
    w.wait_for(lambda: hline_error(w) < 0.05, 60, "the line forming")
    # the viewer's forged formation reaches no agent
    forged = subprocess.run([sys.executable, "-m", "tests.secure_probe", "formation",
                             str(profile), "viewer", ep], capture_output=True, text=True,
                            timeout=60)
    assert forged.returncode == 0, forged.stderr
    with w.lock:
        versions = {s.formation_version for s in w.latest.values()}
    assert 10**12 not in versions and "formation version 1000000000000" not in \
        procs.log("agents")
    # the operator's does
    r = subprocess.run(module_argv("tools.cli", "formation", "vline", "-e", ep, *sec),
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "applied by 3/3 agents" in r.stdout, r.stdout + r.stderr
    from fleetform.topology.formations import formation_error, formation_offsets

    def vline_error():
        with w.lock:
            pos = np.array([w.latest[i].pos for i in range(3)])
        return formation_error(pos, np.array(list(formation_offsets("vline", 3).values())))
    w.wait_for(lambda: vline_error() < 0.05, 60, "the vertical line")


def test_a_forged_configuration_served_to_late_joiners_is_refused(profile, procs, tmp_path):
    """A compromised agent identity may serve the configuration (every agent does, for late
    joiners): its forged topology, formation, reference and faults, signed with its own key
    and newer than anything, reach a starting host and simd, which refuse them; the
    operator's scenario then applies, and the forgery is never held."""
    ep, sc, sec = secured_router(profile, procs, tmp_path)
    forger = procs.start("forger", [sys.executable, "-m", "tests.secure_probe", "serve",
                                    str(profile), "agent-2", ep, "90"])
    deadline = time.monotonic() + 30
    while "serving" not in procs.log("forger"):
        assert forger.poll() is None and time.monotonic() < deadline, procs.log("forger")
        time.sleep(0.1)
    procs.module("agents", "agentd.daemon", "--id", "0-2", "-e", ep, *sec)
    procs.module("simd", "simd.daemon", "--scenario", str(sc), "-e", ep, *sec)
    deadline = time.monotonic() + 60
    while not all("the signature is not the operator's" in procs.log(p)
                  for p in ("agents", "simd")):
        assert time.monotonic() < deadline, procs.log("agents") + procs.log("simd")
        time.sleep(0.2)
    r = subprocess.run(module_argv("tools.cli", "scenario", str(sc), "--no-wait", "-e", ep, *sec),
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "applied by 3/3 agents" in r.stdout, r.stdout + r.stderr
    assert forger.poll() is None, procs.log("forger")  # it served all along
    conf = make_config(connect=[ep], tls=True, config_file=str(profile / "viewer.json5"))
    with zenoh.open(conf) as s:
        held = {}
        deadline = time.monotonic() + 20
        while len(held) < 3 and time.monotonic() < deadline:
            held = configs_held_by_kind(s, timeout=1.0)
    assert sorted(held) == [0, 1, 2]
    for i, kinds in held.items():
        versions = {v for vs in kinds.values() for v in vs}
        assert versions and max(versions) < 10**12, (i, kinds)
    named = [line for line in (procs.log("agents") + procs.log("simd")).splitlines()
             if "version 10000000000" in line]
    assert named and all("not the operator's" in line for line in named), named


def test_each_machine_flies_from_its_own_export(profile, procs, watcher_factory, tmp_path):
    """The router, the host of three agents, simd and the ground station (operator and
    viewer) each from their own `fleet secure export` (no CA key in any): the operator's
    scenario applies to 3/3 agents and the line forms."""
    machines = {"router": ["router"], "agents": ["agents-0-2"], "simd": ["simd"],
                "ground": ["operator", "viewer"]}
    for name, roles in machines.items():
        r = subprocess.run(module_argv("tools.cli", "secure", "export", str(profile), *roles,
                                       "--to", str(tmp_path / name)),
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stderr
        assert not (tmp_path / name / "ca.key").exists()
    ep, sc, _ = secured_router(tmp_path / "router", procs, tmp_path)
    procs.module("agents", "agentd.daemon", "--id", "0-2", "-e", ep, "--secure",
                 str(tmp_path / "agents"))
    procs.module("simd", "simd.daemon", "--scenario", str(sc), "-e", ep, "--secure",
                 str(tmp_path / "simd"))
    w = watcher_factory(ep, secure=str(tmp_path / "ground"))
    w.wait_connected()
    w.wait_agents(range(3))
    r = subprocess.run(module_argv("tools.cli", "scenario", str(sc), "--no-wait", "-e", ep,
                                   "--secure", str(tmp_path / "ground")),
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "applied by 3/3 agents" in r.stdout, r.stdout + r.stderr
    w.wait_for(lambda: hline_error(w) < 0.05, 60, "the line forming")


def test_a_replay_into_a_secured_fleet_reaches_its_viewers_under_replay(secured_run, profile,
                                                                       procs, tmp_path):
    """`fleet replay --secure` speaks as the operator: on the recorded keys it is refused in
    one line (the access control would drop every state without a word); under replay/
    a viewer receives every replayed state and sees the agents' tokens come and go."""
    out = secured_run[0]
    ep, _, sec = secured_router(profile, procs, tmp_path)
    replay = ["replay", str(out), "--topics", "fleet/*/state", "fleet/alive/agent/*",
              "--rate", "10", "-q", "-e", ep, *sec]
    r = subprocess.run(module_argv("tools.cli", *replay, "--wait-listener", "1"),
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "may not publish fleet/0/state and 2 other keys" in r.stderr, r.stderr
    got: dict[str, list[int]] = {}
    tokens: set[str] = set()
    lock = threading.Lock()

    def on_state(sample):
        with lock:
            got.setdefault(str(sample.key_expr), []).append(
                decode(sample.payload.to_bytes(), State).seq)

    def on_token(sample):
        if sample.kind == zenoh.SampleKind.PUT:
            with lock:
                tokens.add(str(sample.key_expr))
    conf = make_config(connect=[ep], tls=True, config_file=str(profile / "viewer.json5"))
    with zenoh.open(conf) as s:
        s.declare_subscriber("replay/fleet/*/state", on_state)
        s.liveliness().declare_subscriber("replay/fleet/alive/agent/*", on_token)
        r = subprocess.run(module_argv("tools.cli", *replay, "--prefix", "replay/",
                                       "--wait-listener", "30"),
                           capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, r.stderr
        time.sleep(0.5)  # the last states in flight
    with lock:
        assert {k: v for k, v in got.items()} == {
            f"replay/fleet/{i}/state": list(range(1, 4501)) for i in range(3)}
        assert tokens == {f"replay/fleet/alive/agent/{i}" for i in range(3)}

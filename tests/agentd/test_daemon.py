"""A host's tick (agentd/daemon.py), in-process on a session with no peers: the order in
which it puts what it computed. Vehicles wait for commands, neighbours (a tick later) for
states, so every command of a tick leaves before any state is built or put."""

import time
from contextlib import contextmanager

import msgspec
import pytest
import zenoh

from fleetform.agentd import daemon
from fleetform.agentd.daemon import AgentSettings, Host, build_parser
from fleetform.bus import keys
from fleetform.bus.messages import CommandBatch, State, decode
from fleetform.bus.node import Stopper
from fleetform.bus.session import make_config
from fleetform.scenarios import scenario as scenarios
from fleetform.scenarios.scenario import timeline
from fleetform.simd.physics import Physics, spawn_from
from tests.tape import Tape

N = 40  # three command chunks of 16 (16, 16, 8) in realtime


def _taped(report, tape: list, what: str):
    def wrapped():
        tape.append((what, b""))  # when the state is built, not only when it is put
        return report()
    return wrapped


@contextmanager
def configured_host(n: int, scenario: str, *argv: str):
    """A host of agents 0..n-1 on a session with no peers, declared and configured with
    ``scenario``: (host, physics of its vehicles, the session)."""
    args = build_parser().parse_args(["--id", f"0-{n - 1}", *argv])
    cfg = AgentSettings.from_args(args)
    cfg.zenoh = make_config(connect=[], listen=["tcp/127.0.0.1:0"])
    sc = scenarios.load(scenario)
    with zenoh.open(cfg.zenoh) as session:
        h = Host(session, cfg, Stopper())
        h._declare()
        h._declare_role()
        try:
            for msg in timeline(sc, n):
                h._add_config(msg)
            yield h, Physics(spawn_from(sc.spawn(), n, sc.fleet.seed, sc.fleet.area)), session
        finally:
            h.inbox.close()


@pytest.fixture
def host():
    with configured_host(N, "ring") as (h, phys, _session):
        tape: list = []
        h.pub_cmd = Tape(tape, "cmd")
        for node in h.nodes.values():
            node.pub_state = Tape(tape, f"state {node.id}")
            node.pub_view = Tape(tape, f"view {node.id}")
            node.core.report = _taped(node.core.report, tape, f"report {node.id}")
        yield h, phys, tape


def _tick(h: Host, phys: Physics, lockstep: bool, n: int = N) -> None:
    """One tick, the states sent at once (realtime's pacing has tests of its own below)."""
    sensors = phys.sensors(range(n), time.time_ns(), lockstep)
    h._send_states(h._command(sensors, {}, lockstep), lockstep)
    phys.advance()


@pytest.mark.parametrize("lockstep", [False, True])
def test_every_command_leaves_before_any_state(host, lockstep):
    h, phys, tape = host
    for _ in range(3):
        tape.clear()
        _tick(h, phys, lockstep)
        put = list(tape)
        kinds = [what.split()[0] for what, _ in put]
        last_cmd = max(k for k, kind in enumerate(kinds) if kind == "cmd")
        # every command is put before the first state is even built, then put
        assert last_cmd < kinds.index("report") < kinds.index("state")
        assert kinds.count("report") == N
        batches = [decode(p, CommandBatch) for what, p in put if what == "cmd"]
        # realtime: chunks of CMD_CHUNK in id order; lockstep: one message for all
        sizes = [len(b.commands) for b in batches]
        assert sizes == ([N] if lockstep else [16, 16, 8])
        assert [c.id for b in batches for c in b.commands] == list(range(N))
        states = [decode(p, State) for what, p in put if what.startswith("state")]
        assert [s.id for s in states] == list(range(N))
        assert {s.tick for s in states} == {batches[0].commands[0].tick}


@pytest.mark.parametrize("lockstep", [False, True])
def test_the_command_pass_puts_commands_only(host, lockstep):
    """A tick's first pass puts every command and no state, and hands back the agents it
    decided, in sensor order, for the state pass."""
    h, phys, tape = host
    nodes = h._command(phys.sensors(range(N), time.time_ns(), lockstep), {}, lockstep)
    kinds = [what.split()[0] for what, _ in tape]
    assert kinds.count("state") == kinds.count("report") == 0
    assert kinds.count("cmd") == (1 if lockstep else 3)
    assert [n.id for n in nodes] == list(range(N))


def test_lockstep_sends_the_states_within_the_tick(host, monkeypatch):
    """Lockstep: the next tick waits for the states, so they leave at once, unpaced."""
    h, phys, tape = host

    def no_pacing(*_):
        raise AssertionError("lockstep asked the realtime pacing")
    monkeypatch.setattr(h.pacing, "sensor", no_pacing)
    monkeypatch.setattr(daemon.time, "sleep", no_pacing)
    h._tick(phys.sensors(range(N), time.time_ns(), True), {}, True, time.perf_counter())
    kinds = [what.split()[0] for what, _ in tape]
    assert kinds.count("state") == N and kinds.count("cmd") == 1


def test_realtime_states_leave_when_the_pacing_says(host, monkeypatch):
    """Realtime: after every command the tick waits until the pacing's start (shortly
    before the next sensor is due: agentd/pacing.py), then reports and puts every state,
    and times the phase for the next plan."""
    h, phys, tape = host
    monkeypatch.setattr(daemon.time, "sleep", lambda s: tape.append(("sleep", s)))
    monkeypatch.setattr(h.pacing, "start_at", lambda now: now + 0.004)
    took: list[float] = []
    monkeypatch.setattr(h.pacing, "took", took.append)
    h._tick(phys.sensors(range(N), time.time_ns(), False), {}, False, time.perf_counter())
    kinds = [what.split()[0] for what, _ in tape]
    slept = kinds.index("sleep")
    last_cmd = max(k for k, kind in enumerate(kinds) if kind == "cmd")
    assert last_cmd < slept < kinds.index("report") < kinds.index("state")
    assert tape[slept][1] == pytest.approx(0.004)
    assert kinds.count("state") == N
    assert len(took) == 1 and took[0] > 0.0


def test_hosted_neighbours_get_the_state_of_the_tick_before(host):
    """In-process delivery goes through each listener's tracker (the link layer): after a
    tick, agent i holds its ring neighbours' states of that tick, handed, not put."""
    h, phys, tape = host
    _tick(h, phys, False)
    _tick(h, phys, False)
    node = h.nodes[5]
    node.drain()
    got = {st.id: st.tick for st in node.neighbours.held}
    assert got == {4: 1, 6: 1}  # tick 1's states, handed at the end of tick 1


def test_chunk_size_is_the_module_constant(host, monkeypatch):
    h, phys, tape = host
    monkeypatch.setattr(daemon, "CMD_CHUNK", 10)
    _tick(h, phys, False)
    sizes = [len(decode(p, CommandBatch).commands) for what, p in tape if what == "cmd"]
    assert sizes == [10, 10, 10, 10]


@pytest.mark.parametrize("lockstep", [False, True])
def test_realtime_yields_after_each_command_put(host, monkeypatch, lockstep):
    """Realtime: each command message is followed by a yield of the CPU (so the transmit
    thread the put woke sends it now), before the next chunk is decided. Lockstep never
    yields: simd waits for every command of the tick anyway."""
    h, phys, tape = host
    monkeypatch.setattr(daemon, "let_transport_send", lambda: tape.append(("yield", b"")))
    _tick(h, phys, lockstep)
    kinds = [what.split()[0] for what, _ in tape]
    commands = [k for k, kind in enumerate(kinds) if kind == "cmd"]
    yields = [k for k, kind in enumerate(kinds) if kind == "yield"]
    assert yields == ([] if lockstep else [k + 1 for k in commands])


@pytest.mark.parametrize("n", [1, 3])
@pytest.mark.parametrize("lockstep", [False, True])
def test_each_tick_keeps_the_transmit_threads_as_its_clock_and_size_want(monkeypatch, n,
                                                                        lockstep):
    """Batched in lockstep, and in realtime in a host of several agents (its states leave
    together); a lone realtime agent's are normal. Asked every tick by the sensors' own clock
    flag (bus.node.TransmitBatching)."""
    with configured_host(n, "ring") as (h, phys, _session):
        asked: list = []
        monkeypatch.setattr(h.tx_batching, "keep", lambda on, now: asked.append(on))
        for _ in range(2):
            _tick(h, phys, lockstep, n)
    assert asked == [lockstep or n > 1] * 2


def test_states_share_the_commands_priority_and_views_yield():
    """A tick's states go at the commands' priority (so a recorder gets both in one batch);
    the views at low priority. Received from a real tick of a host of three."""
    with configured_host(3, "paper", "--view-every", "1") as (h, phys, session):
        got = session.declare_subscriber("fleet/**", zenoh.handlers.FifoChannel(256))
        h._tick(phys.sensors(range(3), time.time_ns(), True), {}, True, time.perf_counter())
        prio: dict[str, set] = {}
        while (s := got.try_recv()) is not None:
            prio.setdefault(str(s.key_expr).rsplit("/", 1)[-1], set()).add(str(s.priority))
    assert prio["cmd"] == prio["state"] == {str(zenoh.Priority.REAL_TIME)}
    assert prio["view"] == {str(zenoh.Priority.DATA_LOW)}


@pytest.mark.parametrize("lockstep", [False, True])
def test_realtime_takes_the_ticks_hand_overs_before_the_next_sensor(host, lockstep):
    """Realtime: once a tick's states are put, each agent has already taken its hosted
    neighbours' states of that tick into its tracker (the next tick's drain, between sensor
    and commands, finds nothing left). Lockstep leaves them handed until the next tick."""
    h, phys, tape = host
    _tick(h, phys, lockstep)
    node = h.nodes[5]
    held = {st.id: st.tick for st in node.neighbours.held}
    handed = {st.id: st.tick for st in node.handed}
    assert (held, handed) == (({}, {4: 0, 6: 0}) if lockstep else ({4: 0, 6: 0}, {}))


def test_a_topology_change_reaches_every_hosted_agents_subscriptions(monkeypatch):
    """The host checks its books once per tick and, when the configuration changed, syncs
    every agent it hosts, also one that got no sensor that tick; when nothing changed, it
    asks no agent at all."""
    with configured_host(4, "ring") as (h, phys, _session):
        synced: list[int] = []
        original = daemon.AgentNode.sync_subscriptions

        def counted(node, t):
            synced.append(node.id)
            original(node, t)
        monkeypatch.setattr(daemon.AgentNode, "sync_subscriptions", counted)
        _tick(h, phys, False, 4)
        assert sorted(synced) == [0, 1, 2, 3]
        synced.clear()
        _tick(h, phys, False, 4)
        assert synced == []  # nothing changed: no agent asked
        topo = h.nodes[0].core.book.active("topology", h.t)
        star = msgspec.structs.replace(topo, version=topo.version + 100, name="star",
                                       edges=[(0, i) for i in range(1, 4)], t_apply=0.0)
        h._add_config(star)
        # a tick with a sensor for agent 2 alone: every hosted agent follows the change
        h._command(phys.sensors([2], time.time_ns(), False), {}, False)
        assert sorted(synced) == [0, 1, 2, 3]
        for node in h.nodes.values():
            assert node.local == ({0} if node.id else set()) and not node.remote


def test_nothing_listens_or_answers_for_an_agent_id_before_the_process_holds_it():
    """A second agentd of a flying id declares its sensor subscription and its agents'
    queryables only once its check passed (``_declare_role``): before, it took the sensors
    into a channel nobody drained (a lockstep fleet stalled behind it) and answered for the
    id while it checked."""
    cfg = AgentSettings.from_args(build_parser().parse_args(["--id", "0-1"]))
    cfg.zenoh = make_config(connect=[], listen=["tcp/127.0.0.1:0"])
    with zenoh.open(cfg.zenoh) as session:
        h = Host(session, cfg, Stopper())
        h._declare()

        def answers(key: str) -> int:
            return sum(r.ok is not None for r in session.get(key, timeout=0.3))
        sensor = session.declare_publisher(keys.host_sensor([0, 1]))
        try:
            assert h.inbox is None and not sensor.matching_status.matching
            assert answers(keys.config_held(0)) == answers(keys.config_held(1)) == 0
            h._declare_role()
            assert sensor.matching_status.matching
            assert answers(keys.config_held(0)) == answers(keys.config_held(1)) == 1
        finally:
            sensor.undeclare()
            if h.inbox is not None:
                h.inbox.close()

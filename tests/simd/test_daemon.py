"""simd's daemon object on a session of its own (no fleet): what its threads share, and
what follows its puts."""

import threading

import pytest
import zenoh

from fleetform.bus.node import Stopper
from fleetform.bus.session import make_config
from fleetform.simd import daemon
from fleetform.simd.daemon import Sim, SimSettings, build_parser
from tests.tape import Tape


def test_latency_read_waits_for_the_lock_the_commands_hold():
    """Realtime commands append latency samples on Zenoh's threads, under ``Sim.lock``,
    while the loop reads the newest of them for sim/status. The read takes the same lock:
    iterated while it grew, the deque raised 'deque mutated during iteration' and stopped
    simd once (the race itself is too rare to provoke in a test; its exclusion is not)."""
    cfg = SimSettings.from_args(build_parser().parse_args(["-n", "1", "--clock", "realtime"]))
    cfg.zenoh = make_config(connect=[], listen=["tcp/127.0.0.1:0"])
    with zenoh.open(cfg.zenoh) as session:
        sim = Sim(session, cfg, Stopper())
        sim.latency_us.extend([1000.0, 2000.0, 3000.0])
        got = []
        reader = threading.Thread(target=lambda: got.append(sim.latency_percentiles(10)))
        with sim.lock:  # as a command being received holds it
            reader.start()
            reader.join(0.3)
            assert reader.is_alive() and not got  # waits, does not read under the appender
        reader.join(5.0)
        assert got and got[0][0] == 2.0  # ms, the median of the three


@pytest.mark.parametrize("lockstep", [False, True])
def test_realtime_yields_after_each_sensor_put(monkeypatch, lockstep):
    """Realtime: each sensor message is followed by a yield of the CPU, so the transmit
    thread the put woke sends it before the next is built and put. Lockstep never yields
    (the loop waits for the commands next, which gives up the CPU anyway)."""
    args = ["-n", "3", "--clock", "lockstep" if lockstep else "realtime"]
    cfg = SimSettings.from_args(build_parser().parse_args(args))
    cfg.zenoh = make_config(connect=[], listen=["tcp/127.0.0.1:0"])
    tape: list = []
    monkeypatch.setattr(daemon, "let_transport_send", lambda: tape.append(("yield", b"")))
    with zenoh.open(cfg.zenoh) as session:
        sim = Sim(session, cfg, Stopper())
        sim._declare()
        sim.sensor_pubs = [Tape(tape, f"sensor {v}") for v in range(3)]
        for v in range(3):
            sim.clock.alive(v, True)
        sim._publish_sensors()
        if sim.inbox is not None:
            sim.inbox.close()
    sensors = ["sensor 0", "sensor 1", "sensor 2"]
    put = [what for what, _ in tape]
    assert put == (sensors if lockstep else [x for s in sensors for x in (s, "yield")])


@pytest.mark.parametrize("lockstep", [False, True])
def test_each_tick_keeps_the_transmit_threads_as_its_clock_wants(monkeypatch, lockstep):
    """Every tick asks for Zenoh's transmit threads as the clock wants them: batched in
    lockstep, normal in realtime (bus.node.TransmitBatching)."""
    args = ["-n", "3", "--clock", "lockstep" if lockstep else "realtime"]
    cfg = SimSettings.from_args(build_parser().parse_args(args))
    cfg.zenoh = make_config(connect=[], listen=["tcp/127.0.0.1:0"])
    asked: list = []
    with zenoh.open(cfg.zenoh) as session:
        sim = Sim(session, cfg, Stopper())
        sim._declare()
        monkeypatch.setattr(sim.tx_batching, "keep", lambda on, now: asked.append(on))
        for _ in range(2):
            sim._publish_sensors()
        if sim.inbox is not None:
            sim.inbox.close()
    assert asked == [lockstep, lockstep]

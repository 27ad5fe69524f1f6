"""A tool's view of a running fleet: sim clock, known configuration, publishing changes,
and collecting agent states for a summary."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterable

import zenoh

from fleetform.bus import keys
from fleetform.bus.messages import (
    ConfigMessage,
    DecodeError,
    SimStatus,
    State,
    config_kind,
    decode,
    encode,
    own_state,
)
from fleetform.bus.node import KeyRoutes
from fleetform.bus.signing import ConfigSigner
from fleetform.tools.mcapio import Run


class FleetClient:
    """Publishes configuration and watches sim/status on an open session; with a
    ``signer`` (the operator's key, a secured fleet) every message it publishes is signed."""

    def __init__(self, session: zenoh.Session, signer: ConfigSigner | None = None) -> None:
        self.session = session
        self.signer = signer
        self.status: SimStatus | None = None
        self._status_event = threading.Event()
        self._sub = session.declare_subscriber(keys.SIM_STATUS, self._on_status)
        self._pubs: dict[str, zenoh.Publisher] = {}
        self._seq: dict[str, int] = {}  # per key, as every publisher counts (docs/wire.md)

    def _on_status(self, sample: zenoh.Sample) -> None:
        try:
            self.status = decode(sample.payload.to_bytes(), SimStatus)
        except DecodeError:
            return
        self._status_event.set()

    def wait_status(self, timeout: float) -> SimStatus | None:
        self._status_event.wait(timeout)
        return self.status

    def fleet_status(self, timeout: float = 3.0) -> SimStatus:
        """The latest sim/status, or a clear error when no fleet answers."""
        st = self.wait_status(timeout)
        if st is None:
            raise ValueError(f"no fleet answers (no sim/status within {timeout:.0f} s): start "
                             "one with 'fleet up', or check --connect")
        return st

    def sim_time(self, timeout: float = 3.0) -> float:
        return self.fleet_status(timeout).t

    def sign(self, msgs: Iterable[ConfigMessage]) -> None:
        """Sign ``msgs`` in place (nothing without a signer), before anyone serves them."""
        if self.signer is not None:
            for m in msgs:
                self.signer.sign(m)

    def publish(self, msgs: Iterable[ConfigMessage]) -> None:
        msgs = list(msgs)
        self.sign(msgs)
        for m in msgs:
            key = config_kind(m).key
            pub = self._pubs.get(key)
            if pub is None:
                pub = self._pubs[key] = self.session.declare_publisher(
                    key, congestion_control=zenoh.CongestionControl.BLOCK)
            m.seq = self._seq[key] = self._seq.get(key, 0) + 1
            m.stamp = time.time_ns()
            pub.put(encode(m))


class StateLog:
    """Collects every agent's view (every 10th state: ``fleet/<id>/view``) for the progress
    line and the end-of-run summary.

    Views, not states: a hundred agents' 100 Hz states would cost the launcher a large part
    of a core. Only the raw bytes are kept (decoding happens when asked)."""

    def __init__(self, session: zenoh.Session, n: int) -> None:
        self.n = n
        self._raw: list[tuple[str, bytes]] = []  # (key, payload) as heard
        self._latest_raw: dict[str, bytes] = {}
        self.lock = threading.Lock()
        # A ring channel drained by ``poll`` (no Python callback per message); the caller
        # polls often enough (every 0.1 s is 30x margin at 3 agents x 1000 ticks/s).
        self._closed = False
        self._sub = session.declare_subscriber(keys.ALL_VIEWS,
                                               zenoh.handlers.RingChannel(100_000))
        self._routes = KeyRoutes(session)

    def poll(self) -> None:
        if self._closed:
            return
        with self.lock:
            while (sample := self._sub.try_recv()) is not None:
                b = sample.payload.to_bytes()
                key = str(sample.key_expr)
                self._raw.append((key, b))
                self._routes.seen(key)
                self._latest_raw[key] = b

    @property
    def latest(self) -> dict[int, State]:
        self.poll()
        out = {}
        for key, b in list(self._latest_raw.items()):
            st = own_state(key, b)
            if st is not None:
                out[st.id] = st
        return out

    def close(self) -> None:
        """Take what is left, and stop listening (before the session closes)."""
        self.poll()
        self._closed = True
        self._sub.undeclare()

    def run(self, configs: list[ConfigMessage]) -> Run:
        """What was heard, as a Run (the shape a recording is read into), with the
        configuration messages the fleet flew: the input of the phase table."""
        self.poll()
        run = Run()
        for key, b in list(self._raw):
            st = own_state(key, b)
            if st is not None:
                run.states.setdefault(st.tick, {})[st.id] = st
        for m in configs:
            getattr(run, config_kind(m).plural).append(m)
        return run

"""Shared test helpers: free loopback ports, daemons in their own process groups (always
killed by PID at teardown), and a Zenoh session that watches a fleet."""

from __future__ import annotations

import threading
import time

import pytest
import zenoh

from fleetform.bus import keys
from fleetform.bus.messages import DecodeError, SimStatus, State, decode
from fleetform.bus.session import make_config
from fleetform.tools.harness import Supervisor, module_argv
from fleetform.tools.harness import free_port as free_port  # re-exported for the tests
from fleetform.tools.mcapio import records

FLEET = module_argv("tools.cli")  # the fleet command, as this interpreter runs it


def replay_rate(recording, seconds: float, fastest: float) -> str:
    """The ``fleet replay --rate`` that spreads a recording over about ``seconds`` of wall
    time (at most ``fastest``). A replay keeps the recorded wall timing, and a lockstep
    flight is recorded in a few seconds, fewer the faster lockstep runs."""
    logged = [r.log_time for r in records(recording)]
    return f"{min(fastest, (logged[-1] - logged[0]) / 1e9 / seconds):.4f}"

@pytest.fixture(autouse=True, scope="session")
def temp_files_under_pytests_base(tmp_path_factory):
    """What the processes a test starts put in their temp directory (``fleet up`` keeps its
    process logs in a fresh one when given no ``--log-dir``) goes under pytest's base
    temp, which pytest prunes, not loose in /tmp run after run."""
    base = tmp_path_factory.mktemp("tmpdir")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("TMPDIR", str(base))
        yield base


class Procs(Supervisor):
    """Processes started by a test, under the fleet harness: own session (process group),
    logs in the test's tmp_path, stopped by PID at teardown (also on failure)."""


@pytest.fixture
def procs(tmp_path):
    ps = Procs(tmp_path)
    try:
        yield ps
    finally:
        ps.stop()


class Watcher:
    """A peer session on a fleet's meeting point that keeps every state and status."""

    def __init__(self, endpoint: str, secure: str | None = None) -> None:
        """``secure``: a profile directory; the watcher then holds its viewer identity."""
        conf = make_config(connect=[endpoint], tls=bool(secure),
                           config_file=f"{secure}/viewer.json5" if secure else None)
        self.session = zenoh.open(conf)
        self.lock = threading.Lock()
        self.states: dict[int, dict[int, State]] = {}  # tick -> id -> state
        self.latest: dict[int, State] = {}
        self.status: SimStatus | None = None
        self.session.declare_subscriber(keys.ALL_STATES, self._on_state)
        self.session.declare_subscriber(keys.SIM_STATUS, self._on_status)

    def _on_state(self, sample):
        try:
            st = decode(sample.payload.to_bytes(), State)
        except DecodeError:
            return
        with self.lock:
            self.states.setdefault(st.tick, {})[st.id] = st
            self.latest[st.id] = st

    def _on_status(self, sample):
        try:
            self.status = decode(sample.payload.to_bytes(), SimStatus)
        except DecodeError:
            pass

    def wait_connected(self, timeout: float = 15.0) -> None:
        self.wait_for(lambda: len(list(self.session.info.routers_zid())) > 0, timeout,
                      "a router on the meeting point")

    def wait_agents(self, ids, timeout: float = 60.0) -> None:
        """Until every agent of ``ids`` publishes states. A change reaches the agents live
        when it is published (a later one takes it from the others as it starts), so a test
        that counts "applied by N/N" waits for all N first: in a slow hour the third host of
        a fleet was not up yet, and the scenario said "applied by 4/4"."""
        want = set(ids)
        self.wait_for(lambda: want <= set(self.latest), timeout,
                      f"states from agents {sorted(want)}")

    def wait_for(self, pred, timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if pred():
                return
            time.sleep(0.05)
        raise AssertionError(f"timed out after {timeout} s waiting for {what}")

    def close(self) -> None:
        self.session.close()


@pytest.fixture
def watcher_factory():
    made = []

    def make(endpoint: str, secure: str | None = None) -> Watcher:
        w = Watcher(endpoint, secure)
        made.append(w)
        return w

    yield make
    for w in made:
        w.close()

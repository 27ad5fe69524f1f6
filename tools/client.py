"""A tool's view of a running fleet: sim clock, known configuration, publishing changes,
and collecting agent states for a summary."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterable

import numpy as np
import zenoh

from bus import keys
from bus.messages import (
    ConfigMessage,
    DecodeError,
    SimStatus,
    State,
    decode,
    encode,
)

KEY_OF = {"Topology": keys.TOPOLOGY, "Formation": keys.FORMATION, "Reference": keys.REFERENCE,
          "Faults": keys.FAULTS}


class FleetClient:
    """Publishes configuration and watches sim/status on an open session."""

    def __init__(self, session: zenoh.Session) -> None:
        self.session = session
        self.status: SimStatus | None = None
        self._status_event = threading.Event()
        self._sub = session.declare_subscriber(keys.SIM_STATUS, self._on_status)
        self._pubs: dict[str, zenoh.Publisher] = {}
        self._seq = 0

    def _on_status(self, sample: zenoh.Sample) -> None:
        try:
            self.status = decode(sample.payload.to_bytes(), SimStatus)
        except DecodeError:
            return
        self._status_event.set()

    def wait_status(self, timeout: float) -> SimStatus | None:
        self._status_event.wait(timeout)
        return self.status

    def sim_time(self, timeout: float = 3.0) -> float:
        st = self.wait_status(timeout)
        if st is None:
            raise ValueError(f"no fleet answers (no sim/status within {timeout:.0f} s): start "
                             "one with 'fleet up', or check --connect")
        return st.t

    def publish(self, msgs: Iterable[ConfigMessage]) -> None:
        for m in msgs:
            key = KEY_OF[type(m).__name__]
            pub = self._pubs.get(key)
            if pub is None:
                pub = self._pubs[key] = self.session.declare_publisher(
                    key, congestion_control=zenoh.CongestionControl.BLOCK)
            self._seq += 1
            m.seq = self._seq
            m.stamp = time.time_ns()
            pub.put(encode(m))


class StateLog:
    """Collects every agent's published state (for end-of-run summaries).

    The callback only keeps the raw bytes (decoding happens when asked), so watching a
    fast lockstep run costs its processes as little CPU as possible."""

    def __init__(self, session: zenoh.Session, n: int) -> None:
        self.n = n
        self._raw: list[bytes] = []
        self._latest_raw: dict[str, bytes] = {}
        self.lock = threading.Lock()
        # A ring channel drained by ``poll`` (no Python callback per message); the caller
        # polls often enough (every 0.1 s is 30x margin at 3 agents x 1000 ticks/s).
        self._sub = session.declare_subscriber(keys.ALL_STATES,
                                               zenoh.handlers.RingChannel(100_000))

    def poll(self) -> None:
        with self.lock:
            while (sample := self._sub.try_recv()) is not None:
                b = sample.payload.to_bytes()
                self._raw.append(b)
                self._latest_raw[str(sample.key_expr)] = b

    @property
    def latest(self) -> dict[int, State]:
        self.poll()
        out = {}
        for b in list(self._latest_raw.values()):
            try:
                st = decode(b, State)
            except DecodeError:
                continue
            out[st.id] = st
        return out

    def series(self) -> tuple[np.ndarray, np.ndarray, list[dict[int, State]]]:
        """(t (T,), positions (T, n, 3), rows) over the ticks where every agent reported."""
        self.poll()
        by_tick: dict[int, dict[int, State]] = {}
        for b in list(self._raw):
            try:
                st = decode(b, State)
            except DecodeError:
                continue
            by_tick.setdefault(st.tick, {})[st.id] = st
        ticks = sorted(k for k, row in by_tick.items() if len(row) == self.n)
        rows = [by_tick[k] for k in ticks]
        t = np.array([row[0].t for row in rows])
        pos = np.array([[row[i].pos for i in range(self.n)] for row in rows]).reshape(-1,
                                                                                      self.n, 3)
        return t, pos, rows


def phase_table(t: np.ndarray, err: np.ndarray, phases: list[tuple[str, float]],
                end: float) -> list[dict]:
    """Per phase: formation error at its end, max over its last 5 s, time to reach 1 cm."""
    rows = []
    for k, (name, t0) in enumerate(phases):
        if t0 >= end:
            break  # a shortened run did not reach it
        t1 = min(phases[k + 1][1] if k + 1 < len(phases) else end, end)
        sel = (t >= t0) & (t < t1) & np.isfinite(err)
        if not sel.any():
            rows.append({"phase": name, "start": t0, "end_error": float("nan"),
                         "max_last5": float("nan"), "t_1cm": None})
            continue
        tt, ee = t[sel], err[sel]
        last5 = tt >= max(t1 - 5.0, t0)
        below = np.flatnonzero(ee < 0.01)
        settled = None
        if below.size:
            # first time after which it stays below 1 cm
            above = np.flatnonzero(ee >= 0.01)
            k_set = 0 if not above.size else above[-1] + 1
            settled = float(tt[k_set] - t0) if k_set < len(tt) else None
        rows.append({"phase": name, "start": t0, "end_error": float(ee[-1]),
                     "max_last5": float(ee[last5].max()) if last5.any() else float("nan"),
                     "t_1cm": settled})
    return rows

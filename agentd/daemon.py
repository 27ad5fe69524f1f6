"""``agentd --id K``: one agent as its own process.

Receive (sensor, neighbour states, configuration) -> ``AgentCore.step`` -> publish
(``fleet/K/cmd`` then ``fleet/K/state``; every k-th state also on ``fleet/K/view``). Zenoh
callbacks only decode, validate and hand over; the control step runs in the main thread.
What it knows of its neighbours is a ``NeighbourTracker`` (agentd/neighbours.py).
"""

from __future__ import annotations

import argparse
import logging
import queue
import threading
import time
from dataclasses import dataclass

import msgspec
import zenoh

from fleetform.agentd.core import AgentCore
from fleetform.agentd.neighbours import NeighbourTracker
from fleetform.bus import keys
from fleetform.bus.messages import (
    CONFIG_KINDS,
    ConfigHeld,
    DecodeError,
    Sensor,
    State,
    decode,
    encode,
)
from fleetform.bus.node import (
    Rejects,
    Stopper,
    cli_main,
    decode_config,
    fetch_configs,
    serve_configs,
    setup_logging,
    wait_linked,
)
from fleetform.bus.session import add_zenoh_args, config_from_args, meeting_point
from fleetform.control.backstepping import Gains, gains_from

LOCKSTEP_WAIT = 3.0  # s of wall time to wait for a live neighbour's previous-tick state
# (a dead one leaves the live set within ms; one that missed a tick is not waited for again)
RING = 64  # neighbour states zenoh buffers per neighbour between two ticks


@dataclass
class AgentSettings:
    """What ``agentd`` runs with, from its command line."""

    id: int
    control_hz: float
    gains: Gains
    view_every: int
    log_level: str
    zenoh: zenoh.Config
    meeting: str

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> AgentSettings:
        if args.id < 0:
            raise ValueError(f"--id must be >= 0, got {args.id}")
        if args.control_hz <= 0:
            raise ValueError("--control-hz must be > 0")
        if args.view_every < 0:
            raise ValueError(f"--view-every must be >= 0, got {args.view_every}")
        return cls(id=args.id, control_hz=args.control_hz,
                   gains=gains_from(args.gains, args.gain), view_every=args.view_every,
                   log_level=args.log_level, zenoh=config_from_args(args),
                   meeting=meeting_point(args))


class Agent:
    """One agent on an open session: every zenoh entity it uses is declared in
    ``_declare``; ``run`` is its loop."""

    def __init__(self, session: zenoh.Session, cfg: AgentSettings, stopper: Stopper) -> None:
        self.id = cfg.id
        self.cfg = cfg
        self.session = session
        self.stopper = stopper
        self.log = setup_logging(f"agentd[{self.id}]", cfg.log_level)
        self.core = AgentCore(self.id, cfg.gains, control_hz=cfg.control_hz)
        self.neighbours = NeighbourTracker(self.id, cfg.control_hz)
        self.lock = threading.Condition()
        self.sensors: queue.SimpleQueue[Sensor] = queue.SimpleQueue()
        self.simd_live = False
        self.last_sensor_seq = 0
        self.rejects = Rejects(self.log)
        self.state_subs: dict[int, zenoh.Subscriber] = {}
        self._subs_key: tuple | None = None
        self._last_tick_wall: float | None = None
        self._period: float | None = None
        self._period_var = 0.0
        self._view_seq = 0
        self._held_seq = 0
        self._t = 0.0

    # -- zenoh entities ------------------------------------------------------------------
    def _declare(self) -> None:
        sess = self.session
        self._subs = [
            sess.declare_subscriber(keys.sensor(self.id), self._on_sensor),
            *[sess.declare_subscriber(k.key, self._on_config) for k in CONFIG_KINDS],
            sess.liveliness().declare_subscriber(keys.AGENT_ALIVE, self._on_alive, history=True),
            sess.liveliness().declare_subscriber(keys.SIMD_ALIVE, self._on_alive, history=True),
        ]
        self._queryables = [*serve_configs(sess, self._known),
                            sess.declare_queryable(keys.config_held(self.id), self._on_held)]
        # BLOCK: a state is never lost to congestion (seq stays contiguous for recorders);
        # every fleetform subscriber drains into a channel, so none makes this wait long.
        self._pub_state = sess.declare_publisher(
            keys.state(self.id), express=True, priority=zenoh.Priority.INTERACTIVE_HIGH,
            congestion_control=zenoh.CongestionControl.BLOCK)
        self._pub_cmd = sess.declare_publisher(
            keys.cmd(self.id), express=True, priority=zenoh.Priority.REAL_TIME,
            congestion_control=zenoh.CongestionControl.BLOCK)
        # the view stream is a convenience copy: it yields to everything else and is
        # dropped rather than ever holding up the control loop
        self._pub_view = sess.declare_publisher(
            keys.view(self.id), priority=zenoh.Priority.DATA_LOW,
            congestion_control=zenoh.CongestionControl.DROP)

    def _declare_token(self) -> None:
        # the token says "ready": a lockstep simd waits for every agent's token before tick
        # 0, so it must not come before the link and the configuration are there (under
        # load, those took longer than simd's answer timeout and the first tick stalled)
        self.token = self.session.liveliness().declare_token(keys.agent_alive(self.id))

    def _subscribe_state(self, j: int) -> zenoh.Subscriber:
        return self.session.declare_subscriber(keys.state(j), zenoh.handlers.RingChannel(RING))

    # -- callbacks (zenoh threads): decode, validate, hand over ------------------------------
    def _on_sensor(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        try:
            s = decode(sample.payload.to_bytes(), Sensor)
        except DecodeError as exc:
            return self.rejects.reject(key, str(exc))
        if s.id != self.id:
            return self.rejects.reject(key, f"sensor for id {s.id}")
        with self.lock:
            if s.seq <= self.last_sensor_seq:
                return self.rejects.reject(key, f"seq {s.seq} after {self.last_sensor_seq}")
            self.last_sensor_seq = s.seq
        self.sensors.put(s)

    def _drain_states(self) -> None:
        """Move what the neighbour channels hold into the tracker (caller holds the lock).

        Neighbour states wait in zenoh's ring channels, not Python callbacks: a callback costs
        a thread wake-up per message, and that, not the control law, bounds lockstep speed."""
        faults = self.core.book.active("faults", self._t)
        for j, sub in self.state_subs.items():
            while (sample := sub.try_recv()) is not None:
                key = str(sample.key_expr)
                try:
                    st = decode(sample.payload.to_bytes(), State)
                except DecodeError as exc:
                    self.rejects.reject(key, str(exc))
                    continue
                why = f"state of id {st.id} on {key}" if st.id != j else \
                    self.neighbours.offer(st, faults)
                if why:
                    self.rejects.reject(key, why)

    def _on_config(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        kind = key.rsplit("/", 1)[-1]
        try:
            msg = decode_config(kind, sample.payload.to_bytes())
        except (DecodeError, KeyError) as exc:
            return self.rejects.reject(key, str(exc))
        with self.lock:
            why = self.core.book.add(msg)
        if why:
            self.rejects.reject(key, why)
        else:
            self.log.info("%s version %d received (applies at t=%.2f)", kind, msg.version,
                          msg.t_apply)

    def _on_alive(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        alive = sample.kind == zenoh.SampleKind.PUT
        with self.lock:
            if key == keys.SIMD_ALIVE:
                if alive != self.simd_live:
                    self.log.log(logging.INFO if alive else logging.WARNING,
                                 "simd is %s", "up" if alive else
                                 "gone: holding on, waiting for simd to come back")
                self.simd_live = alive
                if alive:
                    self.last_sensor_seq = 0  # a restarted simd counts from 1 again
                return
            j = keys.id_of(key)
            if j is None:
                return
            self.neighbours.alive(j, alive)
            if not alive:
                self.log.warning("agent %d is gone (liveliness)", j)
            self.lock.notify_all()

    # -- main loop -----------------------------------------------------------------------
    def _sync_subscriptions(self, t: float) -> None:
        """Listen to j exactly when an edge j -> self (active or pending) exists."""
        with self.lock:
            # recomputed only when the book changed or a pending topology became active
            key = (self.core.book.changes, self.core.book.active("topology", t))
            if key == self._subs_key:
                return
            self._subs_key = key
            wanted = self.core.book.wanted_neighbours(self.id, t)
        for j in wanted - set(self.state_subs):
            self.state_subs[j] = self._subscribe_state(j)
            with self.lock:
                self.neighbours.subscribed(j, time.monotonic())
            self.log.info("listening to agent %d", j)
        for j in set(self.state_subs) - wanted:
            self.state_subs.pop(j).undeclare()
            with self.lock:
                self.neighbours.unsubscribed(j)
            self.log.info("stopped listening to agent %d", j)

    def _neighbour_view(self, s: Sensor) -> dict[int, State]:
        """The in-neighbour states usable at this tick. Lockstep first waits (bounded) for
        every state a live neighbour published during the previous tick (simd says which)."""
        with self.lock:
            self._drain_states()
            if s.lockstep:
                deadline = time.monotonic() + LOCKSTEP_WAIT
                while self.neighbours.missing(s.answered, time.monotonic()) and \
                        time.monotonic() < deadline:
                    self.lock.wait(0.0002)
                    self._drain_states()
            return dict(self.neighbours.view(s.t))

    def run(self) -> int:
        self._declare()
        wait_linked(self.session, lambda: self.stopper.stopped, timeout=3.0)  # ask linked peers
        self._late_join()
        self._declare_token()
        threading.Thread(target=self._refetch_loop, name="late-join", daemon=True).start()
        self.log.info("agent %d up (meeting point %s)", self.id, self.cfg.meeting)
        last_wait_log = 0.0
        while not self.stopper.stopped:
            try:
                s = self.sensors.get(timeout=0.2)
            except queue.Empty:
                s = None
            if s is None:
                now = time.monotonic()
                if now - last_wait_log > 5.0:
                    last_wait_log = now
                    self.log.info("waiting for %s", self._waiting_for())
                self._sync_subscriptions(self._t)
                continue
            if not s.lockstep:
                # realtime: act on the newest sensor only (older ones are late). Lockstep
                # answers every sensor in order: simd may send two in one tick (a delayed one
                # falling due) and waits for both.
                while not self.sensors.empty():
                    s = self.sensors.get_nowait()
            self._tick(s)
        return 0

    def _loop_timing(self) -> tuple[float, float]:
        """EWMA of the loop period and its variance (wall clock), as (Hz, jitter ms)."""
        now = time.perf_counter()
        last, self._last_tick_wall = self._last_tick_wall, now
        if last is None:
            return 0.0, 0.0
        dt = now - last
        if self._period is None:
            self._period, self._period_var = dt, 0.0
        else:
            d = dt - self._period
            self._period += 0.05 * d
            self._period_var = 0.95 * (self._period_var + 0.05 * d * d)
        return 1.0 / max(self._period, 1e-6), self._period_var ** 0.5 * 1e3

    def _tick(self, s: Sensor) -> None:
        """One control tick: choose neighbour data, step the core, publish cmd then state."""
        loop_hz, jitter_ms = self._loop_timing()
        self._t = s.t
        self._sync_subscriptions(s.t)
        view = self._neighbour_view(s)
        with self.lock:
            cmd, st = self.core.step(s, view, stamp=time.time_ns())
        if self.rejects.counts:
            st.rejected = self.rejects.as_dict()
        st.lost = self.neighbours.lost()
        st.loop_hz, st.loop_jitter_ms = min(loop_hz, 1e6), min(jitter_ms, 1e6)
        # command first: it closes the vehicle's loop; neighbours wait for the state if needed
        self._pub_cmd.put(encode(cmd))
        self._pub_state.put(encode(st))
        if self.cfg.view_every and st.tick % self.cfg.view_every == 0:
            # by tick, not wall time, so lockstep recordings stay the same run after run
            self._view_seq += 1
            self._pub_view.put(encode(msgspec.structs.replace(st, seq=self._view_seq)))

    def _late_join(self) -> None:
        """Fetch the configuration the fleet already agreed on from its peers."""
        for kind, msgs in fetch_configs(self.session, timeout=0.5).items():
            with self.lock:
                before = self.core.book.changes
                for m in msgs:
                    self.core.book.add(m)
                new = self.core.book.changes > before
            if new:
                self.log.info("late join: got %s up to version %d", kind, msgs[-1].version)

    def _refetch_loop(self) -> None:
        """While topology or formation is still unknown (peers not linked yet at start, or
        nobody running), ask again every second; off the control thread."""
        while not self.stopper.event.wait(1.0):
            with self.lock:
                missing = self.core.book.active("topology", 1e9) is None or \
                    self.core.book.active("formation", 1e9) is None
            if missing:
                try:
                    self._late_join()
                except zenoh.ZError:
                    return  # session closed

    def _on_held(self, query: zenoh.Query) -> None:
        """Which configuration versions this agent holds (fleet/<id>/config)."""
        with self.lock:
            held = {k: [m.version for m in ms] for k, ms in self.core.book.messages.items()}
            self._held_seq += 1
            msg = ConfigHeld(seq=self._held_seq, t=self._t, stamp=time.time_ns(), id=self.id,
                             versions=held)
        try:
            query.reply(keys.config_held(self.id), encode(msg))
        except zenoh.ZError:
            pass  # the asker is gone

    def _known(self, kind: str) -> list:
        with self.lock:
            return list(self.core.book.messages[kind])

    def _waiting_for(self) -> str:
        what = []
        if not self.simd_live:
            what.append(f"simd (no sensor on {keys.sensor(self.id)}; is a fleet running at "
                        f"{self.cfg.meeting}? start one with 'fleet up' or 'fleet router' + "
                        "'simd')")
        else:
            what.append(f"sensor data on {keys.sensor(self.id)} (does simd have vehicle "
                        f"{self.id}? see 'simd -n')")
        with self.lock:
            if self.core.book.active("formation", 1e9) is None:
                what.append("a formation on fleet/formation")
            if self.core.book.active("topology", 1e9) is None:
                what.append("a topology on fleet/topology")
        return "; ".join(what)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="agentd",
        description="One fleetform agent: reads fleet/<id>/sensor, listens to its "
                    "in-neighbours' fleet/<j>/state (edges j -> id of fleet/topology), runs "
                    "the backstepping consensus controller and publishes fleet/<id>/cmd and "
                    "fleet/<id>/state (and every 10th state on fleet/<id>/view).")
    p.add_argument("--id", type=int, required=True, help="this agent's id (0, 1, ...)")
    p.add_argument("--control-hz", type=float, default=100.0,
                   help="control rate used for the desired-angle rate (default 100)")
    p.add_argument("--gains", action="append", default=[], metavar="FILE.toml",
                   help="gains file (see fleetform.control.backstepping.Gains)")
    p.add_argument("--gain", action="append", default=[], metavar="NAME=VALUE",
                   help="override one gain, e.g. --gain att_a1=20 (repeatable)")
    p.add_argument("--view-every", type=int, default=10, metavar="TICKS",
                   help="also publish every TICKS-th state on fleet/<id>/view for viewers "
                        "such as fleet dash (default 10: 10 Hz at 100 Hz control; 0 = off)")
    p.add_argument("--log-level", default="info", choices=["debug", "info", "warning"])
    add_zenoh_args(p)
    return p


def run(cfg: AgentSettings) -> int:
    stopper = Stopper()
    with zenoh.open(cfg.zenoh) as session:
        return Agent(session, cfg, stopper).run()


def main(argv: list[str] | None = None) -> int:
    return cli_main(lambda args: run(AgentSettings.from_args(args)), build_parser(), argv)


if __name__ == "__main__":
    raise SystemExit(main())

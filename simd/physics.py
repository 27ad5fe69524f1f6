"""The fleet's physics, without I/O: vehicles, held inputs, ticks, the onboard failsafe.

simd's daemon loop and the in-process fleet (tools/offline.py) both drive this one class,
so a lockstep run over Zenoh and an in-process run integrate exactly the same numbers.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence

import numpy as np

from fleetform.bus.faults import LinkSet, faults_on
from fleetform.bus.messages import Command, Faults, Sensor, VehicleSnapshot
from fleetform.control.vehicle import STATE_SIZE, VehicleParams, X, Z
from fleetform.simd.model import accelerations, rk4_hold

FAILSAFE_AFTER = 0.5  # s of sim time without a command before the vehicle lands itself

# (state row of 12, landed) -> (U1, U2, U3, U4): the vehicle's own controller when its agent
# is silent (fleetform.control.failsafe.LevelDescent)
Failsafe = Callable[[Sequence[float], bool], tuple[float, float, float, float]]


class Physics:
    """N vehicles of the paper's model on a ground plane, advanced one control tick at a time.

    Between ticks each vehicle flies the last command it received (zero-order hold). A
    vehicle that has heard no command for ``FAILSAFE_AFTER`` s of sim time flies the
    ``failsafe`` controller it was handed instead (without one it keeps its last input).
    """

    def __init__(self, spawn: Iterable[tuple[float, float]] | np.ndarray,
                 params: VehicleParams | None = None, control_hz: float = 100.0,
                 physics_hz: float = 1000.0, failsafe: Failsafe | None = None) -> None:
        spawn = np.asarray(list(spawn) if not isinstance(spawn, np.ndarray) else spawn, float)
        self.n = len(spawn)
        self.params = params or VehicleParams()
        self._prm = self.params.as_array()
        self.control_hz = float(control_hz)
        self.physics_hz = float(physics_hz)
        self.substeps = max(1, round(physics_hz / control_hz))
        self.dt = 1.0 / (self.control_hz * self.substeps)
        self.states = np.zeros((self.n, STATE_SIZE))
        self.states[:, X:X + 2] = spawn[:, :2]
        self.inputs = np.zeros((self.n, 4))
        self.landed = np.ones(self.n, dtype=np.bool_)
        self.acc = np.zeros((self.n, 3))
        self.tick = 0
        # a plain list: the failsafe check below runs every tick, and numpy's min over a
        # handful of ints cost simd about 10 us of each lockstep tick (py-spy, N = 3)
        self.last_cmd_tick = [-10**9] * self.n
        self.failsafe = np.zeros(self.n, dtype=np.bool_)
        self._failsafe = failsafe
        self._seq = [0] * self.n  # per-vehicle sensor seq (per key)

    @property
    def t(self) -> float:
        return self.tick / self.control_hz

    def apply(self, cmd: Command) -> bool:
        """Hold ``cmd`` from now on. False for an unknown vehicle (the caller counts it)."""
        if not 0 <= cmd.id < self.n:
            return False
        self.inputs[cmd.id] = cmd.u
        self.last_cmd_tick[cmd.id] = self.tick
        self.failsafe[cmd.id] = False
        return True

    def resume(self, snaps: Iterable[VehicleSnapshot]) -> list[int]:
        """Continue vehicles from their agents' snapshots (a restarted simd): each one's
        state and held inputs as they were; the clock at the newest snapshot's tick. The
        others stay where they are (on the ground at their spawn). The vehicles resumed."""
        done = []
        snaps = [s for s in snaps if 0 <= s.id < self.n]
        for s in snaps:
            self.states[s.id] = (*s.pos, *s.vel, *s.att, *s.rate)
            self.inputs[s.id] = s.u
            self.landed[s.id] = s.landed
            done.append(s.id)
        if snaps:
            self.tick = max(s.tick for s in snaps)
            for v in done:  # as if its last command had just been applied
                self.last_cmd_tick[v] = self.tick
            accelerations(self.states, self.inputs, self._prm, self.landed, self.acc)
        return sorted(done)

    def warm_up(self) -> None:
        """Load (or compile) the numba kernels now, on scratch copies of the fleet: the first
        call costs about half a second here, which must not land in a run's first tick."""
        states, acc, landed = self.states.copy(), self.acc.copy(), self.landed.copy()
        rk4_hold(states, self.inputs.copy(), self._prm, self.dt, 1, landed)
        accelerations(states, self.inputs, self._prm, landed, acc)

    def _run_failsafe(self) -> None:
        limit = FAILSAFE_AFTER * self.control_hz
        if not self.n or self.tick - min(self.last_cmd_tick) <= limit:
            return  # every vehicle heard a command lately (the usual tick: one min)
        for v, last in enumerate(self.last_cmd_tick):
            if self.tick - last <= limit:
                continue
            self.failsafe[v] = True
            if self._failsafe is not None:
                self.inputs[v] = self._failsafe(self.states[v].tolist(), bool(self.landed[v]))

    def advance(self) -> None:
        """Integrate one control tick (``substeps`` RK4 steps) with the held inputs."""
        self._run_failsafe()
        rk4_hold(self.states, self.inputs, self._prm, self.dt, self.substeps, self.landed)
        accelerations(self.states, self.inputs, self._prm, self.landed, self.acc)
        self.tick += 1

    def sensor(self, v: int, stamp: int = 0) -> Sensor:
        """Vehicle v's measured state at the current tick."""
        return self._sensor(v, self.states[v].tolist(), self.acc[v].tolist(),
                            bool(self.landed[v]), bool(self.failsafe[v]), stamp)

    def sensors(self, vehicles: Iterable[int], stamp: int = 0, lockstep: bool = False
                ) -> list[Sensor]:
        """The measured state of each of ``vehicles`` at the current tick, in that order
        (the arrays turned into plain floats once for all, not once per vehicle), marked
        with the clock they are sent under."""
        states, acc = self.states.tolist(), self.acc.tolist()
        landed, failsafe = self.landed.tolist(), self.failsafe.tolist()
        return [self._sensor(v, states[v], acc[v], landed[v], failsafe[v], stamp, lockstep)
                for v in vehicles]

    def _sensor(self, v: int, s: list[float], a: list[float], landed: bool, failsafe: bool,
                stamp: int, lockstep: bool = False) -> Sensor:
        # plain floats: msgspec encodes them exactly
        self._seq[v] += 1
        return Sensor(seq=self._seq[v], t=self.t, stamp=stamp, id=v, tick=self.tick,
                      pos=(s[0], s[1], s[2]), vel=(s[3], s[4], s[5]), acc=(a[0], a[1], a[2]),
                      att=(s[6], s[7], s[8]), rate=(s[9], s[10], s[11]), landed=landed,
                      failsafe=failsafe, lockstep=lockstep)

    def positions(self) -> np.ndarray:
        return self.states[:, X:Z + 1].copy()


def _by_id(msg: Sensor | Command) -> int:
    return msg.id


class SensorLinks:
    """The sensor links simd -> agent v through the link layer: a lost sensor never reaches
    its agent, a delayed one is published when it falls due (with its own, older tick)."""

    def __init__(self) -> None:
        self.links = LinkSet("sensor", None, peers_send=False)

    def send(self, sensors: list[Sensor], faults: Faults | None, t: float) -> list[Sensor]:
        """Offer this tick's sensors; return every sensor due now, vehicle by vehicle."""
        if not self.links.pending() and not faults_on(faults, "sensor") and \
                all(s.t <= t + 1e-9 for s in sensors):
            # no fault on sensor links and nothing delayed: each link would give its sensor
            # back at once
            return sorted(sensors, key=_by_id)
        for s in sensors:
            self.links.offer(s.id, s, s.seq, s.t, faults)
        return self.links.due(t)

    def lost(self) -> dict[int, int]:
        return self.links.lost()


class CommandLinks:
    """The command links agent v -> simd through the link layer (bus/faults.py): a lost
    command leaves the vehicle on its previous input, a delayed one applies when due."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.links = LinkSet("cmd", None)
        # offered with no fault on command links to a link holding nothing: what that link
        # would give back once due, without its heap
        self._clear: list[Command] = []

    def offer(self, cmd: Command, faults: Faults | None) -> None:
        if 0 <= cmd.id < self.n:
            if not self.links.holds(cmd.id) and not faults_on(faults, "cmd"):
                self._clear.append(cmd)
                return
            self.links.offer(cmd.id, cmd, cmd.seq, cmd.t, faults)

    def due(self, t: float) -> list[Command]:
        """Commands to hold from sim time t on (a command answers the tick it was computed
        for: without faults it is due at once), vehicle by vehicle."""
        out: list[Command] = []
        if self._clear:
            clear, self._clear = self._clear, []
            for c in clear:
                if c.t <= t + 1e-9:
                    out.append(c)
                else:  # not due yet (a restarted simd's clock): into its link
                    self.links.offer(c.id, c, c.seq, c.t, None)
        out.extend(self.links.due(t))
        # vehicle by vehicle; stable, and a vehicle's clear commands are older than any its
        # link holds
        return sorted(out, key=_by_id)

    def lost(self) -> dict[int, int]:
        return self.links.lost()


def random_spawn(n: int, seed: int, area: float) -> np.ndarray:
    """n ground positions uniform in [-area, area]^2, at least 0.5 m apart (seeded)."""
    rng = np.random.default_rng(seed)
    pts: list[np.ndarray] = []
    while len(pts) < n:
        p = rng.uniform(-area, area, size=2)
        if all(np.linalg.norm(p - q) >= 0.5 for q in pts):
            pts.append(p)
    return np.array(pts)


def spawn_from(spec: Mapping[int, tuple[float, float]] | None, n: int, seed: int,
               area: float) -> np.ndarray:
    if spec:
        return np.array([spec[i] for i in range(n)], float)
    return random_spawn(n, seed, area)

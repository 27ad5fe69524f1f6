"""Second-order backstepping (paper eq. 5-13, corrected in docs/control-law.md section 2) and the
position-to-attitude mapping (eq. 14-16, section 3).

For eta1' = eta2, eta2' = f + h u tracking eta_d(t):

    e1 = eta_d - eta1,   v = eta_d' + a1 e1   (eq. 7, keeping eta_d'),   e2 = eta2 - v
    u  = (eta_d'' - a1 (e2 + a1 e1) - f + e1 - a2 e2) / h                 (eq. 10)
    V  = (e1^2 + e2^2) / 2,   V' = -a1 e1^2 - a2 e2^2 <= 0                  (eq. 11)
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping, Sequence
from typing import Any

import msgspec

from fleetform.control.vehicle import VehicleParams


class Gains(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Every gain of the agent's controller. Defaults converge (docs/control-law.md section 2).

    The paper prints alpha_i = 5 everywhere with no desired-angle rate; that diverges
    (tests/agentd/test_paper_gains.py documents it). Attitude loops need to be faster than
    the position loop they serve.
    """

    alt_a1: float = 5.0  # altitude, eq. 12
    alt_a2: float = 5.0
    att_a1: float = 20.0  # roll and pitch, eq. 13
    att_a2: float = 20.0
    yaw_a1: float = 20.0
    yaw_a2: float = 20.0
    pos_a1: float = 5.0  # consensus backstepping, eq. 31 and 38
    # a2 = 3, not 5: same no-fault figures, and the only value we measured that keeps the
    # holds below a millimetre under 100 ms delay + 30 % loss (docs/faults.md)
    pos_a2: float = 3.0
    rate_feedforward: bool = True  # eta_d' in the attitude loop (finite-differenced)
    rate_ff_max: float = 2.0  # rad/s: clamp on that finite difference (tilt overshoot
    # after a switch: 57 deg unclamped, 48 deg at 2 rad/s, same convergence)
    tilt_max: float = math.radians(35.0)
    tilt_per_axis: bool = False  # clamp roll and pitch each to tilt_max (the tilt may reach 48)
    # rad/s: how fast the desired roll and pitch may change (inf: as the position loop asks).
    # A switch asks for the full tilt at once; followed at this rate the attitude loop keeps
    # the tilt within about 5 deg of tilt_max (docs/control-law.md)
    att_slew_max: float = math.inf
    thrust_max_g: float = 2.0  # U1 <= thrust_max_g * m * g
    law: str = "backstepping"  # or "tanh" (paper eq. 20-21, first order)
    tanh_k: float = 1.0  # tanh protocol: max speed, m/s
    tanh_kv: float = 3.0  # tanh protocol: velocity-loop gain, 1/s
    neighbour_acc: bool = True  # the S_a term of eq. 38
    # S_a from what the neighbours asked for ("commanded", State.acc_d) or what simd measured
    # ("measured", State.acc: it lags by their attitude loops, and that lag, compounded
    # around a directed ring, sustains an oscillation)
    neighbour_acc_source: str = "commanded"
    # any graph, any size (control-law.md section 4b): weights a_ij / d, b_i / d, and the
    # approach speed and the e1 coupling bounded (inf: the law as printed)
    degree_normalized: bool = True
    approach_speed_max: float = 2.0  # m/s
    coupling_max: float = 1.0  # m
    # share of the velocity and acceleration feed-forward (S_v, S_a of eq. 31 and 38) taken
    # from the neighbours; the rest is the reference's own r', r'' (every agent holds
    # fleet/reference). 1 is the paper's law. On a directed graph (a one-way edge) its
    # error gain along a string of agents is exactly 1, and a directed ring of 100 with one
    # pin diverged; below 1 the gain is below 1 at every frequency, at the cost of slower
    # switches (control-law.md section 5). A bidirectional graph keeps 1: a change there
    # crawls more slowly with less (the ring scenario at n = 100: 8.2 m from its circle at
    # the end, not 2.2 m)
    neighbour_feedforward: float = 1.0
    neighbour_feedforward_directed: float = 0.7
    stale_after: float = 0.5  # s: older neighbour data leaves the sums
    # Latency compensation (docs/control-law.md section 7; our measurements in docs/faults.md):
    # a neighbour's acceleration enters S_a (eq. 38) only from data at most
    # ``fresh_acc_ticks`` old (delayed accelerations fed forward close a loop with too little
    # phase margin), and a neighbour's position is predicted to now, p + v tau, only from
    # data at most ``predict_max_ticks`` old (it removes the error of loss and short delays;
    # predicting 100 ms-old data destabilises the holds).
    # How a neighbour's data of age tau is brought to now: "reference" carries it by the
    # reference's own motion over tau, p_j + r(t) - r(t - tau) (likewise v and a: exact in
    # steady state for a rigid formation following r); "kinematic" predicts p_j + v_j tau
    # for data at most predict_max_ticks old; "none" uses it as received.
    delay_model: str = "reference"
    latency_compensation: bool = True
    fresh_acc_ticks: float = 2.5
    predict_neighbours: bool = True
    predict_max_ticks: float = 6.5

    @classmethod
    def as_printed(cls, **overrides: Any) -> Gains:
        """The paper's law with only its typos corrected (docs/control-law.md sections 2-4):
        neighbour data used as received, measured accelerations fed forward, sums not
        normalised, no bound on approach speed or coupling, roll and pitch clamped each.
        The reference figures of section 6 are this law's."""
        base: dict[str, Any] = dict(latency_compensation=False, predict_neighbours=False,
                                    delay_model="none", degree_normalized=False,
                                    approach_speed_max=math.inf, coupling_max=math.inf,
                                    neighbour_acc_source="measured", tilt_per_axis=True,
                                    neighbour_feedforward_directed=1.0)
        return gains_with({**base, **overrides})

    def check(self) -> Gains:
        for name in self.__struct_fields__:
            v = getattr(self, name)
            if name in SHARES:
                if not 0.0 <= v <= 1.0:
                    raise ValueError(f"gain {name} must be between 0 and 1, got {v}")
            elif isinstance(v, float) and not (v > 0 and (math.isfinite(v) or name in LIMITS)):
                raise ValueError(f"gain {name} must be a positive finite number, got {v}")
        if self.neighbour_acc_source not in ("commanded", "measured"):
            raise ValueError("gain neighbour_acc_source must be 'commanded' or 'measured', "
                             f"got {self.neighbour_acc_source!r}")
        if self.delay_model not in ("reference", "kinematic", "none"):
            raise ValueError(f"gain delay_model must be 'reference', 'kinematic' or 'none', "
                             f"got {self.delay_model!r}")
        if self.law not in ("backstepping", "tanh"):
            raise ValueError(f"gain law must be 'backstepping' or 'tanh', got {self.law!r}")
        if not self.tilt_max < math.pi / 2:
            raise ValueError("tilt_max must be below pi/2")
        return self


# gains that are a share, 0..1 (0 allowed), and limits that may be inf (no limit)
SHARES = ("neighbour_feedforward", "neighbour_feedforward_directed")
LIMITS = ("approach_speed_max", "coupling_max", "att_slew_max")


def gains_with(overrides: Mapping[str, Any], base: Gains | None = None) -> Gains:
    """``base`` (default: the defaults) with some gains replaced, validated; ValueError with
    a one-line reason for an unknown name or a bad value."""
    raw = msgspec.structs.asdict(base) if base is not None else {}
    raw.update(overrides)
    try:
        return msgspec.convert(raw, Gains, strict=False).check()
    except msgspec.ValidationError as exc:
        raise ValueError(f"bad gains: {exc}") from None


def gains_from(files: Sequence[str], items: Sequence[str]) -> Gains:
    """Gains from TOML files and NAME=VALUE overrides (values parsed as TOML literals)."""
    return gains_with(options_from(files, items))


def options_from(files: Sequence[str], items: Sequence[str]) -> dict[str, Any]:
    """A controller's options from TOML files and NAME=VALUE overrides (values parsed as
    TOML literals; a value that is not one is kept as a string)."""
    raw: dict[str, Any] = {}
    for f in files:
        with open(f, "rb") as fh:
            raw.update(tomllib.load(fh))
    for item in items:
        name, sep, value = item.partition("=")
        if not sep:
            raise ValueError(f"--gain expects NAME=VALUE, got {item!r}")
        try:
            raw[name.strip()] = tomllib.loads(f"v = {value.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            raw[name.strip()] = value.strip()
    return raw


def backstepping_input(eta_d: float, eta_d_dot: float, eta_d_ddot: float, eta1: float,
                       eta2: float, f: float, h: float, a1: float, a2: float
                       ) -> tuple[float, float, float]:
    """u of eq. 10 (with the eta_d', eta_d'' feed-forward) and the errors (e1, e2)."""
    e1 = eta_d - eta1
    e2 = eta2 - (eta_d_dot + a1 * e1)
    u = (eta_d_ddot - a1 * (e2 + a1 * e1) - f + e1 - a2 * e2) / h
    return u, e1, e2


def lyapunov_rate(e1: float, e2: float, a1: float, a2: float) -> float:
    """V' of eq. 11 in closed loop."""
    return -a1 * e1 * e1 - a2 * e2 * e2


def altitude_thrust(z_d: float, z_d_dot: float, z_d_ddot: float, z: float, vz: float,
                    ph: float, th: float, gains: Gains, params: VehicleParams) -> float:
    """U1 of eq. 12 with the mass the paper drops: h = cos(th)cos(ph)/m, f = -g.

    cos(th)cos(ph) is kept above 0.5 (tilt is limited well below 60 deg anyway), and U1 is
    clamped to [0, thrust_max_g m g] (rotors cannot pull)."""
    c = max(math.cos(th) * math.cos(ph), 0.5)
    u, _, _ = backstepping_input(z_d, z_d_dot, z_d_ddot, z, vz, -params.g, c / params.m,
                                 gains.alt_a1, gains.alt_a2)
    return min(max(u, 0.0), gains.thrust_max_g * params.m * params.g)


def attitude_torques(ang_d: Sequence[float], ang_d_dot: Sequence[float],
                     ang: Sequence[float], rate: Sequence[float], gains: Gains,
                     params: VehicleParams) -> tuple[float, float, float]:
    """U2, U3, U4 of eq. 13 (roll, pitch, yaw), f and h from eq. 3."""
    p, q, r = rate
    om = params.omega
    f_ph = q * r * params.a_ph - params.b_x * q * om
    f_th = p * r * params.a_th - params.b_y * p * om
    f_ps = q * p * params.a_ps
    u2, _, _ = backstepping_input(ang_d[0], ang_d_dot[0], 0.0, ang[0], p, f_ph, params.l_ix,
                                  gains.att_a1, gains.att_a2)
    u3, _, _ = backstepping_input(ang_d[1], ang_d_dot[1], 0.0, ang[1], q, f_th, params.l_iy,
                                  gains.att_a1, gains.att_a2)
    u4, _, _ = backstepping_input(ang_d[2], ang_d_dot[2], 0.0, ang[2], r, f_ps, params.l_iz,
                                  gains.yaw_a1, gains.yaw_a2)
    return u2, u3, u4


def desired_attitude(ax: float, ay: float, u1: float, gains: Gains,
                     params: VehicleParams) -> tuple[float, float]:
    """(ph_d, th_d) of eq. 15-16 for a desired horizontal acceleration.

    Ux = ax m / U1, Uy = ay m / U1, th_d = asin(-Ux), ph_d = asin(Uy / cos th_d).

    The tilt limit bounds the tilt itself: since Ux^2 + Uy^2 = sin^2(tilt) for these angles
    (cos tilt = cos ph cos th), the vector (Ux, Uy) is scaled to length at most
    sin(tilt_max), its direction kept. (Clamping each asin argument alone, as the paper's
    note suggests, lets roll and pitch both reach the limit: a 47.8 deg tilt for a 35 deg
    limit.) With ``gains.tilt_per_axis`` the old per-axis clamp, for comparison."""
    thrust = max(u1, 0.5 * params.m * params.g)  # on the ground U1 ~ 0: map with hover thrust
    lim = math.sin(gains.tilt_max)
    ux = ax * params.m / thrust
    uy = ay * params.m / thrust
    if gains.tilt_per_axis:
        th_d = math.asin(min(max(-ux, -lim), lim))
        return math.asin(min(max(uy / math.cos(th_d), -lim), lim)), th_d
    norm = math.hypot(ux, uy)
    if norm > lim:
        ux, uy = ux * lim / norm, uy * lim / norm
    th_d = math.asin(-ux)
    ph_d = math.asin(min(max(uy / math.cos(th_d), -1.0), 1.0))
    return ph_d, th_d

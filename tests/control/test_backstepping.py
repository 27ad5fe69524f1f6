"""V' <= 0 along closed-loop trajectories of each backstepping channel (eq. 5-13)."""

import math

import numpy as np
import pytest

from fleetform.control.backstepping import (
    LIMITS,
    SHARES,
    Gains,
    altitude_thrust,
    backstepping_input,
    desired_attitude,
    lyapunov_rate,
)
from fleetform.control.vehicle import VehicleParams
from tests.integrate import rk4_step

P = VehicleParams()


def eta_d(t):  # a smooth reference with nonzero rate and acceleration
    return 0.3 * math.sin(1.3 * t), 0.39 * math.cos(1.3 * t), -0.507 * math.sin(1.3 * t)


def closed_loop(f_of, h, a1, a2, x0, T=5.0, dt=2e-4):
    """Integrate eta'' = f + h u with u of eq. 10 evaluated continuously (RK4)."""
    def rhs(t, x):
        d, dd, ddd = eta_d(t)
        u, _, _ = backstepping_input(d, dd, ddd, x[0], x[1], f_of(x), h, a1, a2)
        return np.array([x[1], f_of(x) + h * u])

    x, t, out = np.array(x0, float), 0.0, []
    for _ in range(int(T / dt)):
        d, dd, ddd = eta_d(t)
        _, e1, e2 = backstepping_input(d, dd, ddd, x[0], x[1], f_of(x), h, a1, a2)
        out.append((t, 0.5 * (e1 * e1 + e2 * e2), lyapunov_rate(e1, e2, a1, a2)))
        x = rk4_step(rhs, t, x, dt)
        t += dt
    return np.array(out)


# f, h of each channel from eq. 3 (other rates frozen at arbitrary values)
Q_, R_, P_ = 0.4, -0.3, 0.2
CHANNELS = {
    "altitude": (lambda x: -P.g, math.cos(0.1) * math.cos(0.05) / P.m, 5.0, 5.0),
    "roll": (lambda x: Q_ * R_ * P.a_ph - P.b_x * Q_ * P.omega, P.l_ix, 20.0, 20.0),
    "pitch": (lambda x: x[1] * R_ * P.a_th - P.b_y * x[1] * P.omega, P.l_iy, 20.0, 20.0),
    "yaw": (lambda x: Q_ * x[1] * P.a_ps, P.l_iz, 20.0, 20.0),
    "paper alpha=5": (lambda x: Q_ * R_ * P.a_ph, P.l_ix, 5.0, 5.0),
}


@pytest.mark.parametrize("name", sorted(CHANNELS))
@pytest.mark.parametrize("x0", [(1.0, 0.0), (-0.5, 2.0), (0.0, -3.0)])
def test_lyapunov_decreases_along_trajectory(name, x0):
    f, h, a1, a2 = CHANNELS[name]
    tr = closed_loop(f, h, a1, a2, x0)
    V, Vdot = tr[:, 1], tr[:, 2]
    assert np.all(Vdot <= 0.0)
    assert np.all(np.diff(V) <= 1e-12)  # V never increases
    # and its rate is eq. 11's -a1 e1^2 - a2 e2^2 (finite difference vs analytic)
    fd = np.gradient(V, tr[:, 0])
    assert np.allclose(fd[5:-5], Vdot[5:-5], rtol=1e-3, atol=1e-6)
    assert V[-1] < 1e-6 * max(V[0], 1e-3)


def test_altitude_thrust_is_clamped_and_finite():
    g = Gains()
    assert altitude_thrust(100.0, 0, 0, 0, 0, 0, 0, g, P) == pytest.approx(2 * P.m * P.g)
    assert altitude_thrust(-100.0, 0, 0, 5, 0, 0, 0, g, P) == 0.0
    assert altitude_thrust(1.0, 0, 0, 1.0, 0, 0, 0, g, P) == pytest.approx(P.m * P.g)
    # upside down: the cos guard keeps it finite
    assert math.isfinite(altitude_thrust(1.0, 0, 0, 0.5, 0, math.pi, 0, g, P))


@pytest.mark.parametrize("ax,ay", [(0, 0), (1, -2), (1e6, 1e6), (-1e9, 3.0)])
def test_desired_attitude_within_tilt_limit(ax, ay):
    g = Gains()
    ph, th = desired_attitude(ax, ay, P.m * P.g, g, P)
    assert abs(ph) <= g.tilt_max + 1e-12 and abs(th) <= g.tilt_max + 1e-12


def test_desired_attitude_inverts_eq14():
    g = Gains()
    ph, th = desired_attitude(1.0, -0.5, P.m * P.g, g, P)
    assert -math.sin(th) * P.g == pytest.approx(1.0)
    assert math.cos(th) * math.sin(ph) * P.g == pytest.approx(-0.5)


def test_gains_check_rejects_nonsense():
    with pytest.raises(ValueError, match="att_a1"):
        Gains(att_a1=-1.0).check()
    with pytest.raises(ValueError, match="law"):
        Gains(law="pid").check()
    with pytest.raises(ValueError, match="neighbour_feedforward must be between 0 and 1"):
        Gains(neighbour_feedforward=1.5).check()
    assert Gains(neighbour_feedforward=0.0).check().neighbour_feedforward == 0.0
    with pytest.raises(ValueError, match="neighbour_feedforward_directed must be between"):
        Gains(neighbour_feedforward_directed=-0.1).check()
    with pytest.raises(ValueError, match="coupling_max must be a positive"):
        Gains(coupling_max=0.0).check()
    assert Gains(coupling_max=math.inf).check().coupling_max == math.inf
    with pytest.raises(ValueError, match="pos_a1 must be a positive finite"):
        Gains(pos_a1=math.inf).check()
    # the named exceptions are gains (a misspelt one would quietly check nothing)
    assert set(SHARES + LIMITS) <= set(Gains.__struct_fields__)

import math

import numpy as np
import pytest

from fleetform.control.failsafe import LevelDescent
from fleetform.simd.model import VehicleParams, derivative, rk4_hold
from fleetform.simd.physics import Physics, random_spawn

P = VehicleParams()


def test_derivative_is_eq3():
    rng = np.random.default_rng(0)
    s = rng.normal(size=12)
    s[2] = 1.0
    u = np.array([5.0, 0.1, -0.2, 0.05])
    d = derivative(s, u, P)
    ph, th = s[6], s[7]
    p, q, r = s[9:12]
    assert np.allclose(d[:3], s[3:6])
    assert d[3] == pytest.approx(-math.sin(th) * u[0] / P.m)
    assert d[4] == pytest.approx(math.cos(th) * math.sin(ph) * u[0] / P.m)
    assert d[5] == pytest.approx(math.cos(th) * math.cos(ph) * u[0] / P.m - P.g)
    assert d[9] == pytest.approx(q * r * P.a_ph - P.b_x * q * P.omega + P.l_ix * u[1])
    assert d[10] == pytest.approx(p * r * P.a_th - P.b_y * p * P.omega + P.l_iy * u[2])
    assert d[11] == pytest.approx(q * p * P.a_ps + P.l_iz * u[3])


def test_hover_is_an_equilibrium():
    s = np.zeros((2, 12))
    s[:, 2] = 1.0
    u = np.tile([P.m * P.g, 0, 0, 0], (2, 1)).astype(float)
    landed = np.zeros(2, dtype=np.bool_)
    rk4_hold(s, u, P.as_array(), 1e-3, 1000, landed)
    assert np.allclose(s[:, 2], 1.0) and np.allclose(s[:, [0, 1, 3, 4, 5]], 0.0)


def test_rk4_matches_closed_form_under_constant_torque():
    # roll channel alone: ph'' = (l/Ix) U2 with q = r = 0 gives ph = 0.5 (l/Ix) U2 t^2
    s = np.zeros((1, 12))
    s[0, 2] = 5.0
    u = np.array([[P.m * P.g, 0.2, 0.0, 0.0]])
    rk4_hold(s, u, P.as_array(), 1e-3, 500, np.zeros(1, dtype=np.bool_))
    assert s[0, 6] == pytest.approx(0.5 * P.l_ix * 0.2 * 0.5**2, rel=1e-9)


def test_vectorised_over_vehicles_matches_one_by_one():
    rng = np.random.default_rng(1)
    s = rng.normal(scale=0.2, size=(5, 12))
    s[:, 2] = 2.0
    u = np.c_[np.full(5, 5.0), rng.normal(scale=0.1, size=(5, 3))]
    all_at_once = s.copy()
    rk4_hold(all_at_once, u, P.as_array(), 1e-3, 10, np.zeros(5, dtype=np.bool_))
    for v in range(5):
        one = s[v:v + 1].copy()
        rk4_hold(one, u[v:v + 1], P.as_array(), 1e-3, 10, np.zeros(1, dtype=np.bool_))
        assert np.array_equal(one[0], all_at_once[v])


def test_ground_holds_a_vehicle_without_enough_thrust():
    ph = Physics([(1.0, 2.0)])
    ph.inputs[0] = (0.5 * P.m * P.g, 0.0, 0.3, 0.0)  # half hover thrust, some pitch torque
    ph.last_cmd_tick[:] = [10**9]  # no failsafe
    for _ in range(100):
        ph.advance()
    assert ph.landed[0] and ph.states[0, 2] == 0.0
    assert np.allclose(ph.states[0, :2], (1.0, 2.0)) and ph.states[0, 7] == 0.0


def test_takeoff_with_thrust():
    ph = Physics([(0.0, 0.0)])
    ph.inputs[0] = (1.2 * P.m * P.g, 0.0, 0.0, 0.0)
    ph.last_cmd_tick[:] = [10**9]
    for _ in range(100):
        ph.advance()
    # z = 0.5 * 0.2 g t^2 after 1 s
    assert not ph.landed[0] and ph.states[0, 2] == pytest.approx(0.1 * P.g, rel=1e-6)


def test_failsafe_lands_a_silent_vehicle():
    ph = Physics([(0.0, 0.0)], failsafe=LevelDescent())
    ph.states[0, 2] = 2.0
    ph.landed[:] = False
    ph.inputs[0] = (P.m * P.g, 0.0, 0.0, 0.0)
    for _ in range(40):  # 0.4 s: still flying its last command
        ph.last_cmd_tick[0] = ph.tick
        ph.advance()
    assert not ph.failsafe[0]
    zs = []
    for _ in range(int(10 * ph.control_hz)):  # silent from now on
        ph.advance()
        zs.append(ph.states[0, 2])
    assert ph.failsafe[0] and ph.landed[0]
    assert max(zs) < 2.05 and np.all(np.diff(zs) <= 1e-3)  # descends, never climbs
    assert np.allclose(ph.inputs[0], 0.0)  # motors cut on the ground


def test_without_a_failsafe_a_silent_vehicle_keeps_its_last_input():
    ph = Physics([(0.0, 0.0)])
    ph.states[0, 2] = 2.0
    ph.landed[:] = False
    ph.inputs[0] = (P.m * P.g, 0.0, 0.0, 0.0)
    for _ in range(100):
        ph.advance()
    assert ph.failsafe[0] and np.allclose(ph.inputs[0], (P.m * P.g, 0.0, 0.0, 0.0))
    assert ph.states[0, 2] == pytest.approx(2.0)  # hovers on its last command


def test_random_spawn_is_seeded_and_separated():
    a, b = random_spawn(10, 3, 3.0), random_spawn(10, 3, 3.0)
    assert np.array_equal(a, b) and np.all(np.abs(a) <= 3.0)
    d = np.linalg.norm(a[:, None] - a[None], axis=2) + np.eye(10) * 9
    assert d.min() >= 0.5

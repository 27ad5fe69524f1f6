"""The consensus backstepping law (docs/control-law.md section 4): V' = -a1 e1^2 - a2 e2^2 for agent
i whose neighbours move along known trajectories; and the tanh protocol's fixed point."""

import numpy as np
import pytest

from fleetform.control.consensus import consensus_acceleration, tanh_velocity
from fleetform.control.reference import evaluate
from tests.integrate import rk4_step


def neighbours(t):
    """Two neighbours on smooth known paths: position, velocity, acceleration (2, 2)."""
    w = np.array([0.7, 1.1])
    amp = np.array([[1.0, 0.5], [-0.8, 0.3]])
    x = amp * np.sin(w[:, None] * t)
    v = amp * w[:, None] * np.cos(w[:, None] * t)
    a = -amp * (w[:, None] ** 2) * np.sin(w[:, None] * t)
    return x, v, a


DELTA_I = np.array([0.5, -0.2])
DELTA_J = np.array([[0.0, 0.0], [1.0, 0.0]])
REF = {"cx": 0.0, "cy": 0.0, "radius": 1.0, "period": 8.0, "t0": 0.0, "phase": 0.0}


def law(t, x, v, b_i, a1=5.0, a2=5.0):
    xj, vj, aj = neighbours(t)
    r, rd, rdd = evaluate("circle", REF, t)
    return consensus_acceleration(x, v, DELTA_I, xj, vj, aj, DELTA_J, np.ones(2), b_i,
                                  r, rd, rdd, a1, a2)


@pytest.mark.parametrize("b_i", [0.0, 1.0, 2.5])
def test_lyapunov_of_consensus_error_decreases(b_i):
    a1 = a2 = 5.0
    dt, T = 5e-4, 5.0
    x, v, t = np.array([3.0, -2.0]), np.array([0.0, 1.0]), 0.0

    def rhs(t, s):
        acc, _, _ = law(t, s[:2], s[2:], b_i, a1, a2)
        return np.r_[s[2:], np.array(acc)]

    s = np.r_[x, v]
    Vs, Vdots = [], []
    for _ in range(int(T / dt)):
        _, e1, e2 = (np.array(v) for v in law(t, s[:2], s[2:], b_i, a1, a2))
        Vs.append(0.5 * (e1 @ e1 + e2 @ e2))
        Vdots.append(-a1 * e1 @ e1 - a2 * e2 @ e2)
        s = rk4_step(rhs, t, s, dt)
        t += dt
    Vs = np.array(Vs)
    assert np.all(np.diff(Vs) <= 1e-10)
    fd = np.gradient(Vs, dt)
    assert np.allclose(fd[5:-5], np.array(Vdots)[5:-5], rtol=2e-3, atol=1e-6)
    assert Vs[-1] < 1e-5 * Vs[0]


def test_consensus_zero_error_in_formation_at_reference():
    # all agents at their offsets around r, at rest, reference at rest: no acceleration
    r = np.array([1.0, 2.0])
    xj = r + DELTA_J
    acc, e1, e2 = consensus_acceleration(r + DELTA_I, np.zeros(2), DELTA_I, xj, np.zeros((2, 2)),
                                         np.zeros((2, 2)), DELTA_J, np.ones(2), 1.0, r,
                                         np.zeros(2), np.zeros(2), 5.0, 5.0)
    assert np.allclose(acc, 0) and np.allclose(e1, 0) and np.allclose(e2, 0)


def test_tanh_protocol_saturates_and_vanishes_in_formation():
    r = np.zeros(2)
    v = tanh_velocity(DELTA_I + 100.0, DELTA_I, DELTA_J, DELTA_J, np.ones(2), 1.0, r, k=0.7)
    assert np.all(np.abs(v) <= 0.7 + 1e-12)
    v0 = tanh_velocity(DELTA_I, DELTA_I, DELTA_J, DELTA_J, np.ones(2), 1.0, r, k=0.7)
    assert np.allclose(v0, 0.0)


def _plain_loop(x_i, v_i, delta_i, x_j, v_j, acc_j, delta_j, a_ij, b_i, r, r_dot, r_ddot, a1,
                a2, use_neighbour_acc, normalize, v_max, e_max, lam=1.0):
    """The law of consensus_acceleration's docstring, axis by axis and term by term as the
    formula reads (the library's own form is written out for speed): the oracle it must
    equal bit for bit, since the reference figures and the lockstep parity pin its floats."""
    import math

    def sat(z, lim):
        if not math.isfinite(lim):
            return z, 1.0
        th = math.tanh(z / lim)
        return lim * th, 1.0 - th * th

    if normalize or math.isfinite(v_max) or math.isfinite(e_max):
        d = b_i + sum(a_ij)
    else:
        d = b_i
        for a in a_ij:
            d += a
    scale = 1.0 / d if normalize else 1.0
    w = [a * scale for a in a_ij]
    b = b_i * scale
    dd = d * scale
    acc, e1s, e2s = [], [], []
    for k in (0, 1):
        xi = x_i[k] - delta_i[k]
        e1 = b * (r[k] + delta_i[k] - x_i[k])
        s_v = b * r_dot[k]
        s_a = b * r_ddot[k]
        for j, wj in enumerate(w):
            e1 += wj * ((x_j[j][k] - delta_j[j][k]) - xi)
            s_v += wj * v_j[j][k]
            if use_neighbour_acc:
                s_a += wj * acc_j[j][k]
        e1_dot = s_v - dd * v_i[k]
        if lam != 1.0:  # the feed-forward, partly the reference's
            f_v = lam * s_v + (1.0 - lam) * dd * r_dot[k]
            f_a = lam * s_a + (1.0 - lam) * dd * r_ddot[k]
        else:
            f_v, f_a = s_v, s_a
        s, ds = sat(a1 * e1, v_max)
        p, _ = sat(e1, e_max)
        e2 = v_i[k] - (f_v + s) / dd
        acc.append((f_a + ds * a1 * e1_dot) / dd + dd * p - a2 * e2)
        e1s.append(e1)
        e2s.append(e2)
    return (acc[0], acc[1]), (e1s[0], e1s[1]), (e2s[0], e2s[1])


def test_law_is_bit_for_bit_the_plain_loop():
    from hypothesis import given, settings
    from hypothesis import strategies as hs

    num = hs.floats(-50.0, 50.0, allow_nan=False)
    vec = hs.tuples(num, num)
    limit = hs.sampled_from([float("inf"), 0.5, 2.0])

    @settings(max_examples=400, deadline=None, derandomize=True)
    @given(x=vec, v=vec, d=vec, r=hs.tuples(vec, vec, vec),
           nb=hs.lists(hs.tuples(vec, vec, vec, vec, hs.floats(0.1, 2.0)), max_size=4),
           b_i=hs.sampled_from([0.0, 1.0, 0.7]), a1=hs.floats(0.5, 10.0),
           a2=hs.floats(0.5, 10.0), use_acc=hs.booleans(), normalize=hs.booleans(),
           v_max=limit, e_max=limit, lam=hs.sampled_from([1.0, 0.7, 0.0]))
    def check(x, v, d, r, nb, b_i, a1, a2, use_acc, normalize, v_max, e_max, lam):
        if b_i == 0.0 and not nb:
            return  # d = 0: the caller holds position instead
        xj, vj, aj, dj, a_ij = ([row[k] for row in nb] for k in range(5))
        args = (x, v, d, xj, vj, aj, dj, a_ij, b_i, *r, a1, a2, use_acc, normalize, v_max,
                e_max, lam)
        assert consensus_acceleration(*args) == _plain_loop(*args)

    check()


def test_feedforward_share_changes_nothing_while_the_neighbours_move_with_the_reference():
    """The reference's share of the feed-forward (neighbour_feedforward < 1) differs from the
    neighbours' only by what they deviate from the reference's motion: with every neighbour
    at r', r'' the law is the same for any share; with one that deviates, it is not."""
    r, rd, rdd = evaluate("circle", REF, 1.3)
    xj = [np.array(r) + dj for dj in DELTA_J]
    vj, aj = [rd, rd], [rdd, rdd]
    x, v = np.array([0.4, 0.9]), np.array([0.1, -0.3])

    def acc(lam, vj=vj):
        return np.array(consensus_acceleration(x, v, DELTA_I, xj, vj, aj, DELTA_J, np.ones(2),
                                               0.0, r, rd, rdd, 5.0, 3.0, True, True, 2.0,
                                               1.0, lam)[0])

    for lam in (0.0, 0.3, 0.7):
        assert np.allclose(acc(lam), acc(1.0), rtol=0, atol=1e-12)
    faster = [np.array(rd) + [1.0, 0.0], rd]
    assert not np.allclose(acc(0.7, faster), acc(1.0, faster))

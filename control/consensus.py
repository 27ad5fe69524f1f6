"""Consensus and formation laws for one agent, both horizontal axes at once (2-vectors).

``consensus_acceleration`` is the backstepping law of paper eq. 22-38 as corrected in
docs/control-law.md section 4; ``tanh_velocity`` is the first-order protocol of eq. 20-21, kept as a
selectable alternative. Neighbour arrays have one row per in-neighbour j used this tick.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

Vec = Sequence[float]  # one 2-vector (x, y)
Rows = Sequence[Sequence[float]]  # one 2-vector per in-neighbour


def consensus_acceleration(x_i: Vec, v_i: Vec, delta_i: Vec, x_j: Rows, v_j: Rows,
                           acc_j: Rows, delta_j: Rows, a_ij: Sequence[float], b_i: float,
                           r: Vec, r_dot: Vec, r_ddot: Vec, a1: float, a2: float,
                           use_neighbour_acc: bool = True, normalize: bool = False,
                           v_max: float = math.inf, e_max: float = math.inf,
                           neighbour_feedforward: float = 1.0
                           ) -> tuple[tuple[float, float], tuple[float, float],
                                      tuple[float, float]]:
    """Desired acceleration a_i (eq. 38 corrected) and the errors (e1_i, e2_i).

        d    = sum a_ij + b_i
        e1   = sum a_ij ((x_j - d_j) - (x_i - d_i)) + b_i (r + d_i - x_i)      (eq. 26)
        S_v  = sum a_ij v_j + b_i r',   S_a = sum a_ij a_j + b_i r''
        e1'  = S_v - d v_i
        v*   = (S_v + a1 e1) / d                                             (eq. 31)
        e2   = v_i - v*
        a_i  = (S_a + a1 e1') / d + d e1 - a2 e2                             (eq. 38)

    giving e1' = -a1 e1 - d e2, e2' = d e1 - a2 e2 and V' = -a1 e1^2 - a2 e2^2.
    Requires d > 0 (the caller holds position otherwise). Computed per axis in plain
    floats: with a handful of neighbours numpy's per-call cost would dominate the tick.

    ``normalize``, ``v_max``, ``e_max``: the degree-normalised, bounded form (control-law.md
    section 4b), any graph, any size: weights a_ij / d and b_i / d (so d = 1: the d e1 term
    no longer grows with the square of the in-degree), and with the odd, monotone
    saturations s(z) = v_max tanh(z / v_max) and p(z) = e_max tanh(z / e_max):

        v*   = S_v + s(a1 e1),  e2 = v_i - v*
        a_i  = S_a + s'(a1 e1) a1 e1' + p(e1) - a2 e2

    so e2' = p(e1) - a2 e2, and V = P(e1) + e2^2 / 2 (P' = p, radially unbounded) gives
    V' = -p(e1) s(a1 e1) - a2 e2^2 <= 0 for any error: an agent far from its place asks for
    at most about v_max approach speed and e_max of coupling, not a1 and 1 times metres.

    ``neighbour_feedforward`` (lambda, default 1: the law above): the share of the
    feed-forward in v* and a_i taken from the neighbours; the rest is the reference's,

        F_v  = lambda S_v + (1 - lambda) d r',   F_a = lambda S_a + (1 - lambda) d r''
        v*   = (F_v + s(a1 e1)) / d,   a_i = (F_a + s'(a1 e1) a1 e1') / d + d p(e1) - a2 e2

    with e1' = S_v - d v_i as before. Each agent's V' then carries the term
    (1 - lambda) p(e1) (S_v - d r'), zero once the neighbours move with the reference; the
    network's stability and its string gain are in docs/control-law.md section 5.
    """
    # One computation for both forms: without normalisation or limits it is eq. 38 exactly
    # (scale 1, s(z) = z, s' = 1, p(z) = z), the same floats as the law as printed. Both
    # axes in one pass over the neighbours, written out: this runs for every agent at every
    # tick, and Python's per-call and per-list costs were most of it. Each axis adds its
    # terms in the order of the formula, so the floats are those of the plain loop
    # (tests/control/test_consensus.py holds it to that loop).
    isfinite = math.isfinite
    if normalize or isfinite(v_max) or isfinite(e_max):
        d = b_i + sum(a_ij)
    else:  # the law as printed sums from b_i: kept, so its reference figures stay bit for bit
        d = b_i
        for a in a_ij:
            d += a
    scale = 1.0 / d if normalize else 1.0
    b = b_i * scale
    dd = d * scale  # 1 when normalised
    x0, x1 = x_i
    d0, d1 = delta_i
    xi0, xi1 = x0 - d0, x1 - d1
    e10 = b * (r[0] + d0 - x0)
    e11 = b * (r[1] + d1 - x1)
    sv0, sv1 = b * r_dot[0], b * r_dot[1]
    sa0, sa1 = b * r_ddot[0], b * r_ddot[1]
    for j, a in enumerate(a_ij):
        wj = a * scale
        xj, dj, vj = x_j[j], delta_j[j], v_j[j]
        e10 += wj * ((xj[0] - dj[0]) - xi0)
        e11 += wj * ((xj[1] - dj[1]) - xi1)
        sv0 += wj * vj[0]
        sv1 += wj * vj[1]
        if use_neighbour_acc:
            aj = acc_j[j]
            sa0 += wj * aj[0]
            sa1 += wj * aj[1]
    v0, v1 = v_i
    # s(a1 e1), s'(a1 e1) and p(e1) of the docstring: identity without a limit
    if isfinite(v_max):
        th0, th1 = math.tanh(a1 * e10 / v_max), math.tanh(a1 * e11 / v_max)
        s0, s1 = v_max * th0, v_max * th1
        ds0, ds1 = 1.0 - th0 * th0, 1.0 - th1 * th1
    else:
        s0, s1, ds0, ds1 = a1 * e10, a1 * e11, 1.0, 1.0
    if isfinite(e_max):
        p0, p1 = e_max * math.tanh(e10 / e_max), e_max * math.tanh(e11 / e_max)
    else:
        p0, p1 = e10, e11
    if neighbour_feedforward != 1.0:  # 1: not computed, so the floats stay eq. 38's
        lam, mu = neighbour_feedforward, (1.0 - neighbour_feedforward) * dd
        fv0, fv1 = lam * sv0 + mu * r_dot[0], lam * sv1 + mu * r_dot[1]
        fa0, fa1 = lam * sa0 + mu * r_ddot[0], lam * sa1 + mu * r_ddot[1]
    else:
        fv0, fv1, fa0, fa1 = sv0, sv1, sa0, sa1
    e20 = v0 - (fv0 + s0) / dd
    e21 = v1 - (fv1 + s1) / dd
    acc0 = (fa0 + ds0 * a1 * (sv0 - dd * v0)) / dd + dd * p0 - a2 * e20
    acc1 = (fa1 + ds1 * a1 * (sv1 - dd * v1)) / dd + dd * p1 - a2 * e21
    return (acc0, acc1), (e10, e11), (e20, e21)


def tanh_velocity(x_i: Vec, delta_i: Vec, x_j: Rows, delta_j: Rows, a_ij: Sequence[float],
                  b_i: float, r: Vec, k: float) -> tuple[float, float]:
    """Desired velocity of the first-order protocol (eq. 20-21):
    v_i = -k tanh(sum a_ij ((x_i - d_i) - (x_j - d_j)) - b_i (r + d_i - x_i))."""
    out = []
    for ax in (0, 1):
        s = -b_i * (r[ax] + delta_i[ax] - x_i[ax])
        for j, w in enumerate(a_ij):
            s += w * ((x_i[ax] - delta_i[ax]) - (x_j[j][ax] - delta_j[j][ax]))
        out.append(-k * math.tanh(s))
    return out[0], out[1]

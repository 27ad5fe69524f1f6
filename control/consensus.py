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
                           v_max: float = math.inf, e_max: float = math.inf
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
    """
    # one computation for both forms: without normalisation or limits it is eq. 38 exactly
    # (scale 1, s(z) = z, s' = 1, p(z) = z), the same floats as the law as printed
    return _bounded(x_i, v_i, delta_i, x_j, v_j, acc_j, delta_j, a_ij, b_i, r, r_dot, r_ddot,
                    a1, a2, use_neighbour_acc, normalize, v_max, e_max)


def _sat(z: float, lim: float) -> tuple[float, float]:
    """lim tanh(z / lim) and its derivative (z and 1 without a limit)."""
    if not math.isfinite(lim):
        return z, 1.0
    th = math.tanh(z / lim)
    return lim * th, 1.0 - th * th


def _bounded(x_i, v_i, delta_i, x_j, v_j, acc_j, delta_j, a_ij, b_i, r, r_dot, r_ddot, a1,
             a2, use_neighbour_acc, normalize, v_max, e_max):
    if normalize or math.isfinite(v_max) or math.isfinite(e_max):
        d = b_i + sum(a_ij)
    else:  # the law as printed sums from b_i: kept, so its reference figures stay bit for bit
        d = b_i
        for a in a_ij:
            d += a
    scale = 1.0 / d if normalize else 1.0
    w = [a * scale for a in a_ij]
    b = b_i * scale
    dd = d * scale  # 1 when normalised
    acc: list[float] = []
    e1s: list[float] = []
    e2s: list[float] = []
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
        s, ds = _sat(a1 * e1, v_max)
        p, _ = _sat(e1, e_max)
        e2 = v_i[k] - (s_v + s) / dd
        acc.append((s_a + ds * a1 * e1_dot) / dd + dd * p - a2 * e2)
        e1s.append(e1)
        e2s.append(e2)
    return (acc[0], acc[1]), (e1s[0], e1s[1]), (e2s[0], e2s[1])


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

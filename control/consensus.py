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
                           use_neighbour_acc: bool = True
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
    """
    d = b_i
    for w in a_ij:
        d += w
    acc: list[float] = []
    e1s: list[float] = []
    e2s: list[float] = []
    for k in (0, 1):
        xi = x_i[k] - delta_i[k]
        e1 = b_i * (r[k] + delta_i[k] - x_i[k])
        s_v = b_i * r_dot[k]
        s_a = b_i * r_ddot[k]
        for j, w in enumerate(a_ij):
            e1 += w * ((x_j[j][k] - delta_j[j][k]) - xi)
            s_v += w * v_j[j][k]
            if use_neighbour_acc:
                s_a += w * acc_j[j][k]
        e1_dot = s_v - d * v_i[k]
        e2 = v_i[k] - (s_v + a1 * e1) / d
        acc.append((s_a + a1 * e1_dot) / d + d * e1 - a2 * e2)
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

"""Consensus and formation laws for one agent, both horizontal axes at once (2-vectors).

``consensus_acceleration`` is the backstepping law of paper eq. 22-38 as corrected in
control.md section 4; ``tanh_velocity`` is the first-order protocol of eq. 20-21, kept as a
selectable alternative. Neighbour arrays have one row per in-neighbour j used this tick.
"""

from __future__ import annotations

import numpy as np


def consensus_acceleration(x_i: np.ndarray, v_i: np.ndarray, delta_i: np.ndarray,
                           x_j: np.ndarray, v_j: np.ndarray, acc_j: np.ndarray,
                           delta_j: np.ndarray, a_ij: np.ndarray, b_i: float,
                           r: np.ndarray, r_dot: np.ndarray, r_ddot: np.ndarray,
                           a1: float, a2: float, use_neighbour_acc: bool = True
                           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Desired acceleration a_i (eq. 38 corrected) and the errors (e1_i, e2_i).

        d    = sum a_ij + b_i
        e1   = sum a_ij ((x_j - d_j) - (x_i - d_i)) + b_i (r + d_i - x_i)      (eq. 26)
        S_v  = sum a_ij v_j + b_i r',   S_a = sum a_ij a_j + b_i r''
        e1'  = S_v - d v_i
        v*   = (S_v + a1 e1) / d                                             (eq. 31)
        e2   = v_i - v*
        a_i  = (S_a + a1 e1') / d + d e1 - a2 e2                             (eq. 38)

    giving e1' = -a1 e1 - d e2, e2' = d e1 - a2 e2 and V' = -a1 e1^2 - a2 e2^2.
    Requires d > 0 (the caller holds position otherwise).
    """
    d = float(np.sum(a_ij)) + b_i
    w = a_ij[:, None]
    e1 = np.sum(w * ((x_j - delta_j) - (x_i - delta_i)), axis=0) + b_i * (r + delta_i - x_i)
    s_v = np.sum(w * v_j, axis=0) + b_i * r_dot
    s_a = (np.sum(w * acc_j, axis=0) if use_neighbour_acc else 0.0) + b_i * r_ddot
    e1_dot = s_v - d * v_i
    e2 = v_i - (s_v + a1 * e1) / d
    acc = (s_a + a1 * e1_dot) / d + d * e1 - a2 * e2
    return acc, e1, e2


def tanh_velocity(x_i: np.ndarray, delta_i: np.ndarray, x_j: np.ndarray,
                  delta_j: np.ndarray, a_ij: np.ndarray, b_i: float, r: np.ndarray,
                  k: float) -> np.ndarray:
    """Desired velocity of the first-order protocol (eq. 20-21):
    v_i = -k tanh(sum a_ij ((x_i - d_i) - (x_j - d_j)) - b_i (r + d_i - x_i))."""
    w = a_ij[:, None]
    s = np.sum(w * ((x_i - delta_i) - (x_j - delta_j)), axis=0) - b_i * (r + delta_i - x_i)
    return -k * np.tanh(s)

"""The paper's quadrotor model (eq. 3, docs/control-law.md section 1) and its RK4 integrator.

State of one vehicle, 12 numbers:
    x y z  vx vy vz  ph th ps  p q r      (p, q, r = ph', th', ps')
Inputs U1..U4 are held over a control tick (zero-order hold).

The kernel is written once, in scalar form, and compiled with numba: a numpy version costs
~66 us per RK4 step whatever N (per-call overhead, measured), which alone
would cap lockstep near 10x real time. Compiled, a step costs well under a microsecond
per vehicle. ``FLEETFORM_NO_JIT=1`` runs the same code as plain Python (slow, for debugging).

The compiled kernels are cached in the user's cache directory (``$XDG_CACHE_HOME`` or
``~/.cache``, then ``fleetform/numba``; ``NUMBA_CACHE_DIR`` overrides), not next to this file:
numba's default writes into the installed package, and ``pip uninstall`` then leaves a
``fleetform/`` directory behind that shadows a later editable install (a namespace package).
"""

from __future__ import annotations

import math
import os

import numpy as np

from fleetform.control.vehicle import STATE_SIZE, VehicleParams

if os.environ.get("FLEETFORM_NO_JIT"):
    def njit(*_a, **_k):
        return lambda f: f
else:
    import numba
    from numba import njit

    if not numba.config.CACHE_DIR:  # read when each kernel is decorated, below
        numba.config.CACHE_DIR = os.path.join(
            os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "fleetform",
            "numba")

__all__ = ["STATE_SIZE", "VehicleParams", "accelerations", "derivative", "rk4_hold"]

from fleetform.control.vehicle import (  # noqa: E402,F401 - re-exported for callers of the model
    PH,
    PS,
    TH,
    VX,
    VZ,
    P,
    Q,
    R,
    X,
    Y,
    Z,
)


@njit(cache=True, fastmath=False)
def _derivative(s, u, prm, out):
    """Eq. 3 for one vehicle: writes ds/dt of state ``s`` under inputs ``u`` into ``out``."""
    m, g, om, a_ph, a_th, a_ps, b_x, b_y, l_ix, l_iy, l_iz = (
        prm[0], prm[1], prm[2], prm[3], prm[4], prm[5], prm[6], prm[7], prm[8], prm[9],
        prm[10])
    ph, th = s[6], s[7]
    p, q, r = s[9], s[10], s[11]
    u1m = u[0] / m
    out[0] = s[3]
    out[1] = s[4]
    out[2] = s[5]
    out[3] = -math.sin(th) * u1m
    out[4] = math.cos(th) * math.sin(ph) * u1m
    out[5] = math.cos(th) * math.cos(ph) * u1m - g
    out[6] = p
    out[7] = q
    out[8] = r
    out[9] = q * r * a_ph - b_x * q * om + l_ix * u[1]
    out[10] = p * r * a_th - b_y * p * om + l_iy * u[2]
    out[11] = q * p * a_ps + l_iz * u[3]


@njit(cache=True, fastmath=False)
def _ground_contact(s, u, prm):
    """Ground plane at z = 0: a vehicle pushed into it rests there, level and still.

    Returns True while it rests (thrust too small to lift it off)."""
    if s[2] > 0.0:
        return False
    lift = math.cos(s[7]) * math.cos(s[6]) * u[0] / prm[0] - prm[1]
    if s[5] > 0.0 and lift > 0.0:
        return False  # taking off
    s[2] = 0.0
    s[3] = 0.0
    s[4] = 0.0
    if lift <= 0.0:
        s[5] = 0.0
        s[6] = 0.0
        s[7] = 0.0
        s[9] = 0.0
        s[10] = 0.0
        s[11] = 0.0
        return True
    s[5] = max(s[5], 0.0)
    return False


@njit(cache=True, fastmath=False)
def rk4_hold(states, inputs, prm, dt, steps, landed):
    """Advance every vehicle ``steps`` RK4 steps of ``dt`` with its inputs held (in place).

    states (N, 12), inputs (N, 4), prm from VehicleParams.as_array(); ``landed`` (N,) bool
    is set for vehicles resting on the ground after the last step.
    """
    n = states.shape[0]
    k1 = np.empty(12)
    k2 = np.empty(12)
    k3 = np.empty(12)
    k4 = np.empty(12)
    tmp = np.empty(12)
    for v in range(n):
        s = states[v]
        u = inputs[v]
        rest = False
        for _ in range(steps):
            _derivative(s, u, prm, k1)
            for i in range(12):
                tmp[i] = s[i] + 0.5 * dt * k1[i]
            _derivative(tmp, u, prm, k2)
            for i in range(12):
                tmp[i] = s[i] + 0.5 * dt * k2[i]
            _derivative(tmp, u, prm, k3)
            for i in range(12):
                tmp[i] = s[i] + dt * k3[i]
            _derivative(tmp, u, prm, k4)
            for i in range(12):
                s[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
            rest = _ground_contact(s, u, prm)
        landed[v] = rest


@njit(cache=True, fastmath=False)
def accelerations(states, inputs, prm, landed, out):
    """Translational accelerations (x'', y'', z'') of every vehicle into ``out`` (N, 3)."""
    d = np.empty(12)
    for v in range(states.shape[0]):
        if landed[v]:
            out[v, 0] = 0.0
            out[v, 1] = 0.0
            out[v, 2] = 0.0
            continue
        _derivative(states[v], inputs[v], prm, d)
        out[v, 0] = d[3]
        out[v, 1] = d[4]
        out[v, 2] = d[5]


def derivative(state: np.ndarray, u: np.ndarray, params: VehicleParams) -> np.ndarray:
    """ds/dt of one vehicle (eq. 3), for tests and analysis."""
    out = np.empty(STATE_SIZE)
    _derivative(np.asarray(state, float), np.asarray(u, float), params.as_array(), out)
    return out

"""Reference trajectories r(t) for the pinned agents, evaluated at sim time.

Each returns (r, r', r'') as 2-vectors. Kinds and their parameters (all floats):

- ``hold``: x, y
- ``goto``: x0, y0 -> x, y, starting at t0, over ``duration`` s (minimum-jerk, smooth)
- ``circle``: cx, cy, radius, period, t0, phase (rad); before t0 it holds the start point
- ``figure8``: cx, cy, size, period, t0 (lemniscate of Gerono through the centre)

Periods, durations, radii and sizes are > 0.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

DEFAULTS: dict[str, dict[str, float]] = {
    "hold": {"x": 0.0, "y": 0.0},
    "goto": {"x0": 0.0, "y0": 0.0, "x": 0.0, "y": 0.0, "t0": 0.0, "duration": 5.0},
    "circle": {"cx": 0.0, "cy": 0.0, "radius": 2.0, "period": 20.0, "t0": 0.0, "phase": 0.0},
    "figure8": {"cx": 0.0, "cy": 0.0, "size": 2.0, "period": 20.0, "t0": 0.0},
}


class ReferenceError(ValueError):
    """A reference that cannot be evaluated; one-line reason."""


def check_reference(kind: str, params: Mapping[str, float]) -> dict[str, float]:
    """Complete ``params`` with defaults; reject unknown kinds, unknown or bad parameters."""
    if kind not in DEFAULTS:
        raise ReferenceError(f"unknown reference {kind!r} (known: {', '.join(DEFAULTS)})")
    extra = set(params) - set(DEFAULTS[kind])
    if extra:
        raise ReferenceError(f"reference {kind} has no parameter {sorted(extra)[0]!r} "
                             f"(it takes {', '.join(DEFAULTS[kind])})")
    full = dict(DEFAULTS[kind])
    for k, v in params.items():
        try:
            full[k] = float(v)
        except (TypeError, ValueError):
            full[k] = math.nan
        if not math.isfinite(full[k]):
            raise ReferenceError(f"reference {kind}: {k} must be a finite number, got {v!r}")
    # a negative radius or size would fly the same path half a turn on (a surprise), zero a
    # hold: neither is what was asked for
    for name in ("period", "duration", "radius", "size"):
        if name in full and not full[name] > 0:
            raise ReferenceError(f"reference {kind}: {name} must be > 0, got {full[name]:g}")
    return full


Vec2 = tuple[float, float]


def evaluate(kind: str, params: Mapping[str, float], t: float) -> tuple[Vec2, Vec2, Vec2]:
    """(r, r', r'') at sim time t, as plain float pairs (called every control tick)."""
    p = params if len(params) >= len(DEFAULTS[kind]) else {**DEFAULTS[kind], **params}
    zero = (0.0, 0.0)
    if kind == "hold":
        return (p["x"], p["y"]), zero, zero
    if kind == "goto":
        T = p["duration"]
        s = min(max((t - p["t0"]) / T, 0.0), 1.0)
        pos = 10 * s**3 - 15 * s**4 + 6 * s**5
        vel = (30 * s**2 - 60 * s**3 + 30 * s**4) / T if 0.0 < s < 1.0 else 0.0
        acc = (60 * s - 180 * s**2 + 120 * s**3) / T**2 if 0.0 < s < 1.0 else 0.0
        dx, dy = p["x"] - p["x0"], p["y"] - p["y0"]
        return ((p["x0"] + dx * pos, p["y0"] + dy * pos), (dx * vel, dy * vel),
                (dx * acc, dy * acc))
    w = 2 * math.pi / p["period"]
    moving = t >= p["t0"]
    tau = t - p["t0"] if moving else 0.0
    if kind == "circle":
        R, th = p["radius"], p["phase"] + w * tau
        c, s_ = math.cos(th), math.sin(th)
        pos = (p["cx"] + R * c, p["cy"] + R * s_)
        if not moving:
            return pos, zero, zero
        return pos, (-R * w * s_, R * w * c), (-R * w * w * c, -R * w * w * s_)
    # figure8: x = a sin(th), y = a sin(th) cos(th) = a/2 sin(2 th)
    a, th = p["size"], w * tau
    pos = (p["cx"] + a * math.sin(th), p["cy"] + 0.5 * a * math.sin(2 * th))
    if not moving:
        return pos, zero, zero
    return (pos, (a * w * math.cos(th), a * w * math.cos(2 * th)),
            (-a * w * w * math.sin(th), -2 * a * w * w * math.sin(2 * th)))

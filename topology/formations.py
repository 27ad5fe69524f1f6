"""Named formations (offsets delta_i in the xy plane, metres) and the formation error.

The paper's three (section V): ``hline`` and ``vline`` (1 m between consecutive agents,
agent 0 at the origin, as in its Figure 1b where agent 0 keeps its place) and
``triangle`` (1 m sides, n = 3). For n agents, centred on the origin: ``line``,
``column``, ``wedge`` (a V opening backwards), ``circle`` and ``grid``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping

import numpy as np

from fleetform.topology.graph import TopologyError

Offsets = dict[int, tuple[float, float]]


def _centred(points: list[tuple[float, float]]) -> Offsets:
    c = np.mean(np.array(points), axis=0)
    return {i: (float(x - c[0]), float(y - c[1])) for i, (x, y) in enumerate(points)}


def hline(n: int, spacing: float = 1.0) -> Offsets:
    return {i: (i * spacing, 0.0) for i in range(n)}


def vline(n: int, spacing: float = 1.0) -> Offsets:
    return {i: (0.0, i * spacing) for i in range(n)}


def triangle(n: int, spacing: float = 1.0) -> Offsets:
    if n != 3:
        raise TopologyError(f"formation 'triangle' is for 3 agents, the fleet has {n}")
    h = spacing * math.sqrt(3.0) / 2.0
    return {0: (0.0, 0.0), 1: (spacing, 0.0), 2: (spacing / 2.0, h)}


def line(n: int, spacing: float = 1.0) -> Offsets:
    return _centred([(i * spacing, 0.0) for i in range(n)])


def column(n: int, spacing: float = 1.0) -> Offsets:
    return _centred([(0.0, i * spacing) for i in range(n)])


def wedge(n: int, spacing: float = 1.0) -> Offsets:
    """Agent 0 at the tip, the others alternately left and right, each rank one step back."""
    pts = [(0.0, 0.0)]
    for i in range(1, n):
        rank = (i + 1) // 2
        side = 1.0 if i % 2 else -1.0
        pts.append((-rank * spacing * math.cos(math.pi / 6),
                    side * rank * spacing * math.sin(math.pi / 6)))
    return _centred(pts)


def circle(n: int, spacing: float = 1.0) -> Offsets:
    """n agents on a circle with ``spacing`` between neighbours (chord length)."""
    if n == 1:
        return {0: (0.0, 0.0)}
    radius = spacing / (2.0 * math.sin(math.pi / n))
    return {i: (radius * math.cos(2 * math.pi * i / n), radius * math.sin(2 * math.pi * i / n))
            for i in range(n)}


def grid(n: int, spacing: float = 1.0) -> Offsets:
    cols = math.ceil(math.sqrt(n))
    return _centred([((i % cols) * spacing, -(i // cols) * spacing) for i in range(n)])


FORMATIONS: dict[str, Callable[..., Offsets]] = {
    "hline": hline, "vline": vline, "triangle": triangle, "line": line, "column": column,
    "wedge": wedge, "circle": circle, "grid": grid,
}


def formation_offsets(name: str, n: int, spacing: float = 1.0) -> Offsets:
    try:
        make = FORMATIONS[name]
    except KeyError:
        raise TopologyError(
            f"unknown formation {name!r} (known: {', '.join(FORMATIONS)})") from None
    if n < 1:
        raise TopologyError(f"a formation needs at least one agent, got n={n}")
    return make(n, spacing)


def check_offsets(offsets: Mapping[int, tuple[float, float]], n: int) -> None:
    """Every agent 0..n-1 has exactly one finite offset."""
    ids = sorted(int(k) for k in offsets)
    if ids != list(range(n)):
        raise TopologyError(f"formation must give offsets for agents 0..{n - 1}, got {ids}")
    for k, v in offsets.items():
        if len(v) != 2 or not all(math.isfinite(c) for c in v):
            raise TopologyError(f"offset of agent {k} must be two finite numbers, got {v}")


def formation_error(positions: np.ndarray, offsets: np.ndarray) -> float:
    """RMS distance of (p_i - delta_i) about its centroid (docs/control-law.md section 6), metres.

    Zero exactly when the agents sit in the formation, wherever it is and however it moves.
    """
    e = np.asarray(positions, float)[:, :2] - np.asarray(offsets, float)[:, :2]
    return float(np.sqrt(np.mean(np.sum((e - e.mean(axis=0)) ** 2, axis=1))))


def pairwise_error(positions: np.ndarray, offsets: np.ndarray) -> float:
    """Largest error of any inter-agent distance against the formation's, metres: what an
    observer measures, blind to where the formation is and how it is turned."""
    return float(pairwise_errors(np.asarray(positions, float)[None], offsets)[0])


def pairwise_errors(positions: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """``pairwise_error`` at each of T instants, positions (T, N, 2 or 3), one formation:
    its distances computed once, the N^2 per instant in blocks (a hundred agents over a
    run: 1.6 s one instant at a time)."""
    p = np.asarray(positions, float)[:, :, :2]
    d = np.asarray(offsets, float)[:, :2]
    out = np.zeros(len(p))
    if p.shape[1] < 2:
        return out
    dist_d = np.linalg.norm(d[:, None] - d[None], axis=2)
    block = max(1, 1_000_000 // (p.shape[1] ** 2))  # about 50 MB of differences at most
    for k in range(0, len(p), block):
        q = p[k:k + block]
        dist_p = np.linalg.norm(q[:, :, None] - q[:, None], axis=3)
        out[k:k + block] = np.max(np.abs(dist_p - dist_d), axis=(1, 2))
    return out

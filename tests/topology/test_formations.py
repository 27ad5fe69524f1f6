import itertools
import math

import numpy as np
import pytest

from fleetform.topology.formations import (
    FORMATIONS,
    check_offsets,
    formation_error,
    formation_offsets,
    pairwise_error,
    pairwise_errors,
)
from fleetform.topology.graph import TopologyError


def dists(off):
    pts = np.array([off[i] for i in range(len(off))])
    return [np.linalg.norm(a - b) for a, b in itertools.combinations(pts, 2)]


def test_paper_formations_spacing():
    h = formation_offsets("hline", 3)
    v = formation_offsets("vline", 3)
    assert h == {0: (0.0, 0.0), 1: (1.0, 0.0), 2: (2.0, 0.0)}
    assert v == {0: (0.0, 0.0), 1: (0.0, 1.0), 2: (0.0, 2.0)}
    assert dists(formation_offsets("triangle", 3)) == pytest.approx([1.0, 1.0, 1.0])


@pytest.mark.parametrize("name", ["line", "column", "wedge", "circle", "grid"])
@pytest.mark.parametrize("n", [1, 2, 5, 9])
def test_n_agent_formations(name, n):
    off = formation_offsets(name, n)
    check_offsets(off, n)
    if n > 1:
        assert min(dists(off)) >= 0.5 - 1e-9  # never two agents on one spot
    if name != "circle" or n == 1:
        c = np.mean([off[i] for i in range(n)], axis=0)
        assert np.allclose(c, 0.0, atol=1e-9)


def test_circle_chord_is_spacing():
    off = formation_offsets("circle", 6, spacing=1.5)
    assert np.linalg.norm(np.subtract(off[0], off[1])) == pytest.approx(1.5)


def test_triangle_needs_three():
    with pytest.raises(TopologyError, match="3 agents"):
        formation_offsets("triangle", 4)


def test_unknown_and_bad_offsets():
    with pytest.raises(TopologyError, match="unknown formation"):
        formation_offsets("blob", 3)
    with pytest.raises(TopologyError, match="agents 0..2"):
        check_offsets({0: (0, 0), 1: (1, 0)}, 3)
    with pytest.raises(TopologyError, match="finite"):
        check_offsets({0: (0, 0), 1: (math.nan, 0)}, 2)


def test_formation_error_is_translation_invariant_and_zero_in_formation():
    off = np.array(list(formation_offsets("triangle", 3).values()))
    pos = np.c_[off + [3.0, -2.0], np.ones(3)]
    assert formation_error(pos, off) == pytest.approx(0.0, abs=1e-12)
    pos[1, 0] += 0.3
    e = formation_error(pos, off)
    # one agent 0.3 m off: RMS about the centroid = 0.3 sqrt(2/9)
    assert e == pytest.approx(0.3 * math.sqrt(2 / 9))


def test_pairwise_error_ignores_where_the_formation_is_and_how_it_is_turned():
    off = np.array(list(formation_offsets("hline", 3).values()))
    c, s = math.cos(0.7), math.sin(0.7)
    pos = np.c_[off @ np.array([[c, s], [-s, c]]) + [1.0, 2.0], np.ones(3)]
    assert pairwise_error(pos, off) == pytest.approx(0.0, abs=1e-12)
    assert formation_error(pos, off) > 0.1  # the centroid error sees the turn
    pos[2, :2] = pos[1, :2] + 1.25 * (pos[2, :2] - pos[1, :2])  # 1 -> 2 stretched to 1.25 m
    assert pairwise_error(pos, off) == pytest.approx(0.25)
    assert pairwise_error(pos[:1], off[:1]) == 0.0


@pytest.mark.parametrize("n,ticks", [(1, 3), (3, 5), (40, 700)])
def test_pairwise_errors_at_many_instants_are_the_largest_distance_errors(n, ticks):
    """Batched (and blocked: 700 instants of 40 agents span two blocks): at each instant
    the largest |distance - formation distance| over all pairs, recounted pair by pair."""
    rng = np.random.default_rng(n)
    off = rng.uniform(-3, 3, (n, 2))
    pos = rng.uniform(-3, 3, (ticks, n, 3))
    got = pairwise_errors(pos, off)
    for k in (0, ticks // 2, ticks - 1):
        want = max((abs(math.dist(pos[k, a, :2], pos[k, b, :2]) - math.dist(off[a], off[b]))
                    for a, b in itertools.combinations(range(n), 2)), default=0.0)
        assert got[k] == pytest.approx(want, abs=1e-12)
        assert pairwise_error(pos[k], off) == got[k]


def test_all_formations_listed():
    assert set(FORMATIONS) == {"hline", "vline", "triangle", "line", "column", "wedge",
                               "circle", "grid"}

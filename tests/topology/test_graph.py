import numpy as np
import pytest

from fleetform.topology.graph import Graph, TopologyError
from fleetform.topology.named import TOPOLOGIES, named_topology

PAPER_L1 = np.array([[1, -1, 0], [0, 1, -1], [-1, 0, 1]])
PAPER_L2 = np.array([[1, 0, -1], [-1, 1, 0], [0, -1, 1]])


def test_paper_laplacians_eq39():
    assert np.array_equal(named_topology("L1", 3).laplacian(), PAPER_L1)
    assert np.array_equal(named_topology("L2", 3).laplacian(), PAPER_L2)


@pytest.mark.parametrize("name", sorted(TOPOLOGIES))
@pytest.mark.parametrize("n", [2, 3, 5, 10])
def test_laplacian_properties(name, n):
    g = named_topology(name, n)
    L = g.laplacian()
    assert np.allclose(L.sum(axis=1), 0.0)  # rows sum to zero: L 1 = 0
    assert np.all(np.diag(L) >= 0) and np.all(L - np.diag(np.diag(L)) <= 0)
    assert np.array_equal(g.degree() - g.adjacency(), L)
    # the pinned leader reaches everyone, so the eq. 38 neighbour loop converges
    assert g.consensus_spectral_radius() < 1.0


@pytest.mark.parametrize("name,strong", [("L1", True), ("L2", True), ("ring", True),
                                         ("biring", True), ("complete", True),
                                         ("chain", False), ("star", False)])
def test_strong_connectivity(name, strong):
    assert named_topology(name, 4).is_strongly_connected() is strong


@pytest.mark.parametrize("name,directed", [("L1", True), ("L2", True), ("ring", True),
                                           ("chain", True), ("star", True),
                                           ("biring", False), ("complete", False)])
def test_directed_means_a_one_way_edge(name, directed):
    assert named_topology(name, 5).directed is directed
    # at n = 2 the directed ring's two edges are each other's reverse
    assert named_topology(name, 2).directed is (name in ("chain", "star"))


def test_reachability_follows_edge_direction():
    g = Graph.build(3, [(0, 1), (1, 2)], {0: 1.0})
    assert g.reachable_from([0]) == {0, 1, 2}
    assert g.reachable_from([2]) == {2}
    assert g.in_neighbours(1) == [0]


def test_pure_consensus_spectral_radius_is_one():
    # no pin: D^-1 A is stochastic, rho = 1 (docs/control-law.md: the implementation must cope)
    assert named_topology("L1", 3, "none").consensus_spectral_radius() == pytest.approx(1.0)


@pytest.mark.parametrize("n,edges,pinned,why", [
    (3, [(0, 3)], {0: 1}, "unknown agent 3"),
    (3, [(1, 1)], {0: 1}, "self loop"),
    (3, [(0, 1)], {0: 1}, "agent 2 has no directed path"),
    (3, [(0, 1), (1, 0)], {}, "strongly connected"),
    (3, [(0, 1), (1, 2)], {5: 1}, "pinned agent 5 is unknown"),
    (3, [(0, 1), (1, 2)], {0: -1}, "must be > 0"),
    (0, [], {}, "at least one agent"),
])
def test_bad_graphs_rejected_with_one_line(n, edges, pinned, why):
    with pytest.raises(TopologyError) as exc:
        Graph.build(n, edges, pinned)
    assert why in str(exc.value) and "\n" not in str(exc.value)


def test_unknown_topology_name():
    with pytest.raises(TopologyError, match="unknown topology"):
        named_topology("hypercube", 3)

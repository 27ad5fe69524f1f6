"""topology: directed communication graphs (adjacency, degree, Laplacian, connectivity),
the named topologies (paper's L1/L2, rings, complete, chain, star) and named formations.

Pure values and functions, no I/O. Edge (j, i) means agent i receives agent j's state.
"""

from topology.formations import FORMATIONS, formation_error, formation_offsets
from topology.graph import Graph, TopologyError
from topology.named import TOPOLOGIES, named_topology

__all__ = ["FORMATIONS", "TOPOLOGIES", "Graph", "TopologyError", "formation_error",
           "formation_offsets", "named_topology"]

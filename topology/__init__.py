"""topology: directed communication graphs (adjacency, degree, Laplacian, connectivity),
the named topologies (paper's L1/L2, rings, complete, chain, star) and named formations.

Pure values and functions, no I/O. Edge (j, i) means agent i receives agent j's state.
Modules: graph.py (Graph, TopologyError), named.py (named_topology), formations.py
(formation_offsets, formation_error). Nothing is imported here, so an agent loads only
what it uses (numpy is needed only for the matrices and the error metric).
"""

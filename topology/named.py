"""Named topologies, for any n where they make sense.

``L1`` and ``L2`` are the paper's eq. 39 graphs (for n = 3:
L1 = [[1,-1,0],[0,1,-1],[-1,0,1]], L2 = [[1,0,-1],[-1,1,0],[0,-1,1]]). They are the two
directed rings: in L1 agent i listens to i+1, in L2 to i-1; for n != 3 they are
generalised that way.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

from fleetform.topology.graph import Graph, TopologyError


def _l1(n: int) -> list[tuple[int, int]]:
    return [((i + 1) % n, i) for i in range(n)] if n > 1 else []


def _l2(n: int) -> list[tuple[int, int]]:
    return [((i - 1) % n, i) for i in range(n)] if n > 1 else []


def _biring(n: int) -> list[tuple[int, int]]:
    return sorted(set(_l1(n)) | set(_l2(n)))


def _complete(n: int) -> list[tuple[int, int]]:
    return [(j, i) for i in range(n) for j in range(n) if i != j]


def _chain(n: int) -> list[tuple[int, int]]:
    """0 -> 1 -> ... -> n-1: a leader-follower chain (needs agent 0 pinned)."""
    return [(i - 1, i) for i in range(1, n)]


def _star(n: int) -> list[tuple[int, int]]:
    """Every agent listens to agent 0 (needs agent 0 pinned)."""
    return [(0, i) for i in range(1, n)]


TOPOLOGIES: dict[str, Callable[[int], list[tuple[int, int]]]] = {
    "L1": _l1, "L2": _l2, "ring": _l2, "biring": _biring, "complete": _complete,
    "chain": _chain, "star": _star,
}


def pinning(spec: str | Mapping[int, float] | None, n: int) -> dict[int, float]:
    """``"leader"`` (agent 0, b=1, paper eq. 21), ``"all"`` (virtual leader), ``"none"``,
    or an explicit {agent: b_i}."""
    if spec is None or spec == "leader":
        return {0: 1.0}
    if spec == "all":
        return {i: 1.0 for i in range(n)}
    if spec == "none":
        return {}
    if isinstance(spec, str):
        raise TopologyError(f"unknown pinning {spec!r} (leader, all, none or {{id: b}})")
    return {int(k): float(v) for k, v in spec.items()}


def named_topology(name: str, n: int,
                   pinned: str | Mapping[int, float] | None = "leader") -> Graph:
    """The named graph on n agents, validated."""
    try:
        make = TOPOLOGIES[name]
    except KeyError:
        raise TopologyError(
            f"unknown topology {name!r} (known: {', '.join(TOPOLOGIES)})") from None
    return Graph.build(n, make(n), pinning(pinned, n))

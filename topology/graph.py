"""Directed graphs of the paper's section IV: A = [a_ij], D = diag(sum_j a_ij), L = D - A."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from functools import cached_property
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np


class TopologyError(ValueError):
    """A graph or formation definition that cannot be flown; the message is one line."""


@dataclass(frozen=True)
class Graph:
    """n agents, directed edges (j, i) = "i listens to j", pinning gains b_i > 0."""

    n: int
    edges: tuple[tuple[int, int], ...]
    pinned: Mapping[int, float] = field(default_factory=dict)

    @classmethod
    def build(cls, n: int, edges: Iterable[Iterable[int]],
              pinned: Mapping[int, float] | None = None) -> Graph:
        """Validated graph; raises TopologyError with a one-line reason."""
        if n < 1:
            raise TopologyError(f"a fleet needs at least one agent, got n={n}")
        es: list[tuple[int, int]] = []
        for e in edges:
            pair = tuple(int(v) for v in e)
            if len(pair) != 2:
                raise TopologyError(f"edge {list(e)} must be [j, i]")
            j, i = pair
            for v in (j, i):
                if not 0 <= v < n:
                    raise TopologyError(f"edge [{j}, {i}] names unknown agent {v} (n={n})")
            if j == i:
                raise TopologyError(f"edge [{j}, {i}] is a self loop")
            if (j, i) not in es:
                es.append((j, i))
        pins = {int(k): float(v) for k, v in (pinned or {}).items()}
        for k, b in pins.items():
            if not 0 <= k < n:
                raise TopologyError(f"pinned agent {k} is unknown (n={n})")
            if not b > 0:
                raise TopologyError(f"pinning gain of agent {k} must be > 0, got {b}")
        g = cls(n, tuple(sorted(es, key=lambda e: (e[1], e[0]))), pins)
        g.check_flyable()
        return g

    def adjacency(self) -> np.ndarray:
        """A[i, j] = 1 when i listens to j (paper: a_ij > 0 iff (v_j, v_i) is an edge)."""
        import numpy as np  # agents never need the matrices: keep numpy out of them

        A = np.zeros((self.n, self.n))
        for j, i in self.edges:
            A[i, j] = 1.0
        return A

    def degree(self) -> np.ndarray:
        import numpy as np

        return np.diag(self.adjacency().sum(axis=1))

    def laplacian(self) -> np.ndarray:
        return self.degree() - self.adjacency()

    @cached_property
    def _in(self) -> dict[int, list[int]]:
        out: dict[int, list[int]] = {}
        for j, i in self.edges:
            out.setdefault(i, []).append(j)
        return out

    @cached_property
    def directed(self) -> bool:
        """True when some edge is one-way (j -> i without i -> j): the directed rings, a
        chain, a star. The default law feeds forward less of the neighbours' motion on such a
        graph (control-law.md section 5)."""
        edges = set(self.edges)
        return any((i, j) not in edges for j, i in edges)

    def in_neighbours(self, i: int) -> list[int]:
        """Who agent i listens to (asked every control tick: looked up, not searched)."""
        return self._in.get(i, [])

    def reachable_from(self, sources: Iterable[int]) -> set[int]:
        """Agents with a directed path from any of ``sources`` (information flows j -> i)."""
        out = {s: [] for s in range(self.n)}
        for j, i in self.edges:
            out[j].append(i)
        seen = set(sources)
        stack = list(seen)
        while stack:
            for i in out[stack.pop()]:
                if i not in seen:
                    seen.add(i)
                    stack.append(i)
        return seen

    def is_strongly_connected(self) -> bool:
        if self.n == 1:
            return True
        fwd = self.reachable_from([0])
        rev = Graph(self.n, tuple((i, j) for j, i in self.edges)).reachable_from([0])
        return len(fwd) == self.n and len(rev) == self.n

    def check_flyable(self) -> None:
        """With pins, every agent needs a path from a pinned agent; without, strong
        connectivity (docs/control-law.md section 5). Raises TopologyError."""
        if self.pinned:
            missing = sorted(set(range(self.n)) - self.reachable_from(self.pinned))
            if missing:
                raise TopologyError(
                    f"agent {missing[0]} has no directed path from a pinned agent "
                    f"{sorted(self.pinned)} (no way to the reference)")
        elif not self.is_strongly_connected():
            raise TopologyError("without a pinned agent the graph must be strongly connected")

    def consensus_spectral_radius(self) -> float:
        """rho((D + B)^-1 A): below 1 the neighbour-acceleration loop of eq. 38 converges."""
        import numpy as np

        A = self.adjacency()
        d = A.sum(axis=1) + np.array([self.pinned.get(i, 0.0) for i in range(self.n)])
        if np.any(d == 0):
            return float("inf")
        return float(max(abs(np.linalg.eigvals(A / d[:, None]))))

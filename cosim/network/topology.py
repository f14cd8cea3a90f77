"""Undirected weighted communication graphs.

A :class:`Topology` holds a symmetric nonnegative adjacency matrix ``A`` of shape ``(n, n)`` with a
zero diagonal. Builders cover the paper's graph and the usual families; :func:`parse_topology`
reads the CLI spelling (``paper``, ``complete:N``, ``path:N``, ``star:N``, ``ring:N``,
``random:N:P:SEED``, ``edges:0-1,1-2``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cosim.errors import InputError

#: The paper's 3-UAV graph: UAV 3 (index 2) linked to UAVs 1 and 2.
PAPER_ADJACENCY = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [1.0, 1.0, 0.0]])


@dataclass(frozen=True, eq=False)
class Topology:
    """An undirected graph on ``n`` agents.

    Attributes:
        adjacency: ``(n, n)`` symmetric, nonnegative, zero diagonal.
        name: a short label for tables and reports.
    """

    adjacency: np.ndarray
    name: str = "custom"

    def __post_init__(self) -> None:
        a = np.asarray(self.adjacency, dtype=float)
        field = "topology.adjacency"
        if a.ndim != 2 or a.shape[0] != a.shape[1] or a.shape[0] < 1:
            raise InputError(field, a.shape, "must be a square (n, n) matrix with n >= 1")
        if not np.all(np.isfinite(a)) or np.any(a < 0):
            raise InputError(field, a.tolist(), "entries must be finite and >= 0")
        if np.any(np.diag(a) != 0):
            raise InputError(field, np.diag(a).tolist(), "the diagonal must be zero (no self-loops)")
        if not np.allclose(a, a.T, rtol=0, atol=1e-12):
            i, j = np.unravel_index(np.argmax(np.abs(a - a.T)), a.shape)
            raise InputError(
                field, f"a[{i},{j}]={a[i, j]} but a[{j},{i}]={a[j, i]}", "the graph is undirected: A must be symmetric"
            )
        a = a.copy()
        a.setflags(write=False)
        object.__setattr__(self, "adjacency", a)

    @property
    def n(self) -> int:
        return self.adjacency.shape[0]

    @property
    def degrees(self) -> np.ndarray:
        """Weighted degrees, shape ``(n,)``."""
        return self.adjacency.sum(axis=1)

    @property
    def laplacian(self) -> np.ndarray:
        """``L = D - A``, shape ``(n, n)``."""
        return np.diag(self.degrees) - self.adjacency

    @property
    def edges(self) -> list[tuple[int, int]]:
        """Edges ``(i, j)`` with ``i < j`` (0-based)."""
        i, j = np.nonzero(np.triu(self.adjacency, 1))
        return list(zip(i.tolist(), j.tolist(), strict=True))

    def is_connected(self) -> bool:
        n = self.n
        seen = np.zeros(n, dtype=bool)
        stack = [0]
        seen[0] = True
        while stack:
            k = stack.pop()
            for m in np.nonzero(self.adjacency[k])[0]:
                if not seen[m]:
                    seen[m] = True
                    stack.append(int(m))
        return bool(seen.all())

    def is_regular(self) -> bool:
        return bool(np.allclose(self.degrees, self.degrees[0]))


def paper() -> Topology:
    return Topology(PAPER_ADJACENCY, "paper")


def complete(n: int) -> Topology:
    _check_n(n, 1, "complete")
    return Topology(np.ones((n, n)) - np.eye(n), f"complete:{n}")


def path(n: int) -> Topology:
    _check_n(n, 1, "path")
    a = np.zeros((n, n))
    idx = np.arange(n - 1)
    a[idx, idx + 1] = a[idx + 1, idx] = 1.0
    return Topology(a, f"path:{n}")


def star(n: int) -> Topology:
    """Star with agent 0 as the hub."""
    _check_n(n, 1, "star")
    a = np.zeros((n, n))
    a[0, 1:] = a[1:, 0] = 1.0
    return Topology(a, f"star:{n}")


def ring(n: int) -> Topology:
    _check_n(n, 3, "ring")
    a = np.zeros((n, n))
    idx = np.arange(n)
    a[idx, (idx + 1) % n] = a[(idx + 1) % n, idx] = 1.0
    return Topology(a, f"ring:{n}")


def random_connected(n: int, probability: float, seed: int) -> Topology:
    """Erdos-Renyi G(n, p) conditioned on connectivity: a random spanning tree plus each other edge with
    probability ``p``. Reproducible from ``seed`` through ``numpy.random.SeedSequence``."""
    _check_n(n, 1, "random")
    if not 0.0 <= probability <= 1.0:
        raise InputError("topology.probability", probability, "must be in [0, 1]")
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    a = (rng.random((n, n)) < probability).astype(float)
    a = np.triu(a, 1)
    order = rng.permutation(n)
    for k in range(1, n):  # random tree: attach each node to an earlier one
        i, j = order[k], order[rng.integers(0, k)]
        a[min(i, j), max(i, j)] = 1.0
    a = a + a.T
    return Topology(a, f"random:{n}:{probability:g}:{seed}")


def from_edges(n: int, edges: list[tuple[int, int]], weights: list[float] | None = None) -> Topology:
    """Graph from 0-based edges ``(i, j)``; optional positive weights, one per edge."""
    _check_n(n, 1, "edges")
    if weights is not None and len(weights) != len(edges):
        raise InputError("topology.weights", weights, f"needs one weight per edge ({len(edges)} edges)")
    a = np.zeros((n, n))
    seen: dict[frozenset, int] = {}
    for k, (i, j) in enumerate(edges):
        if not (0 <= i < n and 0 <= j < n) or i == j:
            raise InputError("topology.edges", [i, j], f"edges join two different agents in 0..{n - 1}")
        pair = frozenset((int(i), int(j)))
        if pair in seen:  # the graph is undirected: [i, j] and [j, i] are one edge, and a second weight is ambiguous
            raise InputError("topology.edges", [i, j], f"each edge once (undirected: [{i}, {j}] and [{j}, {i}] are "
                             f"the same edge); it repeats edge {seen[pair]}, {list(edges[seen[pair]])}")
        seen[pair] = k
        w = 1.0 if weights is None else float(weights[k])
        if not w > 0:
            raise InputError("topology.weights", w, "weights must be > 0")
        a[i, j] = a[j, i] = w
    return Topology(a, "edges:" + ",".join(f"{i}-{j}" for i, j in edges))


#: float64 (n, n) arrays alive at once while a graph is built and validated (the matrix, its transpose
#: difference, the comparison temporaries and the stored copy): what a dense graph costs in memory.
DENSE_COPIES = 6


def _check_n(n: int, minimum: int, kind: str) -> None:
    if not isinstance(n, int | np.integer) or n < minimum:
        raise InputError(f"topology.{kind}.n", n, f"number of agents must be an integer >= {minimum}")
    from cosim.resources import check_memory

    check_memory(f"topology.{kind}.n", int(n), DENSE_COPIES * 8.0 * float(n) ** 2,
                 f"a dense {n} x {n} graph")


_SPELLINGS = "paper, complete:N, path:N, star:N, ring:N, random:N:P:SEED, edges:0-1,1-2,..."


def parse_topology(spec: str, n: int | None = None) -> Topology:
    """Parse the CLI spelling of a topology.

    ``edges:...`` takes its agent count from ``n`` when given, else from the largest index.
    """
    kind, _, rest = spec.strip().partition(":")
    parts = rest.split(":") if rest else []
    try:
        if kind == "paper" and not parts:
            return paper()
        if kind in ("complete", "path", "star", "ring") and len(parts) == 1:
            return {"complete": complete, "path": path, "star": star, "ring": ring}[kind](int(parts[0]))
        if kind == "random" and len(parts) == 3:
            return random_connected(int(parts[0]), float(parts[1]), int(parts[2]))
        if kind == "edges" and rest:
            edges = []
            for item in rest.split(","):
                i, j = item.split("-")
                edges.append((int(i), int(j)))
            size = n if n is not None else 1 + max(max(e) for e in edges)
            return from_edges(size, edges)
    except InputError as exc:
        # The builders name the scenario file's fields (topology.ring.n); the CLI user typed a spelling.
        part = exc.field.removeprefix("topology.")
        raise InputError("topology", spec, f"{part} = {exc.value!r}: {exc.allowed}") from None
    except ValueError:
        raise InputError("topology", spec, f"allowed spellings: {_SPELLINGS}") from None
    raise InputError("topology", spec, f"allowed spellings: {_SPELLINGS}")

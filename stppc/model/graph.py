"""Communication topology (Section 2.1, Lemma 1).

Convention (the one eq. 3 uses): ``a_ij > 0`` means follower i receives y_j from follower j;
``b_i > 0`` means follower i receives the leader. Section 2.1 prints the in-degree as a column
sum ``sum_j a_{j,k}``, which contradicts eq. (3); we use the row sum ``d_i = sum_j a_ij``
(see the reconstruction notes).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import breadth_first_order

__all__ = [
    "GENERATED",
    "EdgeError",
    "Graph",
    "GraphError",
    "base_edges",
    "chain_with_chords",
    "from_arrays",
    "from_edges",
    "generated",
    "has_spanning_tree_from_leader",
    "max_chords",
    "ring",
    "validate",
]


class GraphError(ValueError):
    """Invalid communication topology."""


class EdgeError(GraphError):
    """An invalid entry ``edges[index]`` of an edge list (see :func:`from_edges`).

    Attributes
    ----------
    index : int
        Position of the edge in the list (0-based).
    edge : list
        The edge as given.
    reason : str
        What is wrong with it.
    """

    def __init__(self, index, edge, reason, key="topology"):
        self.index, self.edge, self.reason, self.key = index, edge, reason, key
        super().__init__(f"{key}.edges[{index}]={edge!r}: {reason}")

    def __reduce__(self):  # picklable, like stppc.errors.ConfigError
        return (type(self), (self.index, self.edge, self.reason, self.key))


@dataclass(frozen=True)
class Graph:
    """Weighted directed graph of N followers plus leader pins.

    Attributes
    ----------
    adjacency : scipy.sparse.csr_matrix, shape (N, N)
        A = [a_ij], row i lists the neighbours follower i listens to.
    pins : ndarray, shape (N,)
        Leader pins b_i >= 0 (the diagonal of M = diag(b_i)).
    """

    adjacency: sp.csr_matrix
    pins: np.ndarray

    @property
    def n_agents(self) -> int:
        return self.pins.size

    def in_degree(self) -> np.ndarray:
        """Weighted in-degree d_i = sum_j a_ij (row sums of A, matching eq. 3)."""
        return np.asarray(self.adjacency.sum(axis=1)).ravel()

    def laplacian(self) -> sp.csr_matrix:
        """Laplacian L = D - A."""
        return (sp.diags(self.in_degree()) - self.adjacency).tocsr()

    def delta(self) -> np.ndarray:
        """Delta_i = d_i + b_i, the gain of y_i in zeta_i (eq. 27)."""
        return self.in_degree() + self.pins

    def csr_arrays(self):
        """(indptr, indices, weights) of A for the compiled kernel."""
        a = self.adjacency
        return a.indptr.astype(np.int64), a.indices.astype(np.int64), a.data.astype(float)


def from_edges(n_agents, edges, pins, key="topology"):
    """Build a :class:`Graph` from ``(receiver, sender, weight)`` triples (1-based agent ids,
    as in the paper's figures) and a pin vector, validating it.

    Raises
    ------
    EdgeError
        On an edge that is not a triple, a receiver or sender that is not an int (a bool,
        ``2.7`` or ``2.0`` is refused, not truncated) or out of ``1..n_agents``, a self-loop (Section
        2.1: ``a_kk = 0``), a weight that is not finite and > 0, or a (receiver, sender) pair
        given twice (``A`` holds one weight per pair; summing repeats would hide a typo).
    GraphError
        On a wrong pin vector, or a graph without a directed spanning tree rooted at the
        leader (Section 2.1, Lemma 1).
    """
    pins = np.asarray(pins, dtype=float)
    if pins.shape != (n_agents,):
        raise GraphError(f"{key}.pins: expected {n_agents} values (one per follower), got {list(pins.ravel())}")
    if not np.all(np.isfinite(pins)) or np.any(pins < 0):
        raise GraphError(f"{key}.pins: pins must be finite and >= 0, got {list(pins)}")
    rows, cols, vals = [], [], []
    first = {}  # (receiver, sender) -> index of the edge that gave it
    for k, e in enumerate(edges):
        row = isinstance(e, (list, tuple, np.ndarray))
        shown = list(e) if row else e
        if not row or len(e) != 3:
            raise EdgeError(k, shown, "each edge is [receiver, sender, weight]", key)
        for role, x in (("receiver", e[0]), ("sender", e[1])):
            if isinstance(x, bool) or not isinstance(x, (int, np.integer)):
                raise EdgeError(k, shown, f"the {role} must be an integer follower id in "
                                f"1..{n_agents}, got {x!r}", key)
        i, j = int(e[0]), int(e[1])
        if not (1 <= i <= n_agents and 1 <= j <= n_agents):
            raise EdgeError(k, shown, f"agent index out of 1..{n_agents}", key)
        if i == j:
            raise EdgeError(k, shown, f"self-loop a_{i}{i} (the paper requires a_kk = 0, "
                            "Section 2.1)", key)
        w = e[2]
        if isinstance(w, bool) or not isinstance(w, (int, float, np.integer, np.floating)) \
                or not np.isfinite(w) or w <= 0:
            raise EdgeError(k, shown, f"weight must be finite and > 0, got {w!r} (a_ij > 0 "
                            "for an edge, Section 2.1)", key)
        if (i, j) in first:
            m = first[(i, j)]
            raise EdgeError(k, shown, f"duplicate edge: follower {i} already receives follower "
                            f"{j} in {key}.edges[{m}]={list(edges[m])!r}; a_{i}{j} is one weight, "
                            "give the pair once", key)
        first[(i, j)] = k
        rows.append(i - 1)
        cols.append(j - 1)
        vals.append(float(w))
    adj = sp.csr_matrix((vals, (rows, cols)), shape=(n_agents, n_agents))
    adj.sum_duplicates()  # no duplicates left; canonical CSR: sorted column indices per row
    g = Graph(adjacency=adj, pins=pins)
    validate(g, key=key)
    return g


def from_arrays(adjacency, pins, key="topology"):
    """Build and validate a :class:`Graph` from a dense or sparse adjacency matrix."""
    a = sp.csr_matrix(adjacency, dtype=float)
    n = a.shape[0]
    if a.shape != (n, n):
        raise GraphError(f"{key}.adjacency: must be square, got shape {a.shape}")
    if a.diagonal().any():
        raise GraphError(f"{key}.adjacency: self-loops on the diagonal are not allowed")
    if a.nnz and (np.any(a.data <= 0) or not np.all(np.isfinite(a.data))):
        raise GraphError(f"{key}.adjacency: weights must be finite and > 0")
    g = Graph(adjacency=a, pins=np.asarray(pins, dtype=float))
    validate(g, key=key)
    return g


def has_spanning_tree_from_leader(graph: Graph) -> bool:
    """True if every follower is reachable from the leader along directed edges
    (leader -> i when b_i > 0, j -> i when a_ij > 0): a directed spanning tree rooted at the
    leader (Lemma 1)."""
    n = graph.n_agents
    # Information flows j -> i when a_ij > 0, i.e. along the transpose of A; node n is the leader.
    flow = sp.bmat([[graph.adjacency.T, None], [sp.csr_matrix(graph.pins.reshape(1, n)), sp.csr_matrix((1, 1))]])
    reached = breadth_first_order(sp.csr_matrix(flow), n, directed=True, return_predecessors=False)
    return reached.size == n + 1


#: Graphs :func:`validate` has passed, by their arrays (a sweep builds the same topology for
#: thousands of runs; the check is a pure function of A and B).
_VALID: dict[tuple, bool] = {}


def validate(graph: Graph, key="topology") -> None:
    """Check Lemma 1: a directed spanning tree rooted at the leader exists and L + B is
    invertible. Raises :class:`GraphError` naming ``key``."""
    a = graph.adjacency.tocsr()
    seen = (a.shape, a.indptr.tobytes(), a.indices.tobytes(), a.data.tobytes(),
            np.asarray(graph.pins, dtype=float).tobytes())
    if seen in _VALID:
        return
    _check(graph, key)
    if len(_VALID) >= 256:  # a sweep over generated topologies: keep the cache small
        _VALID.clear()
    _VALID[seen] = True


def _check(graph: Graph, key: str) -> None:
    if not np.any(graph.pins > 0):
        raise GraphError(f"{key}.pins: no follower receives the leader (all b_i = 0): {list(graph.pins)}")
    if not has_spanning_tree_from_leader(graph):
        unreached = _unreached(graph)
        raise GraphError(
            f"{key}: no directed spanning tree rooted at the leader; followers {unreached} "
            "cannot be reached from it"
        )
    h = (graph.laplacian() + sp.diags(graph.pins)).tocsc()
    try:
        # deferred: scipy's submodule takes ~0.8 s to load; only this function needs it
        from scipy.sparse.linalg import splu

        lu = splu(h)
        d = np.abs(lu.U.diagonal())
        if np.any(d <= 1e-12 * max(1.0, d.max())):
            raise RuntimeError
    except RuntimeError as exc:  # pragma: no cover - implied by the spanning tree
        raise GraphError(f"{key}: L + B is singular") from exc


def _unreached(graph: Graph):
    n = graph.n_agents
    flow = sp.bmat([[graph.adjacency.T, None], [sp.csr_matrix(graph.pins.reshape(1, n)), sp.csr_matrix((1, 1))]])
    reached = set(breadth_first_order(sp.csr_matrix(flow), n, directed=True, return_predecessors=False).tolist())
    return [i + 1 for i in range(n) if i not in reached]


#: Generated topologies (``topology.kind``) and their base edges (before chords).
GENERATED = ("ring", "chain_chords")


def base_edges(kind, n_agents, weight=1.0):
    """The deterministic edges of a generated topology, as ``(receiver, sender, weight)``.

    * ``ring``: follower i+1 receives follower i (i = 1..N-1) and follower 1 receives follower
      N (the closing edge N -> 1), so every follower has exactly one neighbour; N = 1 has no
      edge (it would be a self-loop), N = 2 has 2 -> 1 and 1 -> 2.
    * ``chain_chords``: follower i+1 receives follower i (i = 1..N-1), no closing edge.
    """
    if kind not in GENERATED:
        raise GraphError(f"unknown generated topology {kind!r}; choose one of {GENERATED}")
    edges = [(i + 1, i, weight) for i in range(1, n_agents)]
    if kind == "ring" and n_agents >= 2:
        edges.append((1, n_agents, weight))
    return edges


def max_chords(kind, n_agents) -> int:
    """Most chords that fit: the ordered pairs (i, j), i != j, not already a base edge."""
    return n_agents * (n_agents - 1) - len(base_edges(kind, n_agents))


def _chords(rng, n_agents, have, n_chords, weight):
    """``n_chords`` distinct random edges (i, j), i != j, outside ``have`` (updated).

    Always terminates. While at least half of the free pairs remain (the usual, sparse case)
    pairs are drawn and rejected as before (so a seed gives the same chords as it always
    did); beyond that, and if the bounded number of draws should ever run out, the remaining
    chords are drawn without replacement from the list of free pairs."""
    free = n_agents * (n_agents - 1) - len(have)
    if n_chords > free:
        raise GraphError(f"n_chords={n_chords}: at most {free} chords fit on {n_agents} followers")
    out = []
    if 2 * n_chords <= free:
        budget = 1000 + 100 * n_chords  # draws; each succeeds with probability >= 1/8
        while len(out) < n_chords and budget > 0:
            budget -= 1
            i, j = rng.integers(1, n_agents + 1, size=2)
            if i != j and (i, j) not in have:
                have.add((int(i), int(j)))
                out.append((int(i), int(j), weight))
    if len(out) < n_chords:
        pool = [(i, j) for i in range(1, n_agents + 1) for j in range(1, n_agents + 1)
                if i != j and (i, j) not in have]
        for k in rng.permutation(len(pool))[: n_chords - len(out)]:
            i, j = pool[k]
            have.add((i, j))
            out.append((i, j, weight))
    return out


def generated(kind, n_agents, n_chords=0, seed=0, weight=1.0):
    """A generated topology: the :func:`base_edges` of ``kind``, the leader pinning follower 1
    only (b_1 = 1, b_i = 0 otherwise), plus ``n_chords`` distinct random extra edges (i, j),
    i != j, not already present, drawn with ``numpy.random.default_rng(seed)``. The leader ->
    1 -> 2 -> ... -> N path gives the directed spanning tree rooted at the leader of Section
    2.1 / Lemma 1 by construction; :func:`from_edges` checks it anyway.

    Raises
    ------
    GraphError
        If more than :func:`max_chords` chords are asked for.
    """
    edges = base_edges(kind, n_agents, weight)
    if n_chords > max_chords(kind, n_agents):
        raise GraphError(f"n_chords={n_chords}: at most {max_chords(kind, n_agents)} chords fit "
                         f"on a {kind} of {n_agents} followers")
    rng = np.random.default_rng(seed)
    edges += _chords(rng, n_agents, {(e[0], e[1]) for e in edges}, n_chords, weight)
    pins = np.zeros(n_agents)
    pins[0] = 1.0
    return from_edges(n_agents, edges, pins)


def ring(n_agents, n_chords=0, seed=0, weight=1.0):
    """Directed ring (``topology.kind=ring``): leader -> 1, 1 -> 2 -> ... -> N -> 1, plus
    ``n_chords`` random chords (see :func:`generated`)."""
    return generated("ring", n_agents, n_chords, seed, weight)


def chain_with_chords(n_agents, n_chords=0, seed=0, weight=1.0):
    """Chain with random chords (``topology.kind=chain_chords``): leader -> 1 -> 2 -> ... ->
    N, no closing edge, plus ``n_chords`` random chords (see :func:`generated`). A scalable
    test topology; with 0 chords follower N hears only N-1."""
    return generated("chain_chords", n_agents, n_chords, seed, weight)

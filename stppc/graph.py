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


class GraphError(ValueError):
    """Invalid communication topology."""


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
    GraphError
        On a bad index, self-loop, non-positive weight, wrong pin length, or a graph without a
        directed spanning tree rooted at the leader.
    """
    pins = np.asarray(pins, dtype=float)
    if pins.shape != (n_agents,):
        raise GraphError(f"{key}.pins: expected {n_agents} values (one per follower), got {list(pins.ravel())}")
    if not np.all(np.isfinite(pins)) or np.any(pins < 0):
        raise GraphError(f"{key}.pins: pins must be finite and >= 0, got {list(pins)}")
    rows, cols, vals = [], [], []
    for e in edges:
        if len(e) != 3:
            raise GraphError(f"{key}.edges: each edge is [receiver, sender, weight], got {list(e)}")
        i, j, w = int(e[0]), int(e[1]), float(e[2])
        if not (1 <= i <= n_agents and 1 <= j <= n_agents):
            raise GraphError(f"{key}.edges: agent index out of 1..{n_agents} in edge {list(e)}")
        if i == j:
            raise GraphError(f"{key}.edges: self-loop a_{i}{i} in edge {list(e)} (the paper requires a_kk = 0)")
        if not np.isfinite(w) or w <= 0:
            raise GraphError(f"{key}.edges: weight must be finite and > 0, got {w} in edge {list(e)}")
        rows.append(i - 1)
        cols.append(j - 1)
        vals.append(w)
    adj = sp.csr_matrix((vals, (rows, cols)), shape=(n_agents, n_agents))
    adj.sum_duplicates()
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


def validate(graph: Graph, key="topology") -> None:
    """Check Lemma 1: a directed spanning tree rooted at the leader exists and L + B is
    invertible. Raises :class:`GraphError` naming ``key``."""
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


def ring_with_chords(n_agents, n_chords=0, seed=0, weight=1.0):
    """A scalable test topology: leader -> 1, i -> i+1 around a directed chain, plus
    ``n_chords`` random extra edges. Has a spanning tree by construction."""
    rng = np.random.default_rng(seed)
    edges = [(i + 1, i, weight) for i in range(1, n_agents)]
    have = {(e[0], e[1]) for e in edges}
    while len(edges) < n_agents - 1 + n_chords:
        i, j = rng.integers(1, n_agents + 1, size=2)
        if i != j and (i, j) not in have:
            have.add((int(i), int(j)))
            edges.append((int(i), int(j), weight))
    pins = np.zeros(n_agents)
    pins[0] = 1.0
    return from_edges(n_agents, edges, pins)

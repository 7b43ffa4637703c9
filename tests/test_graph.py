import numpy as np
import pytest

from stppc.model import graph

pytestmark = [pytest.mark.unit]


def test_paper_topology():
    g = graph.from_edges(3, [(2, 1, 1.0), (3, 2, 1.0)], [1, 0, 1])
    np.testing.assert_allclose(g.in_degree(), [0, 1, 1])
    np.testing.assert_allclose(g.delta(), [1, 1, 2])
    np.testing.assert_allclose(g.laplacian().toarray(), [[0, 0, 0], [-1, 1, 0], [0, -1, 1]])
    assert graph.has_spanning_tree_from_leader(g)


def test_no_spanning_tree():
    with pytest.raises(graph.GraphError, match="cannot be reached"):
        graph.from_edges(3, [(2, 1, 1.0)], [1, 0, 0])


def test_no_pin():
    with pytest.raises(graph.GraphError, match="no follower receives the leader"):
        graph.from_edges(2, [(2, 1, 1.0), (1, 2, 1.0)], [0, 0])


def test_a_graph_checked_before_does_not_let_another_through():
    """validate remembers the graphs it passed, by their arrays: the same graph again passes,
    one that differs in a weight, an edge or a pin is checked afresh (and refused if bad)."""
    edges = [(2, 1, 1.0), (3, 2, 1.0)]
    graph.from_edges(3, edges, [1, 0, 1])
    graph.from_edges(3, edges, [1, 0, 1])  # remembered
    with pytest.raises(graph.GraphError, match="no follower receives the leader"):
        graph.from_edges(3, edges, [0, 0, 0])
    with pytest.raises(graph.GraphError, match="cannot be reached"):
        graph.from_edges(3, [(2, 1, 1.0)], [1, 0, 0])
    with pytest.raises(graph.GraphError, match="cannot be reached"):
        graph.from_edges(3, [(2, 1, 1.0), (1, 3, 1.0)], [1, 0, 0])


@pytest.mark.parametrize("edge,msg", [((1, 1, 1.0), "self-loop"), ((2, 1, -1.0), "weight"),
                                      ((4, 1, 1.0), "out of"), ((2, 1, 0.0), "weight")])
def test_bad_edges(edge, msg):
    with pytest.raises(graph.GraphError, match=msg):
        graph.from_edges(3, [edge, (3, 1, 1.0), (2, 1, 1.0)], [1, 0, 0])


def test_large_sparse_chain_with_chords():
    g = graph.chain_with_chords(20000, n_chords=50, seed=3)
    assert g.adjacency.nnz == 20000 - 1 + 50
    assert graph.has_spanning_tree_from_leader(g)
    indptr, indices, w = g.csr_arrays()
    assert indptr.size == 20001 and indices.size == w.size

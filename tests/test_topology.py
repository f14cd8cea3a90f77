"""Graph builders checked against closed-form Laplacian spectra."""

import numpy as np
import pytest

from cosim.errors import InputError
from cosim.network import topology as topo


def spectrum(t):
    return np.sort(np.linalg.eigvalsh(t.laplacian))


@pytest.mark.parametrize("n", [3, 5, 8])
def test_known_laplacian_spectra(n):
    k = np.arange(n)
    np.testing.assert_allclose(spectrum(topo.complete(n)), np.sort(np.r_[0.0, np.full(n - 1, n)]), atol=1e-12)
    np.testing.assert_allclose(spectrum(topo.ring(n)), np.sort(2 - 2 * np.cos(2 * np.pi * k / n)), atol=1e-12)
    np.testing.assert_allclose(spectrum(topo.path(n)), np.sort(2 - 2 * np.cos(np.pi * k / n)), atol=1e-12)
    np.testing.assert_allclose(spectrum(topo.star(n)), np.sort(np.r_[0.0, np.ones(n - 2), n]), atol=1e-12)


def test_paper_graph_is_the_path_with_uav3_in_the_middle():
    t = topo.paper()
    np.testing.assert_array_equal(t.degrees, [1, 1, 2])
    assert sorted(t.edges) == [(0, 2), (1, 2)]
    # Same graph as path 0-2-1: relabelling the path's middle node gives the same adjacency.
    perm = [0, 2, 1]
    np.testing.assert_array_equal(topo.path(3).adjacency[np.ix_(perm, perm)], t.adjacency)


def test_random_connected_is_connected_and_reproducible():
    for seed in range(20):
        t = topo.random_connected(12, 0.1, seed)
        assert t.is_connected()
        # Connected <=> the Laplacian's second eigenvalue is positive (Fiedler).
        assert spectrum(t)[1] > 1e-9
    np.testing.assert_array_equal(
        topo.random_connected(10, 0.3, 7).adjacency, topo.random_connected(10, 0.3, 7).adjacency
    )
    assert not np.array_equal(topo.random_connected(10, 0.3, 7).adjacency, topo.random_connected(10, 0.3, 8).adjacency)


def test_edges_and_weights():
    t = topo.from_edges(4, [(0, 1), (1, 2), (2, 3)], [1.0, 2.0, 0.5])
    np.testing.assert_allclose(t.degrees, [1.0, 3.0, 2.5, 0.5])
    np.testing.assert_allclose(t.laplacian.sum(axis=1), 0.0)


@pytest.mark.parametrize("edges", [[(0, 1), (0, 1)], [(0, 1), (1, 2), (1, 0)]])
def test_a_repeated_edge_is_refused(edges):
    """Undirected: [0, 1] and [1, 0] are one edge; a second one (with its own weight) was silently last-wins."""
    with pytest.raises(InputError, match="each edge once"):
        topo.from_edges(3, edges, [1.0] * len(edges))


@pytest.mark.parametrize(
    "spec, n_expected",
    [("paper", 3), ("complete:4", 4), ("path:5", 5), ("star:6", 6), ("ring:7", 7), ("random:9:0.2:3", 9),
     ("edges:0-1,1-2,2-3", 4)],
)
def test_parse_spellings(spec, n_expected):
    assert topo.parse_topology(spec).n == n_expected


@pytest.mark.parametrize("spec", ["pentagon", "ring:2", "complete:x", "edges:0-0", "random:5:1.5:1", "path"])
def test_bad_spellings_name_the_field(spec):
    with pytest.raises(InputError) as err:
        topo.parse_topology(spec)
    assert "topology" in str(err.value)


def test_asymmetric_adjacency_rejected():
    a = np.array([[0, 1, 0], [0, 0, 1], [0, 1, 0]], dtype=float)
    with pytest.raises(InputError, match="symmetric"):
        topo.Topology(a)


def test_negative_weight_and_self_loop_rejected():
    with pytest.raises(InputError, match=">= 0"):
        topo.Topology(np.array([[0, -1.0], [-1.0, 0]]))
    with pytest.raises(InputError, match="diagonal"):
        topo.Topology(np.array([[1.0, 1.0], [1.0, 0]]))

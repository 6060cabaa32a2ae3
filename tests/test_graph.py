"""Tests for ppc_marl.scenario.graph against hand-derived incidence matrices, Laplacians and
edge sets."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from ppc_marl.scenario.graph import Graph, check_tree, incidence_matrix, sensing_edges

# A tree on 4 agents with mixed orientations: agent 1 is the tail of edges 1, 2 and
# the head of edge 0 (the paper's tree {12, 23, 24} in 0-based indices).
PAPER_EDGES = [(0, 1), (1, 2), (1, 3)]
PAPER_D = np.array(
    [
        [1.0, 0.0, 0.0],
        [-1.0, 1.0, 1.0],
        [0.0, -1.0, 0.0],
        [0.0, 0.0, -1.0],
    ]
)

TREES = {
    "paper": (4, PAPER_EDGES),
    "chain5": (5, [(0, 1), (1, 2), (2, 3), (3, 4)]),
    "star5": (5, [(0, 1), (0, 2), (0, 3), (0, 4)]),
    "mixed": (6, [(1, 0), (1, 2), (3, 1), (2, 4), (5, 2)]),
    "pair": (2, [(1, 0)]),
}


def _cycle_from_message(msg: str) -> list[int]:
    m = re.search(r"cycle ((?:agent_\d+-)+agent_\d+)", msg)
    assert m, f"no cycle named in {msg!r}"
    return [int(a) for a in re.findall(r"agent_(\d+)", m.group(1))]


def _assert_is_cycle(cycle: list[int], edges, expected_nodes: set[int]) -> None:
    """``cycle`` is closed, visits exactly ``expected_nodes`` once, and walks real edges."""
    assert cycle[0] == cycle[-1], cycle
    assert len(cycle) - 1 == len(expected_nodes), cycle
    assert set(cycle[:-1]) == expected_nodes, cycle
    undirected = {frozenset(e) for e in edges}
    for a, b in zip(cycle[:-1], cycle[1:], strict=True):
        assert frozenset((a, b)) in undirected, (a, b, cycle)


# ---------------------------------------------------------------------- incidence
def test_incidence_matrix_matches_hand_written():
    d = incidence_matrix(4, PAPER_EDGES)
    assert d.shape == (4, 3)
    np.testing.assert_array_equal(d, PAPER_D)


def test_incidence_matrix_reversed_edge_flips_column():
    d = incidence_matrix(3, [(1, 0), (1, 2)])
    np.testing.assert_array_equal(d, [[-1.0, 0.0], [1.0, 1.0], [0.0, -1.0]])


@pytest.mark.parametrize("name", sorted(TREES))
def test_kron_incidence_stacks_tail_minus_head(name):
    n, edges = TREES[name]
    rng = np.random.default_rng(42)
    p = rng.normal(size=(n, 3))
    d = incidence_matrix(n, edges)
    stacked = np.kron(d.T, np.eye(3)) @ p.reshape(-1)
    expected = np.concatenate([p[t] - p[h] for t, h in edges])
    np.testing.assert_allclose(stacked, expected, rtol=0, atol=1e-12)


@pytest.mark.parametrize("name", sorted(TREES))
def test_edge_laplacian_positive_definite_for_trees(name):
    n, edges = TREES[name]
    d = incidence_matrix(n, edges)
    assert np.all(d.sum(axis=0) == 0)  # every column has one +1 and one -1
    eig = np.linalg.eigvalsh(d.T @ d)
    assert eig.min() > 1e-9, eig


def test_edge_laplacian_singular_with_a_cycle():
    # the triangle 0->1->2->0: the cycle vector (1, 1, 1) is in the null space of D
    edges = [(0, 1), (1, 2), (2, 0)]
    d = incidence_matrix(3, edges)
    np.testing.assert_allclose(d.T @ d @ np.ones(3), 0.0, atol=1e-12)
    assert abs(np.linalg.eigvalsh(d.T @ d).min()) < 1e-9


@pytest.mark.parametrize("name", sorted(TREES))
def test_node_laplacian_is_degree_minus_adjacency(name):
    n, edges = TREES[name]
    deg = np.zeros((n, n))
    adj = np.zeros((n, n))
    for a, b in edges:
        deg[a, a] += 1
        deg[b, b] += 1
        adj[a, b] = adj[b, a] = 1
    d = incidence_matrix(n, edges)
    np.testing.assert_array_equal(d @ d.T, deg - adj)


def test_paper_laplacian_by_hand():
    d = incidence_matrix(4, PAPER_EDGES)
    lap = np.array(
        [
            [1, -1, 0, 0],
            [-1, 3, -1, -1],
            [0, -1, 1, 0],
            [0, -1, 0, 1],
        ],
        dtype=float,
    )
    np.testing.assert_array_equal(d @ d.T, lap)
    np.testing.assert_array_equal(d.T @ d, [[2.0, -1.0, -1.0], [-1.0, 2.0, 1.0], [-1.0, 1.0, 2.0]])


# ---------------------------------------------------------------------- check_tree
@pytest.mark.parametrize("name", sorted(TREES))
def test_check_tree_accepts_trees(name):
    n, edges = TREES[name]
    check_tree(n, edges)  # no exception
    check_tree(n, np.asarray(edges))


def test_check_tree_names_the_cycle_1_2_3():
    edges = [(0, 1), (1, 2), (2, 3), (3, 1)]
    with pytest.raises(ValueError, match=r"not a tree.*cycle agent_\d") as exc:
        check_tree(4, edges)
    _assert_is_cycle(_cycle_from_message(str(exc.value)), edges, {1, 2, 3})


def test_check_tree_names_the_triangle():
    edges = [(0, 1), (1, 2), (0, 2)]
    with pytest.raises(ValueError, match="cycle") as exc:
        check_tree(3, edges)
    _assert_is_cycle(_cycle_from_message(str(exc.value)), edges, {0, 1, 2})


def test_check_tree_names_a_long_cycle_away_from_agent_0():
    # a tail 0-1 hanging off the 5-cycle 1-2-3-4-5-1, plus a leaf 6 on agent 3
    edges = [(0, 1), (1, 2), (2, 3), (3, 4), (4, 5), (5, 1), (3, 6)]
    with pytest.raises(ValueError, match="cycle") as exc:
        check_tree(7, edges)
    _assert_is_cycle(_cycle_from_message(str(exc.value)), edges, {1, 2, 3, 4, 5})


def test_check_tree_names_disconnected_agents():
    with pytest.raises(ValueError, match=r"not connected.*agents \[2, 3\]"):
        check_tree(4, [(0, 1), (2, 3)])
    with pytest.raises(ValueError, match=r"not connected.*agents \[4\]"):
        check_tree(5, [(0, 1), (1, 2), (2, 3)])


def test_check_tree_no_edges_is_not_connected():
    with pytest.raises(ValueError, match=r"not connected.*agents \[1\]"):
        check_tree(2, np.zeros((0, 2), dtype=int))


def test_check_tree_rejects_self_loop():
    with pytest.raises(ValueError, match=r"edge 1 = \(2, 2\).*self-loop"):
        check_tree(3, [(0, 1), (2, 2)])


@pytest.mark.parametrize("edges", [[(0, 1), (1, 0)], [(0, 1), (0, 1)]])
def test_check_tree_rejects_repeated_edges(edges):
    with pytest.raises(ValueError, match=r"edges 0 and 1 both join agents 0 and 1"):
        check_tree(3, edges + [(1, 2)])


@pytest.mark.parametrize("bad", [(0, 3), (3, 0), (-1, 1), (0, 7)])
def test_check_tree_rejects_out_of_range_indices(bad):
    with pytest.raises(ValueError, match=r"edge 1 = .*must be in \[0, 2\]"):
        check_tree(3, [(0, 1), bad])


def test_graph_constructor_runs_the_tree_check():
    with pytest.raises(ValueError, match="cycle"):
        Graph(3, np.array([(0, 1), (1, 2), (2, 0)]))
    with pytest.raises(ValueError, match="not connected"):
        Graph(4, np.array([(0, 1), (2, 3)]))


# ---------------------------------------------------------------------- sensing_edges
def test_sensing_edges_right_triangle():
    # |01| = 3, |02| = 4, |12| = 5
    p = np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0], [0.0, 4.0, 0.0]])
    assert sensing_edges(p, np.full(3, 4.5)) == [(0, 1), (0, 2)]
    assert sensing_edges(p, np.full(3, 5.5)) == [(0, 1), (0, 2), (1, 2)]
    assert sensing_edges(p, np.full(3, 2.0)) == []


def test_sensing_edges_is_strict():
    p = np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0], [0.0, 4.0, 0.0]])
    # exactly at range is not sensed
    assert sensing_edges(p, np.full(3, 3.0)) == []
    assert sensing_edges(p, np.full(3, 4.0)) == [(0, 1)]
    assert sensing_edges(p, np.full(3, 5.0)) == [(0, 1), (0, 2)]


def test_sensing_edges_mutual_uses_min_range():
    p = np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0], [0.0, 4.0, 0.0]])
    # agent 1 sees 3.5 m: pair 01 (3 m) yes, pair 12 (5 m) no though agent 2 sees 10 m
    assert sensing_edges(p, np.array([10.0, 3.5, 10.0])) == [(0, 1), (0, 2)]
    # agent 1 sees 2.9 m only: 01 drops although agent 0 sees 10 m
    assert sensing_edges(p, np.array([10.0, 2.9, 10.0])) == [(0, 2)]
    # agent 0 short-sighted: only 12 (5 m) survives
    assert sensing_edges(p, np.array([1.0, 6.0, 6.0])) == [(1, 2)]


def test_sensing_edges_tail_is_lower_index_sorted():
    # agents listed so that the close pairs are (3, 0), (2, 1) and (3, 1)
    p = np.array([[10.0, 0.0, 0.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [9.0, 0.0, 0.0]])
    # |30| = 1, |21| = 1, |31| = 9 (> 2), |20| = 9, |32| = 8
    assert sensing_edges(p, np.full(4, 2.0)) == [(0, 3), (1, 2)]
    out = sensing_edges(p, np.full(4, 9.5))
    expected = sorted(
        (i, j) for i in range(4) for j in range(i + 1, 4) if np.linalg.norm(p[i] - p[j]) < 9.5
    )
    assert out == expected
    assert all(isinstance(a, int) and isinstance(b, int) for a, b in out)


def test_sensing_edges_paper_positions_have_the_cycle():
    # the paper's initial positions with s = sqrt(17): pairs by hand
    # |01| = sqrt(12), |02| = 6, |03| = sqrt(19.25), |12| = sqrt(8), |13| = sqrt(1.25),
    # |23| = sqrt(3.25)
    p = np.array([[0.0, 0.0, 0.0], [2.0, 2.0, 2.0], [2.0, 4.0, 4.0], [2.0, 3.0, 2.5]])
    s = np.full(4, math.sqrt(17.0))
    assert sensing_edges(p, s) == [(0, 1), (1, 2), (1, 3), (2, 3)]


def test_sensing_edges_in_3d():
    p = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [-1.0, -1.0, -1.0]])
    # |01| = |02| = sqrt(3) = 1.732, |12| = 2 sqrt(3) = 3.464
    assert sensing_edges(p, np.full(3, 1.8)) == [(0, 1), (0, 2)]
    assert sensing_edges(p, np.full(3, 1.7)) == []


# ---------------------------------------------------------------------- Graph
@pytest.mark.parametrize("name", sorted(TREES))
def test_graph_csr_matches_incidence(name):
    n, edges = TREES[name]
    g = Graph(n, np.asarray(edges))
    d = incidence_matrix(n, edges)
    ptr, nbr, edge, sign = g.csr
    assert ptr[0] == 0 and ptr[-1] == 2 * len(edges)
    for i in range(n):
        sl = slice(ptr[i], ptr[i + 1])
        expected_edges = np.flatnonzero(d[i])  # increasing edge order
        np.testing.assert_array_equal(edge[sl], expected_edges)
        np.testing.assert_array_equal(sign[sl], d[i, expected_edges])
        for k, j in zip(edge[sl], nbr[sl], strict=True):
            t, h = edges[k]
            assert j == (h if i == t else t)
        assert g.neighbours(i) == nbr[sl].tolist()


def test_graph_paper_properties_by_hand():
    g = Graph(4, np.array(PAPER_EDGES))
    assert g.m == 3
    np.testing.assert_array_equal(g.tails, [0, 1, 1])
    np.testing.assert_array_equal(g.heads, [1, 2, 3])
    np.testing.assert_array_equal(g.degree, [1, 3, 1, 1])
    assert g.max_degree == 3
    np.testing.assert_array_equal(g.incidence, PAPER_D)
    ptr, nbr, edge, sign = g.csr
    np.testing.assert_array_equal(ptr, [0, 1, 4, 5, 6])
    np.testing.assert_array_equal(nbr, [1, 0, 2, 3, 1, 1])
    np.testing.assert_array_equal(edge, [0, 0, 1, 2, 1, 2])
    np.testing.assert_array_equal(sign, [1, -1, 1, 1, -1, -1])
    assert g.neighbours(1) == [0, 2, 3]


def test_graph_edges_are_read_only_copy():
    e = np.array(PAPER_EDGES)
    g = Graph(4, e)
    e[0, 0] = 3  # mutating the input does not reach the graph
    np.testing.assert_array_equal(g.edges[0], [0, 1])
    with pytest.raises(ValueError):
        g.edges[0, 0] = 2

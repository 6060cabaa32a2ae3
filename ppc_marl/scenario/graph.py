"""The sensing graph at t = 0: edge lists, incidence matrix and the tree check.

Edge ``k = (l_k, m_k)`` has tail ``l_k`` and head ``m_k``. The incidence matrix ``D``
(N x M) has ``D[l_k, k] = +1`` and ``D[m_k, k] = -1`` (Mesbahi & Egerstedt), so that
``(D^T kron I_3) p`` stacks ``p_l - p_m`` (``eq:p tilde``).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import breadth_first_order, connected_components

__all__ = ["Graph", "sensing_edges", "check_tree", "incidence_matrix"]


def sensing_edges(positions: np.ndarray, sensing_range: np.ndarray) -> list[tuple[int, int]]:
    """Mutual-sensing edges ``{i, j}`` with ``||p_i - p_j|| < min(s_i, s_j)``, tail ``i < j``.

    Parameters
    ----------
    positions : (N, 3) array [m]
        Agent positions ``p_i``.
    sensing_range : (N,) array [m]
        Each agent's sensing range ``s_i``.

    Returns
    -------
    list of (int, int)
        The edges ``(i, j)`` with ``i < j``, sorted by ``i`` then ``j``; empty when no
        pair senses each other.
    """
    from scipy.spatial import cKDTree  # imported on use: only explicit formations need it

    positions = np.asarray(positions, dtype=float)
    s = np.asarray(sensing_range, dtype=float)
    pairs = cKDTree(positions).query_pairs(r=float(s.max()), output_type="ndarray")
    if len(pairs) == 0:
        return []
    dist = np.linalg.norm(positions[pairs[:, 0]] - positions[pairs[:, 1]], axis=1)
    keep = dist < np.minimum(s[pairs[:, 0]], s[pairs[:, 1]])
    pairs = np.sort(pairs[keep], axis=1)
    order = np.lexsort((pairs[:, 1], pairs[:, 0]))
    return [(int(a), int(b)) for a, b in pairs[order]]


def _adjacency(n: int, edges: np.ndarray):
    rows = np.concatenate([edges[:, 0], edges[:, 1]]) if len(edges) else np.zeros(0, int)
    cols = np.concatenate([edges[:, 1], edges[:, 0]]) if len(edges) else np.zeros(0, int)
    return coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n)).tocsr()


def _tree_path(pred: np.ndarray, a: int, b: int) -> list[int]:
    """Path from a to b in the BFS tree given by predecessors ``pred``."""
    up_a = [a]
    while pred[up_a[-1]] >= 0:
        up_a.append(int(pred[up_a[-1]]))
    up_b = [b]
    while pred[up_b[-1]] >= 0:
        up_b.append(int(pred[up_b[-1]]))
    common = set(up_a) & set(up_b)
    ia = next(i for i, v in enumerate(up_a) if v in common)
    ib = up_b.index(up_a[ia])
    return up_a[: ia + 1] + up_b[:ib][::-1]


def check_tree(n: int, edges) -> None:
    """Raise ``ValueError`` unless ``edges`` form a tree on agents ``0..n-1``.

    The message names the offending edge, the cycle (agents in order) or the agents
    that are not connected to agent 0.

    Parameters
    ----------
    n : int
        Number of agents.
    edges : (M, 2) int array_like
        Edge ``k`` is ``(edges[k, 0], edges[k, 1])``; any shape that reshapes to (M, 2).

    Raises
    ------
    ValueError
        If an edge names an agent outside ``0..n-1``, is a self-loop or repeats another
        edge, or the graph is not connected, or it has a cycle (not ``n - 1`` edges).

    Examples
    --------
    >>> from ppc_marl.scenario.graph import check_tree
    >>> check_tree(3, [(0, 1), (1, 2)])
    >>> check_tree(3, [(0, 1), (1, 2), (2, 0)])
    Traceback (most recent call last):
    ...
    ValueError: the graph is not a tree: it has the cycle agent_1-agent_0-agent_2-agent_1 ...
    """
    e = np.asarray(edges, dtype=int).reshape(-1, 2)
    for k, (a, b) in enumerate(e):
        if not (0 <= a < n and 0 <= b < n):
            raise ValueError(f"edge {k} = ({a}, {b}): agent indices must be in [0, {n - 1}]")
        if a == b:
            raise ValueError(f"edge {k} = ({a}, {b}): a self-loop is not an edge")
    seen: dict[tuple[int, int], int] = {}
    for k, (a, b) in enumerate(e):
        key = (min(a, b), max(a, b))
        if key in seen:
            raise ValueError(
                f"edges {seen[key]} and {k} both join agents {key[0]} and {key[1]}: "
                "the graph must be a tree (no repeated edges)"
            )
        seen[key] = k
    adj = _adjacency(n, e)
    n_comp, labels = connected_components(adj, directed=False)
    if n_comp > 1:
        lost = np.flatnonzero(labels != labels[0]).tolist()
        raise ValueError(
            f"the graph is not connected: agents {lost} have no path to agent 0 "
            f"({n_comp} components); the sensing graph at t=0 must be a tree"
        )
    if len(e) != n - 1:
        order, pred = breadth_first_order(adj, 0, directed=False, return_predecessors=True)
        pred = np.where(pred < 0, -1, pred)
        for a, b in e:
            if pred[b] != a and pred[a] != b:
                cycle = _tree_path(pred, int(a), int(b))
                names = "-".join(f"agent_{i}" for i in cycle + [cycle[0]])
                raise ValueError(
                    f"the graph is not a tree: it has the cycle {names} "
                    f"({len(e)} edges for {n} agents, a tree has {n - 1}); "
                    "give the edges explicitly ([graph] edges = ...) or move the agents"
                )


def incidence_matrix(n: int, edges) -> np.ndarray:
    """Incidence matrix ``D`` (N x M): +1 at each edge's tail, -1 at its head.

    Parameters
    ----------
    n : int
        Number of agents N.
    edges : (M, 2) int array_like
        Edge ``k`` is ``(tail l_k, head m_k)``.

    Returns
    -------
    (N, M) float array
        ``D[l_k, k] = +1``, ``D[m_k, k] = -1``, zero elsewhere.

    Examples
    --------
    >>> from ppc_marl.scenario.graph import incidence_matrix
    >>> incidence_matrix(3, [(0, 1), (1, 2)])
    array([[ 1.,  0.],
           [-1.,  1.],
           [ 0., -1.]])
    """
    e = np.asarray(edges, dtype=int).reshape(-1, 2)
    d = np.zeros((n, len(e)))
    d[e[:, 0], np.arange(len(e))] = 1.0
    d[e[:, 1], np.arange(len(e))] = -1.0
    return d


@dataclass(frozen=True, eq=False)
class Graph:
    """A tree on ``n`` agents with oriented edges ``(tails[k], heads[k])``.

    Parameters
    ----------
    n : int
        Number of agents.
    edges : (M, 2) int array
        Edge ``k`` is ``(tail l_k, head m_k)``.
    """

    n: int
    edges: np.ndarray

    def __post_init__(self) -> None:
        e = np.asarray(self.edges, dtype=np.int64).reshape(-1, 2).copy()
        check_tree(self.n, e)
        e.setflags(write=False)
        object.__setattr__(self, "edges", e)

    @property
    def m(self) -> int:
        """Number of edges M."""
        return len(self.edges)

    @property
    def tails(self) -> np.ndarray:
        """Tail ``l_k`` of every edge, shape (M,)."""
        return self.edges[:, 0]

    @property
    def heads(self) -> np.ndarray:
        """Head ``m_k`` of every edge, shape (M,)."""
        return self.edges[:, 1]

    @cached_property
    def incidence(self) -> np.ndarray:
        """Incidence matrix ``D(G)``, shape (N, M)."""
        return incidence_matrix(self.n, self.edges)

    @cached_property
    def degree(self) -> np.ndarray:
        """Number of edges at each agent, shape (N,)."""
        return np.bincount(self.edges.ravel(), minlength=self.n)

    @property
    def max_degree(self) -> int:
        """Largest degree (0 without agents): the neighbour slots of an observation."""
        return int(self.degree.max()) if self.n else 0

    @cached_property
    def csr(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Per-agent incidence lists ``(ptr, neighbour, edge, sign)``.

        Agent ``i``'s incident edges are ``edge[ptr[i]:ptr[i+1]]``, in increasing edge
        order, with ``neighbour`` the other end and ``sign = D[i, edge]`` (+1 tail, -1 head).
        """
        m = self.m
        agent = np.concatenate([self.tails, self.heads])
        other = np.concatenate([self.heads, self.tails])
        edge = np.concatenate([np.arange(m), np.arange(m)])
        sign = np.concatenate([np.ones(m), -np.ones(m)])
        order = np.lexsort((edge, agent))
        ptr = np.zeros(self.n + 1, dtype=np.int64)
        np.cumsum(np.bincount(agent, minlength=self.n), out=ptr[1:])
        return (
            ptr,
            other[order].astype(np.int64),
            edge[order].astype(np.int64),
            sign[order].astype(np.float64),
        )

    def neighbours(self, i: int) -> list[int]:
        """Agent ``i``'s neighbours, in increasing order of the edge joining them.

        Parameters
        ----------
        i : int
            Agent index, ``0 <= i < n``.

        Returns
        -------
        list of int
            The other end of each of ``i``'s incident edges.
        """
        ptr, nbr, _, _ = self.csr
        return nbr[ptr[i] : ptr[i + 1]].tolist()

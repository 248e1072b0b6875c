"""Graph precomputations on DTMCs (host, scipy.sparse.csgraph; no JAX): which
states can reach which, and the P = 0 / P = 1 states of a reachability property.

`Graph` holds a matrix's edges with P > 0 both ways, built once for all the
properties of a model; the functions take it or the matrix itself.
"""

from __future__ import annotations

import functools

import numpy as np
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph


class Graph:
    """The edges with P > 0 of a DTMC's CSR matrix: forward (row → column) and
    backward (column → row), as CSR arrays, and each backward edge's row, for
    breadth-first searches either way (the backward ones built on first use:
    a forward search alone does not need them)."""

    def __init__(self, matrix: sp.csr_matrix):
        m = matrix.tocsr()
        self.n = m.shape[0]
        if not np.all(m.data > 0):  # explicit zeros are not edges
            m = m.copy()
            m.data = (m.data > 0).astype(np.float64)
            m.eliminate_zeros()
        self._pattern = m
        self.indptr, self.indices = m.indptr, m.indices

    @functools.cached_property
    def back(self) -> tuple[np.ndarray, np.ndarray]:
        """(each backward edge's column, its row), rows sorted."""
        back = self._pattern.T.tocsr()  # SciPy's transpose: a counting sort
        return back.indices, np.repeat(np.arange(self.n), np.diff(back.indptr))


def csr_indptr(rows: np.ndarray, n: int) -> np.ndarray:
    """The CSR indptr [n + 1] of entries whose rows `rows` (in 0..n−1) are sorted."""
    out = np.zeros(n + 1, np.int64)
    np.cumsum(np.bincount(rows, minlength=n), out=out[1:])
    return out


def _graph(matrix) -> Graph:
    return matrix if isinstance(matrix, Graph) else Graph(matrix)


def _search(indptr: np.ndarray, indices: np.ndarray, seeds: np.ndarray) -> np.ndarray:
    """States reached from the `seeds` mask along the CSR edges (indptr, indices)."""
    n = indptr.size - 1
    if not seeds.any():
        return np.zeros(n, bool)
    # A super-source n with edges to every seed, appended to the CSR arrays (no
    # column has entries in n): one matrix built, one search.
    seed_ids = np.flatnonzero(seeds)
    nnz = indptr[-1]
    ptr = np.append(indptr, nnz + seed_ids.size)
    idx = np.concatenate([indices[:nnz], seed_ids]).astype(ptr.dtype)
    g = sp.csr_matrix((np.ones(idx.size), idx, ptr), shape=(n + 1, n + 1))
    order = csgraph.breadth_first_order(g, n, directed=True, return_predecessors=False)
    out = np.zeros(n + 1, bool)
    out[order] = True
    return out[:n]


def reachable_from(matrix, sources: np.ndarray) -> np.ndarray:
    """States reachable from any of `sources` (a mask) along edges with P > 0
    (`matrix`: a CSR matrix or its Graph)."""
    g = _graph(matrix)
    return _search(g.indptr, g.indices, np.asarray(sources, bool))


def prob01(matrix, target: np.ndarray, avoid=None):
    """(no, yes) masks: P = 0 and P = 1 states for F target (targets absorbing),
    or for (¬avoid) U target when `avoid` (a mask) is given: avoid states that are
    not targets are absorbing and count as failure. `matrix`: a CSR matrix or its
    Graph."""
    g = _graph(matrix)
    target = np.asarray(target, bool)
    stop = target if avoid is None else target | np.asarray(avoid, bool)
    # Backward edges, less those leaving a target (or avoided) state: absorbing.
    back_indices, back_row = g.back
    keep = ~stop[back_indices]
    indptr, indices = csr_indptr(back_row[keep], g.n), back_indices[keep]
    no = ~_search(indptr, indices, target)
    # States that can reach `no` while avoiding the target are not prob-1.
    yes = ~_search(indptr, indices, no)
    return no, yes | target

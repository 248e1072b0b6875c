"""Graph precomputations on DTMCs (host, scipy.sparse.csgraph; no JAX): which
states can reach which, and the P = 0 / P = 1 states of a reachability property.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph


def _reachable(adj_t: sp.csr_matrix, seeds: np.ndarray) -> np.ndarray:
    """States from which `seeds` are reachable, given the transposed adjacency."""
    n = adj_t.shape[0]
    if not seeds.any():
        return np.zeros(n, bool)
    # A super-source n with edges to every seed; BFS over the reversed graph. The
    # extra row is appended to the CSR arrays directly (no column has entries in
    # n), one matrix built instead of a stack of them.
    seed_ids = np.flatnonzero(seeds)
    nnz = adj_t.indptr[-1]
    indptr = np.append(adj_t.indptr, nnz + seed_ids.size)
    indices = np.concatenate([adj_t.indices[:nnz], seed_ids]).astype(indptr.dtype)
    g = sp.csr_matrix((np.ones(indices.size), indices, indptr), shape=(n + 1, n + 1))
    order = csgraph.breadth_first_order(g, n, directed=True, return_predecessors=False)
    out = np.zeros(n + 1, bool)
    out[order] = True
    return out[:n]


def _pattern(matrix: sp.csr_matrix) -> sp.csr_matrix:
    """The edges with P > 0, as a 0/1 CSR copy."""
    m = matrix.tocsr(copy=True)
    m.data = (m.data > 0).astype(np.float64)
    m.eliminate_zeros()
    return m


def reachable_from(matrix: sp.csr_matrix, sources: np.ndarray) -> np.ndarray:
    """States reachable from any of `sources` (a mask) along edges with P > 0."""
    # _reachable searches backwards over a transposed adjacency: given the forward
    # one, it finds the states reachable from the seeds.
    return _reachable(_pattern(matrix), np.asarray(sources, bool))


def prob01(matrix: sp.csr_matrix, target: np.ndarray, avoid=None):
    """(no, yes) masks: P = 0 and P = 1 states for F target (targets absorbing),
    or for (¬avoid) U target when `avoid` (a mask) is given: avoid states that are
    not targets are absorbing and count as failure."""
    target = np.asarray(target, bool)
    stop = target if avoid is None else target | np.asarray(avoid, bool)
    m = _pattern(matrix)
    # Targets (and avoided states) are absorbing for the property.
    keep = np.repeat(~stop, np.diff(m.indptr))
    m.data = m.data * keep
    m.eliminate_zeros()
    adj_t = m.T.tocsr()
    no = ~_reachable(adj_t, target)
    # States that can reach `no` while avoiding the target are not prob-1.
    yes = ~_reachable(adj_t, no)
    return no, yes | target

"""Certified reachability, until and rewards on the host (NumPy/SciPy, no JAX): the
one-shot path of `mjx-standup check`, which pays no import or compile of JAX.

For each property, on the states reachable from the initial states only:
1. graph precomputation (`graph.prob01`): P = 0 and P = 1 states, the rest `maybe`;
2. a direct solve of (I − P_mm) x = c, and of (I − P_mm) v = 1 (v: the expected
   number of steps in `maybe`): unknowns in the reverse topological order of the
   strongly connected components, so that an acyclic block is one triangular
   substitution and one of small components an LU without fill outside them;
   where a component is larger (over 64 states), Jacobi-preconditioned
   BiCGSTAB first and SuperLU (its own ordering) only if that candidate's
   certificate (step 3) is not within 2ε;
3. the certificate of `reach.certify`: η from the residuals, l = x − ηv and
   u = x + ηv, checked numerically to satisfy F(u) ≤ u and F(l) ≥ l for the
   monotone operator F(y) = P_mm y + c, whose fixed point on `maybe` is unique, so
   l ≤ x* ≤ u;
4. where that bound is not within 2ε (or the check fails), interval iteration in
   the self-loop-free (Jacobi) form from (l, u), or from (0, 1), for at most
   `max_sweeps`; the bound reported is what was proven, "certified" only if ≤ ε.

A direct solve answers stiff chains (self-loops near 1) in milliseconds where
iteration needs millions of sweeps. Bounded properties (F<=k, U<=k) are k exact
mat-vecs whose only error is floating-point rounding, bounded by k·(d+1)·u (d the
longest row, u the unit roundoff). Values of states the initial states cannot
reach are not computed: they read NaN, and no bound speaks of them.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph
import scipy.sparse.linalg as spla

from mjx_standup.verify.graph import Graph, csr_indptr, prob01, reachable_from

DEFAULT_EPSILON = 1e-6
EPS = np.finfo(np.float64).eps
# Largest strongly connected component solved in topological order by an LU
# without reordering (fill stays inside its block and the rows below it).
_SMALL_COMPONENT = 64


@dataclass(frozen=True)
class ReachResult:
    """P(F target) (or another property's value) from every state, with a
    certified error bound."""

    values: np.ndarray  # [S] float64, midpoint of [lower, upper]
    lower: np.ndarray  # [S] float64
    upper: np.ndarray  # [S] float64
    bound: float  # max_s (upper − lower) / 2 over the states it is about
    certified: bool  # bound ≤ the requested epsilon
    iterations: int  # Krylov iterations + interval-iteration sweeps
    method: str  # which candidate the certificate started from
    seconds: float

    def at(self, state: int) -> float:
        return float(self.values[state])


def _certify(a: sp.csr_matrix, c: np.ndarray, x: np.ndarray, v: np.ndarray):
    """(lower, upper, ok) around x for y = A y + c (A substochastic, the maybe
    block), given v ≈ (I − A)⁻¹ 1; the check is numerical, not assumed."""
    finite = np.all(np.isfinite(x)) and np.all(np.isfinite(v))
    if not finite:
        return None
    v = np.maximum(v, 1.0)
    r_x = a @ x + c - x
    r_v = a @ v + 1.0 - v
    slack = 1.0 - np.max(np.abs(r_v), initial=0.0)
    if slack <= 1e-12:
        return None
    eta = (4.0 * np.max(np.abs(r_x), initial=0.0) + 64 * EPS * max(1.0, np.max(
        np.abs(x), initial=0.0))) / slack  # fmt: skip
    lo, up = x - eta * v, x + eta * v
    if np.all(a @ up + c <= up) and np.all(a @ lo + c >= lo):
        return lo, up
    return None


def _interval(a, c, lo, up, epsilon, max_sweeps, clip=(0.0, 1.0)):
    """Interval iteration y ← (A_off y + c) / (1 − A_ss) from sound (lo, up)."""
    if np.max(up - lo, initial=0.0) <= 2 * epsilon:
        return lo, up, 0  # already within 2ε: nothing to build or sweep
    diag = a.diagonal()
    off = (a - sp.diags(diag)).tocsr()
    stay = np.maximum(1.0 - diag, 0.0)
    scale = np.where(stay > 0, stay, np.finfo(float).tiny)
    k = 0
    while np.max(up - lo, initial=0.0) > 2 * epsilon and k < max_sweeps:
        lo = np.maximum(lo, (off @ lo + c) / scale)
        up = np.minimum(up, (off @ up + c) / scale)
        if clip is not None:
            lo, up = np.clip(lo, *clip), np.clip(up, *clip)
        k += 1
    return lo, up, k


def _direct(
    a: sp.csr_matrix, c: np.ndarray, components=None
) -> tuple[np.ndarray, np.ndarray, str]:
    """(x, v, how): x and v solve (I − A) x = c and (I − A) v = 1, by the structure
    of A; how is "triangular", "block-lu" or "lu".

    The strongly connected components of A, in the reverse topological order
    scipy labels them (checked on every edge, not assumed), order the unknowns so
    that each depends only on earlier ones: with every component a single state
    the system is triangular and solved by one substitution (both right-hand
    sides at once); with small components it is block triangular and an LU in
    that order fills in only inside and below the diagonal blocks; otherwise
    SuperLU picks the order (COLAMD)."""
    n = a.shape[0]
    ones = np.ones(n)
    k, label = _components(a) if components is None else components
    small = np.bincount(label).max(initial=0) <= _SMALL_COMPONENT
    if small and np.all(np.repeat(label, np.diff(a.indptr)) >= label[a.indices]):
        perm = np.argsort(label, kind="stable")
        inv = np.empty(n, np.int64)
        inv[perm] = np.arange(n)
        if k == n:
            how, xv = "triangular", _triangular(a, c, perm, inv)
        else:
            # I − A with rows and columns renumbered by inv, built in one go (the
            # conversion sums a self-loop into the diagonal and sorts each row).
            diag = np.arange(n)
            rows = np.concatenate([inv[np.repeat(diag, np.diff(a.indptr))], diag])
            cols = np.concatenate([inv[a.indices], diag])
            vals = np.concatenate([-a.data, ones])
            system = sp.csc_matrix((vals, (rows, cols)), shape=(n, n))
            how = "block-lu"
            lu = spla.splu(system, permc_spec="NATURAL", diag_pivot_thresh=0.0)
            xv = lu.solve(np.column_stack([c[perm], ones]))
        xv = xv[inv]
    else:
        how = "lu"
        lu = spla.splu((sp.identity(n, format="csc") - a.tocsc()).tocsc())
        xv = lu.solve(np.column_stack([c, ones]))
    x, v = np.ascontiguousarray(xv.T)
    return x, v, how


def _triangular(a: sp.csr_matrix, c: np.ndarray, perm, inv) -> np.ndarray:
    """[n, 2], in the order perm: the solution of (I − A) [x v] = [c 1] where
    renumbering the states by inv (perm its inverse) puts every state's successors
    in A before it, a self-loop aside, so that I − A is lower triangular. The rows
    are scaled to a unit diagonal here and the matrix handed to SuperLU's
    triangular solve as CSC, to be overwritten: the scaling `spsolve_triangular`
    does otherwise (a sparse product) and its copies cost more than the
    substitution on a model of a few thousand states."""
    n = a.shape[0]
    rows = np.repeat(np.arange(n), np.diff(a.indptr))
    loop = rows == a.indices
    diag = 1.0 - np.bincount(rows[loop], weights=a.data[loop], minlength=n)
    if not np.all(diag > 0):
        raise np.linalg.LinAlgError("a self-loop of probability 1 in the block")
    off = ~loop
    # L = D⁻¹ (I − A) renumbered: −a_rs / d_r off the diagonal, 1 on it.
    r = np.concatenate([inv[rows[off]], np.arange(n)])
    col = np.concatenate([inv[a.indices[off]], np.arange(n)])
    vals = np.concatenate([-a.data[off] / diag[rows[off]], np.ones(n)])
    system = sp.csc_matrix((vals, (r, col)), shape=(n, n))
    rhs = (np.column_stack([c, np.ones(n)]) / diag[:, None])[perm]
    return spla.spsolve_triangular(
        system, rhs, lower=True, overwrite_A=True, overwrite_b=True,
        unit_diagonal=True,
    )  # fmt: skip


def _solve_block(a, c, epsilon, max_sweeps, clip=(0.0, 1.0)):
    """Certified bounds on the fixed point of y = A y + c (the maybe block): the
    first candidate whose certificate is within 2ε, else the tightest one, then
    interval iteration where the bound is not yet within 2ε."""
    n = a.shape[0]
    if n == 0:
        return np.zeros(0), np.zeros(0), 0, "direct"
    best = None  # (gap, lower, upper, method)
    for x, v, how in _candidates(a, c):
        if clip is not None:
            x = np.clip(x, *clip)
        cert = _certify(a, c, x, v)
        if cert is None:
            continue
        lo, up = cert
        if clip is not None:
            lo, up = np.clip(lo, *clip), np.clip(up, *clip)
        gap = float(np.max(up - lo))
        if best is None or gap < best[0]:
            best = (gap, lo, up, how)
        if gap <= 2 * epsilon:
            break
    if best is None:
        if clip is None:
            raise ValueError("could not certify the expected-reward solution")
        best = (1.0, np.zeros(n), np.ones(n), "interval")
    _, lo, up, method = best
    lo, up, k = _interval(a, c, lo, up, epsilon, max_sweeps, clip)
    return lo, up, k, method


def _candidates(a, c):
    """(x, v, method) candidates for the certificate, cheapest first: the direct
    solve where the strongly connected components are small; where one is
    larger, BiCGSTAB first (SuperLU's fill on such a block grows fast: 4 s on a
    learned model of 12,000 states whose largest component has 970, over 10
    minutes at 54,268, where BiCGSTAB takes 0.04 s), the LU only if its
    candidate's certificate is not within 2ε. A singular LU gives none."""
    components = _components(a)  # computed once, for both
    if np.bincount(components[1]).max(initial=0) > _SMALL_COMPONENT:
        xv = _krylov(a, c)
        if xv is not None:
            yield xv[0], xv[1], "krylov"
    try:
        x, v, _ = _direct(a, c, components)
    except (RuntimeError, np.linalg.LinAlgError):  # singular: not on a maybe block
        return
    yield x, v, "direct"


def _components(a: sp.csr_matrix) -> tuple[int, np.ndarray]:
    """(count, label per state) of the strongly connected components of A."""
    return csgraph.connected_components(a, directed=True, connection="strong")


def _krylov(a: sp.csr_matrix, c: np.ndarray, maxiter: int = 2000):
    """(x, v) from Jacobi-preconditioned BiCGSTAB on (I − A) x = c and
    (I − A) v = 1, or None where a solve breaks down or is not finite (whether
    they are good enough is the certificate's to say)."""
    n = a.shape[0]
    system = (sp.identity(n, format="csr") - a).tocsr()
    d = system.diagonal()
    if np.any(d <= 0):
        return None
    m = sp.diags(1.0 / d)
    out = []
    for b in (c, np.ones(n)):
        y, info = spla.bicgstab(system, b, rtol=1e-13, atol=0.0, maxiter=maxiter, M=m)
        if info < 0 or not np.all(np.isfinite(y)):
            return None
        out.append(y)
    return out


def _block(matrix: sp.csr_matrix, idx: np.ndarray, into: np.ndarray | None = None):
    """(A, c): A = matrix[idx][:, idx] as CSR, c the sums of each of those rows
    over the columns in the mask `into` (None: no c), cut from the CSR arrays by
    NumPy (idx sorted; a few array operations against SciPy's fancy indexing,
    which costs more than the solve on a small model)."""
    indptr = matrix.indptr
    starts = indptr[idx]
    counts = indptr[idx + 1] - starts
    offsets = np.cumsum(counts) - counts
    pos = np.repeat(starts - offsets, counts) + np.arange(int(counts.sum()))
    cols, vals = matrix.indices[pos], matrix.data[pos]
    row = np.repeat(np.arange(idx.size), counts)
    renumber = np.full(matrix.shape[1], -1, np.int64)
    renumber[idx] = np.arange(idx.size)
    new = renumber[cols]
    keep = new >= 0
    a = sp.csr_matrix(
        (
            vals[keep],
            new[keep].astype(matrix.indices.dtype),
            csr_indptr(row[keep], idx.size),
        ),
        shape=(idx.size, idx.size),
    )
    if into is None:
        return a, None
    c = np.bincount(row, weights=np.where(into[cols], vals, 0.0), minlength=idx.size)
    return a, c


def live_states(matrix: sp.csr_matrix | Graph, inits) -> np.ndarray:
    """The states reachable from the initial states `inits` (ids): what every
    property of a model is computed on (pass it as `live` to check several;
    `matrix` may be its `graph.Graph`)."""
    n = matrix.n if isinstance(matrix, Graph) else matrix.shape[0]
    start = np.zeros(n, bool)
    start[np.asarray(inits, np.int64)] = True
    return reachable_from(matrix, start)


def until(
    matrix: sp.csr_matrix,
    target: np.ndarray,
    *,
    avoid: np.ndarray | None = None,
    inits: np.ndarray,
    epsilon: float = DEFAULT_EPSILON,
    max_sweeps: int = 100_000,
    live: np.ndarray | None = None,
    graph: Graph | None = None,
) -> ReachResult:
    """P((¬avoid) U target), or P(F target) without `avoid`, from every state
    reachable from `inits` (a list of state ids; `live`: their live_states, and
    `graph` the matrix's Graph, where the caller has them)."""
    t0 = time.perf_counter()
    target = np.asarray(target, bool)
    graph = Graph(matrix) if graph is None else graph
    live = live_states(graph, inits) if live is None else live
    no, yes = prob01(graph, target, avoid=avoid)
    maybe = live & ~no & ~yes
    idx = np.flatnonzero(maybe)
    a, c = _block(matrix, idx, yes)
    lo_m, up_m, k, method = _solve_block(a, c, epsilon, max_sweeps)
    fixed = np.where(yes, 1.0, 0.0)
    return _result(fixed, live, idx, lo_m, up_m, epsilon, k, method, t0)


def _result(fixed, live, idx, lo_m, up_m, tolerance, k, method, t0):
    """The ReachResult with `fixed` values outside the solved block `idx`, the
    block's certified bounds, NaN where the initial states cannot reach."""
    lower = fixed.astype(np.float64)
    upper = lower.copy()
    lower[idx], upper[idx] = lo_m, up_m
    lower[~live], upper[~live] = np.nan, np.nan
    bound = float(np.max(up_m - lo_m, initial=0.0) / 2)
    return ReachResult(
        values=(lower + upper) / 2,
        lower=lower,
        upper=upper,
        bound=bound,
        certified=bound <= tolerance,
        iterations=int(k),
        method=method,
        seconds=time.perf_counter() - t0,
    )


def bounded_until(
    matrix: sp.csr_matrix,
    target: np.ndarray,
    steps: int,
    *,
    avoid: np.ndarray | None = None,
    inits: np.ndarray,
    live: np.ndarray | None = None,
    graph: Graph | None = None,
) -> ReachResult:
    """P((¬avoid) U≤k target): k mat-vecs; the bound is their rounding."""
    t0 = time.perf_counter()
    target = np.asarray(target, bool)
    stop = target if avoid is None else target | np.asarray(avoid, bool)
    if live is None:
        live = live_states(matrix if graph is None else graph, inits)
    x = target.astype(np.float64)
    go = ~stop
    for _ in range(steps):
        x = np.where(go, matrix @ x, x)
    d = int(np.max(np.diff(matrix.indptr), initial=0))
    bound = float(steps * (d + 1) * EPS / 2)
    lower, upper = np.clip(x - bound, 0, 1), np.clip(x + bound, 0, 1)
    lower[~live], upper[~live] = np.nan, np.nan
    x = np.where(live, x, np.nan)
    return ReachResult(
        values=x,
        lower=lower,
        upper=upper,
        bound=bound,
        certified=True,
        iterations=steps,
        method="bounded",
        seconds=time.perf_counter() - t0,
    )


def reward_to_reach(
    matrix: sp.csr_matrix,
    target: np.ndarray,
    rewards: np.ndarray,
    *,
    inits: np.ndarray,
    epsilon: float = DEFAULT_EPSILON,
    max_sweeps: int = 100_000,
    live: np.ndarray | None = None,
    graph: Graph | None = None,
) -> ReachResult:
    """Expected reward accumulated until the target is reached (state rewards
    earned in each state before leaving it, as Storm's R=? [F target]); +inf
    where P(F target) < 1. The bound is absolute, on the finite values."""
    t0 = time.perf_counter()
    target = np.asarray(target, bool)
    graph = Graph(matrix) if graph is None else graph
    live = live_states(graph, inits) if live is None else live
    _, finite = prob01(graph, target)  # P(F target) = 1: a finite reward
    idx = np.flatnonzero(live & finite & ~target)
    a, _ = _block(matrix, idx)
    c = np.asarray(rewards, np.float64)[idx]
    lo_m, up_m, k, method = _solve_block(a, c, epsilon, max_sweeps, clip=None)
    fixed = np.where(finite, 0.0, np.inf)
    tolerance = epsilon * max(1.0, float(np.max(np.abs(up_m), initial=0)))
    return _result(fixed, live, idx, lo_m, up_m, tolerance, k, method, t0)

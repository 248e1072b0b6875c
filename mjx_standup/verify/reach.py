"""Sound reachability P(F target) on sparse DTMCs, as jitted fixed points.

Method (graph precomputation before numerics):
1. Graph precomputation (host, scipy.sparse.csgraph): `no` = states that cannot
   reach the target (value 0), `yes` = target states and those that reach it with
   probability 1 (every path avoiding the target can still reach it). The rest are
   `maybe` states, where the fixed point x = P_mm x + b is unique.
2. A fast candidate: BiCGSTAB (jax.scipy.sparse.linalg) on (I − P_mm) x = b,
   float64; or the host's direct solve (`host._direct`) as the fallback.
   Solving (I − P_mm) v = 1 too gives v, the expected number of steps in `maybe`.
3. Certification: with η from the residuals, u = x + ηv and l = x − ηv satisfy
   F(u) ≤ u and F(l) ≥ l (checked numerically, not assumed). By monotonicity of the
   Bellman operator F and uniqueness of its fixed point on `maybe`, l ≤ x* ≤ u.
4. Interval iteration from (l, u) (or from (0, 1) when certification fails) in a
   `lax.while_loop` until max(u − l) ≤ 2ε; the midpoint is reported with the
   certified bound max(u − l)/2 ≤ ε.

`reach` solves K targets of one DTMC in one batched program; `reach_many` the
targets of several DTMCs ([model, target, state], operators padded to common
sizes). Every mat-vec is an operator's `matvec`: `Ell` by default (each row's
first entries in a padded [n_pad, width] block, a gather and a row sum, and the
longer rows' rest as a sorted `segment_sum` of static size; `ell_shape` picks
the width for a batch), or `Coo` (one sorted `segment_sum`), `layout="coo"`.

Plain value iteration with a "successive iterates differ < ε" stop is unsound:
it is never used here. Interval iteration alone is sound but needs
~N² steps on a gambler's ruin of size N; the Krylov candidate makes that O(1)
iterations of refinement in practice, while keeping the certificate.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse as sp

from mjx_standup.verify.dtmc import UNSAFE_LABELS, Dtmc
from mjx_standup.verify.graph import prob01
from mjx_standup.verify.host import DEFAULT_EPSILON, ReachResult, _direct

__all__ = [
    "DEFAULT_EPSILON",
    "ReachResult",
    "prob01",
    "reach",
    "reach_labels",
    "reach_labels_many",
    "reach_many",
]
METHODS = ("auto", "krylov", "direct", "interval")
QUICK_SWEEPS = 256  # interval-iteration sweeps "auto" tries before a Krylov solve


# ------------------------------------------------------------- numerics (jax)


def _bucket(n: int, lo: int = 256) -> int:
    """Pad sizes to powers of two so that compiled programs are reused."""
    return max(lo, 1 << int(np.ceil(np.log2(max(n, 1)))))


class Coo(NamedTuple):
    """A padded sparse operator as COO triples in CSR order: rows sorted, the
    padding entries last, in the padding state n_pad − 1, with value 0."""

    rows: jax.Array  # [E_pad] int32
    cols: jax.Array  # [E_pad] int32
    vals: jax.Array  # [E_pad]

    def matvec(self, x):
        # Rows are sorted (padding last): the sorted scatter is ~2x faster.
        return jax.ops.segment_sum(
            self.vals * x[self.cols],
            self.rows,
            num_segments=x.shape[0],
            indices_are_sorted=True,
        )

    def off_diagonal(self) -> Coo:
        return self._replace(vals=jnp.where(self.rows == self.cols, 0.0, self.vals))

    def row_sums(self, n: int):
        return jax.ops.segment_sum(
            self.vals, self.rows, num_segments=n, indices_are_sorted=True
        )


class Ell(NamedTuple):
    """The same operator with each row's first `width` entries in a padded
    [n_pad, width] block (ELL: a gather and a sum along the row, no scatter) and
    the rest of the longer rows ("spill", a static size) as sorted COO. On an
    H100 a sweep of both bounds over 9 paper-size models took 0.37 ms this way
    against 2.27 ms by one scatter per bound (BENCHMARKS.md, matvec layouts)."""

    cols: jax.Array  # [n_pad, width] int32 (padding slots: n_pad − 1, value 0)
    vals: jax.Array  # [n_pad, width]
    spill_rows: jax.Array  # [spill] int32, sorted (padding: n_pad − 1, value 0)
    spill_cols: jax.Array  # [spill] int32
    spill_vals: jax.Array  # [spill]

    def spill_sum(self, v, n: int):
        """Per-row sums of `v`, one value per spill entry (0 without a spill)."""
        if self.spill_rows.shape[-1] == 0:  # static: no row is longer than width
            return 0.0
        return jax.ops.segment_sum(
            v, self.spill_rows, num_segments=n, indices_are_sorted=True
        )

    def matvec(self, x):
        spill = self.spill_sum(self.spill_vals * x[self.spill_cols], x.shape[0])
        return jnp.sum(self.vals * x[self.cols], axis=-1) + spill

    def off_diagonal(self) -> Ell:
        diag = self.cols == jnp.arange(self.cols.shape[0])[:, None]
        return self._replace(
            vals=jnp.where(diag, 0.0, self.vals),
            spill_vals=jnp.where(
                self.spill_rows == self.spill_cols, 0.0, self.spill_vals
            ),
        )

    def row_sums(self, n: int):
        return jnp.sum(self.vals, axis=-1) + self.spill_sum(self.spill_vals, n)


Operator = Coo | Ell
LAYOUTS = ("ell", "coo")
# What one spilled entry (a scatter-add) costs against one ELL slot (a gather
# and a row sum). Per element on the pipe operator (benchmarks/matvec_layouts.py,
# 2026-12-22) a scatter-add cost ~11 slots on an H100 and ~3 on the 2-core CPU;
# in the batched repair on the H100 (benchmarks/bench_sweep_verify.py
# --spill-cost) 16 picked width 64 and no spill, 8.2 s for 9 paper-size
# scenarios, where 8 picked width 32 with a 262,144-entry spill (15.6 s) and 1
# width 16 (17.0 s). `ell_shape` weighs the block's padding against the spill
# with it.
SPILL_COST = 16.0
WIDTHS = tuple(1 << k for k in range(2, 10))  # 4 … 512


def ell_shape(lengths, n_pad: int) -> tuple[int, int]:
    """(width, spill) of the ELL layout for a batch of operators whose real rows
    have `lengths` (one int array per operator): the width of least cost
    n_pad·width + SPILL_COST·spill (every operator pays the same), the spill
    padded to a bucket (0: none)."""
    best = None
    for width in WIDTHS:
        spill = max(int(np.maximum(np.asarray(n) - width, 0).sum()) for n in lengths)
        pad = _bucket(spill) if spill else 0
        cost = n_pad * width + SPILL_COST * pad
        if best is None or cost < best[0]:
            best = (cost, width, pad)
    return best[1], best[2]


def row_lengths(rows, n_pad: int):
    """[n_pad] entries per row of sorted padded rows [E_pad], the padding state's
    (n_pad − 1, last) counted as 0."""
    count = jax.ops.segment_sum(
        jnp.ones_like(rows), rows, num_segments=n_pad, indices_are_sorted=True
    )
    return count.at[n_pad - 1].set(0)


def ell_index(rows, n_pad: int, width: int, spill: int):
    """Where each ELL slot and spill entry of sorted `rows` [E_pad] comes from:
    (slot [n_pad, width] entry index, inside [n_pad, width] bool, spill entry
    indices [spill], spill_in [spill] bool). The padding state n_pad − 1 gets no
    entries (its value is never read). `width` and `spill` are static: `spill`
    must be at least the number of entries past `width` in the real rows
    (`ell_shape` makes it so)."""
    length = row_lengths(rows, n_pad)
    start = jnp.cumsum(length) - length  # rows are sorted: each row's first entry
    j = jnp.arange(width)
    inside = j[None, :] < length[:, None]
    slot = jnp.where(inside, start[:, None] + j[None, :], 0)
    far = (jnp.arange(rows.shape[0]) - start[rows] >= width) & (rows < n_pad - 1)
    (sp,) = jnp.nonzero(far, size=spill, fill_value=0)
    return slot, inside, sp, jnp.arange(spill) < jnp.sum(far)


def to_ell(op: Coo, index) -> Ell:
    """`op` (COO, CSR order) in the ELL layout of `index` (`ell_index`)."""
    slot, inside, sp, sp_in = index
    last = slot.shape[0] - 1
    return Ell(
        jnp.where(inside, op.cols[slot], last),
        jnp.where(inside, op.vals[slot], 0.0),
        jnp.where(sp_in, op.rows[sp], last),
        jnp.where(sp_in, op.cols[sp], last),
        jnp.where(sp_in, op.vals[sp], 0.0),
    )


@partial(jax.jit, static_argnames=("n_pad",))
def _row_lengths(rows, n_pad: int):
    """`row_lengths` of a batch of sorted padded rows [G, E_pad]: [G, n_pad]."""
    return jax.vmap(lambda r: row_lengths(r, n_pad))(rows)


@partial(jax.jit, static_argnames=("n_pad", "width", "spill"))
def _to_ell_batch(op: Coo, n_pad: int, width: int, spill: int) -> Ell:
    return jax.vmap(lambda o: to_ell(o, ell_index(o.rows, n_pad, width, spill)))(op)


def batch_shape(rows, n_pad: int) -> tuple[int, int]:
    """`ell_shape` of a batch of padded operators' rows [G, E_pad] (one small
    device-to-host copy: the row lengths)."""
    return ell_shape(list(np.asarray(_row_lengths(rows, n_pad))), n_pad)


def check_layout(layout: str) -> None:
    """One clear error for a layout that is not one of LAYOUTS."""
    if layout not in LAYOUTS:
        raise ValueError(f"unknown layout {layout!r} (choose from {LAYOUTS})")


def batch_operator(op: Coo, n_pad: int, layout: str = "ell") -> Operator:
    """A batch of padded COO operators [G, ...] in `layout` ("ell" or "coo")."""
    check_layout(layout)
    if layout == "coo":
        return op
    return _to_ell_batch(op, n_pad, *batch_shape(op.rows, n_pad))


def bellman(op: Operator, maybe, yes, x):
    """F(x): P x on `maybe` states, 1 on `yes`, 0 on `no` (all arrays padded)."""
    return jnp.where(maybe, op.matvec(x), yes.astype(x.dtype))


def leaving(op: Operator, n: int):
    """(the operator without its diagonal, Σ_{s' ≠ s} P(s, s') per state).

    The leaving mass is summed from the off-diagonal entries, not computed as
    1 − P(s, s), which would lose all precision on near-one self-loops.
    """
    off = op.off_diagonal()
    return off, off.row_sums(n)


def jacobi(off: Operator, out, maybe, yes, x):
    """The self-loop-eliminated operator F'(x) = Σ_{s'≠s} P(s, s') x(s') / (1 − P_ss).

    Monotone, with the fixed points of F, and F'(x) ≥ x ⟺ F(x) ≥ x on `maybe`
    states, so interval iteration with F' is exactly as sound as with F, and
    much faster where learned models have heavy self-loops.
    """
    px = off.matvec(x)
    scale = jnp.maximum(out, jnp.finfo(x.dtype).tiny)
    return jnp.where(maybe, px / scale, yes.astype(x.dtype))


def krylov_candidate(op: Operator, maybe, yes, x0, v0, tol, maxiter):
    """Jacobi-preconditioned BiCGSTAB for x and v on the maybe system (pure)."""
    n = x0.shape[0]
    mf = maybe.astype(x0.dtype)
    _, out = leaving(op, n)
    dinv = jnp.where(maybe, 1.0 / jnp.maximum(out, 1e-300), 1.0)

    def a(z):
        return z - mf * op.matvec(mf * z)

    b = mf * op.matvec(yes.astype(x0.dtype))
    solve = partial(
        jax.scipy.sparse.linalg.bicgstab,
        a,
        tol=tol,
        maxiter=maxiter,
        M=lambda z: dinv * z,
    )
    x, _ = solve(b, x0=mf * x0)
    v, _ = solve(mf, x0=mf * v0)
    return x, v


def certify(op: Operator, maybe, yes, x, v):
    """Certified (lower, upper, ok) around a candidate x with step counts v.

    Falls back to the trivial bounds (0, 1) on `maybe` when the check fails. Pure
    JAX, usable inside a larger jitted program (repair).
    """
    dt = x.dtype
    F = partial(bellman, op, maybe, yes)
    yesf = yes.astype(dt)
    x = jnp.where(maybe, jnp.clip(x, 0.0, 1.0), yesf)
    v = jnp.where(maybe, jnp.maximum(v, 1.0), 0.0)
    finite = jnp.all(jnp.isfinite(x)) & jnp.all(jnp.isfinite(v))
    x = jnp.where(finite, x, 0.5)
    v = jnp.where(finite, v, 1.0)
    r_x = jnp.where(maybe, F(x) - x, 0.0)
    # v solves v = P_mm v + 1 (no target offset), so its residual uses P v.
    pv = op.matvec(v)
    r_v = jnp.where(maybe, pv + 1.0 - v, 0.0)
    slack = jnp.maximum(1.0 - jnp.max(jnp.abs(r_v)), 1e-300)
    eta = (4.0 * jnp.max(jnp.abs(r_x)) + 64 * jnp.finfo(dt).eps) / slack
    u = jnp.where(maybe, jnp.minimum(x + eta * v, 1.0), yesf)
    lo = jnp.where(maybe, jnp.maximum(x - eta * v, 0.0), yesf)
    ok = finite & (slack > 1e-12) & jnp.all(F(u) <= u) & jnp.all(F(lo) >= lo)
    lo = jnp.where(ok, lo, yesf)
    u = jnp.where(ok, u, jnp.where(maybe, 1.0, yesf))
    return lo, u, ok


def refine(op: Operator, maybe, yes, lo, u, epsilon, max_iter):
    """Interval iteration (Jacobi form) from sound bounds until max(u − lo) ≤ 2ε."""
    off, out = leaving(op, lo.shape[0])
    F = partial(jacobi, off, out, maybe, yes)

    def cond(c):
        lo, u, k = c
        return (jnp.max(u - lo) > 2 * epsilon) & (k < max_iter)

    def body(c):
        lo, u, k = c
        return jnp.maximum(lo, F(lo)), jnp.minimum(u, F(u)), k + 1

    return jax.lax.while_loop(cond, body, (lo, u, jnp.int32(0)))


def _grid(f, shared: int, rest):
    """f batched over problems (leading axis of the arguments after the `shared`
    operator arguments, `rest` giving their in_axes), then over models (every
    array argument's leading axis): [G, K, ...]."""
    inner = jax.vmap(f, in_axes=(None,) * shared + rest)
    return jax.vmap(inner, in_axes=(0,) * shared + tuple(
        None if a is None else 0 for a in rest))  # fmt: skip


_krylov_grid = jax.jit(
    _grid(krylov_candidate, 1, (0, 0, 0, 0, None, None)),
    static_argnames=("maxiter",),
)
_certify_grid = jax.jit(_grid(certify, 1, (0, 0, 0, 0)))
_refine_grid = jax.jit(_grid(refine, 1, (0, 0, 0, 0, None, None)))


# ------------------------------------------------------------------- public


@dataclass(frozen=True)
class PaddedOperator:
    """A DTMC's COO arrays padded to bucket sizes, on the device, in float64."""

    rows: jax.Array  # [E_pad] int32
    cols: jax.Array  # [E_pad] int32
    vals: jax.Array  # [E_pad] float64
    n: int  # real number of states
    n_pad: int

    @staticmethod
    def sizes(dtmc: Dtmc) -> tuple[int, int]:
        return _bucket(dtmc.n_states + 1), _bucket(dtmc.n_transitions)

    @classmethod
    def from_dtmc(cls, dtmc: Dtmc, sizes=None) -> PaddedOperator:
        """The operator padded to its bucket sizes, or to `sizes` = (n_pad,
        e_pad), at least as large (a batch of models)."""
        n, e = dtmc.n_states, dtmc.n_transitions
        n_pad, e_pad = sizes or cls.sizes(dtmc)
        rows = np.full(e_pad, n_pad - 1, np.int32)
        cols = np.full(e_pad, n_pad - 1, np.int32)
        vals = np.zeros(e_pad)
        rows[:e] = np.repeat(np.arange(n, dtype=np.int32), np.diff(dtmc.indptr))
        cols[:e] = dtmc.indices
        vals[:e] = dtmc.probs
        with jax.enable_x64(True):
            return cls(
                jnp.asarray(rows), jnp.asarray(cols), jnp.asarray(vals), n, n_pad
            )

    def pad(self, a, fill=0):
        out = np.full(self.n_pad, fill, dtype=np.asarray(a).dtype)
        out[: self.n] = a
        return out


def _direct_candidate(matrix: sp.csr_matrix, maybe: np.ndarray, yes: np.ndarray):
    """x and v on the maybe states by the host's direct solve (`host._direct`:
    by the system's components, else SuperLU), 0 elsewhere."""
    idx = np.flatnonzero(maybe)
    x = np.zeros(matrix.shape[0])
    v = np.zeros(matrix.shape[0])
    if idx.size:
        sub = matrix[idx]
        a = sub[:, idx].tocsr()
        b = np.asarray(sub[:, np.flatnonzero(yes)].sum(axis=1)).ravel()
        x[idx], v[idx], _ = _direct(a, b)
    return x, v


def reach(
    dtmc: Dtmc,
    targets,
    *,
    epsilon: float = DEFAULT_EPSILON,
    method: str = "auto",
    max_iter: int = 1_000_000,
    krylov_maxiter: int = 2000,
    layout: str = "ell",
) -> list[ReachResult]:
    """P(F target) for each target mask in `targets` ([K, S] bool, or one [S]).

    All K problems are solved in one batched, jitted call. `method`: "auto"
    (QUICK_SWEEPS of interval iteration; where that is not yet tight, a Krylov
    candidate, and the host's direct solve for any problem Krylov fails to
    certify),
    "krylov", "direct" or "interval" (interval iteration from 0 and 1 only).
    """
    return reach_many(
        [dtmc],
        [targets],
        epsilon=epsilon,
        method=method,
        max_iter=max_iter,
        krylov_maxiter=krylov_maxiter,
        layout=layout,
    )[0]


def reach_many(
    dtmcs,
    targets,
    *,
    epsilon: float = DEFAULT_EPSILON,
    method: str = "auto",
    max_iter: int = 1_000_000,
    krylov_maxiter: int = 2000,
    layout: str = "ell",
) -> list[list[ReachResult]]:
    """`reach` of several DTMCs, each with as many target masks, in one batched
    program per stage: the operators padded to common sizes, the problems laid
    out [model, target, state]. Results as `reach` gives each DTMC alone.
    `layout`: the mat-vec's ("ell" or "coo": `Ell`, `Coo`)."""
    _check_options(method, epsilon)
    check_layout(layout)
    t0 = time.perf_counter()
    dtmcs = list(dtmcs)
    tmasks = [np.atleast_2d(np.asarray(t, bool)) for t in targets]
    if len(tmasks) != len(dtmcs) or len({t.shape[0] for t in tmasks}) > 1:
        raise ValueError("need the same number of target masks for every DTMC")
    matrices = [d.matrix() for d in dtmcs]
    sizes = tuple(max(PaddedOperator.sizes(d)[j] for d in dtmcs) for j in range(2))
    ops = [PaddedOperator.from_dtmc(d, sizes) for d in dtmcs]
    sets = [[prob01(m, t) for t in tm] for m, tm in zip(matrices, tmasks)]
    maybe = np.stack(
        [[op.pad(~no & ~yes, False) for no, yes in s] for op, s in zip(ops, sets)]
    )
    yes = np.stack([[op.pad(y, False) for _, y in s] for op, s in zip(ops, sets)])

    def direct(g, i):
        no_i, yes_i = sets[g][i]
        return _direct_candidate(matrices[g], ~no_i & ~yes_i, yes_i)

    with jax.enable_x64(True):
        coo = Coo(*(jnp.stack([getattr(o, f) for o in ops]) for f in Coo._fields))
        op = batch_operator(coo, sizes[0], layout)
    return _solve_problems(
        op,
        maybe,
        yes,
        [op.n for op in ops],
        direct,
        t0,
        epsilon=epsilon,
        method=method,
        max_iter=max_iter,
        krylov_maxiter=krylov_maxiter,
    )


def _check_options(method: str, epsilon: float) -> None:
    if method not in METHODS:
        raise ValueError(
            f"unknown method {method!r} (choose from {', '.join(METHODS)})"
        )
    if not (0 < epsilon < 1):
        raise ValueError(f"epsilon must be in (0, 1), got {epsilon}")


def _solve_problems(
    op, maybe, yes, ns, direct, t0, *, epsilon, method, max_iter, krylov_maxiter
):
    """The numeric stages of `reach_many` on prepared problems: operators `op`
    (a batch [G, ...] in either layout), masks `maybe`, `yes` [G, K, n_pad], the real
    state counts `ns` and `direct(g, i)` -> (x, v) [n] of the host's direct solve
    (only called where the device's candidate is not tight enough)."""
    g_n, k, n_pad = maybe.shape
    used = [[method] * k for _ in range(g_n)]
    with jax.enable_x64(True):
        x = np.zeros((g_n, k, n_pad))
        v = np.ones((g_n, k, n_pad))
        iters = np.zeros((g_n, k), np.int64)
        todo = np.ones((g_n, k), bool)
        if method == "auto":
            # A short interval iteration first: on chains that mix fast (or whose
            # slowness is self-loops, which the Jacobi form removes) it is done
            # within QUICK_SWEEPS and cheaper than a Krylov solve.
            trivial_lo = yes.astype(float)
            trivial_up = np.where(maybe, 1.0, trivial_lo)
            lo_q, up_q, k_q = map(
                np.array,
                _refine_grid(
                    op, maybe, yes, trivial_lo, trivial_up, epsilon, QUICK_SWEEPS
                ),
            )
            iters = iters + k_q
            todo = (up_q - lo_q).max(axis=2) > 2 * epsilon
            used = [["krylov" if t else "interval" for t in row] for row in todo]
        if method == "krylov" or (method == "auto" and todo.any()):
            xk, vk = _krylov_grid(op, maybe, yes, x, v, 1e-13, krylov_maxiter)
            x, v = np.array(xk), np.array(vk)
            used = [
                ["krylov" if t else u for t, u in zip(trow, urow)]
                for trow, urow in zip(todo, used)
            ]
        elif method == "direct":
            for g in range(g_n):
                for i in range(k):
                    x[g, i, : ns[g]], v[g, i, : ns[g]] = direct(g, i)
        else:
            x[:] = np.nan  # no candidate: interval iteration from (0, 1)
        lo, up, ok = map(np.array, _certify_grid(op, maybe, yes, x, v))
        if method == "auto":
            # Both pairs are sound bounds, so their intersection is too.
            lo, up = np.maximum(lo, lo_q), np.minimum(up, up_q)
            ok = ok | ~todo
        gap = (up - lo).max(axis=2)
        if method == "auto" and (gap > 2 * epsilon).any():
            # Where the Krylov candidate is not tight enough, try the direct solve.
            bad = np.argwhere(gap > 2 * epsilon)
            for g, i in bad:
                x[g, i, : ns[g]], v[g, i, : ns[g]] = direct(g, i)
            lo2, up2, ok2 = map(np.array, _certify_grid(op, maybe, yes, x, v))
            for g, i in bad:
                if (up2[g, i] - lo2[g, i]).max() < gap[g, i]:
                    lo[g, i], up[g, i], ok[g, i] = lo2[g, i], up2[g, i], ok2[g, i]
                    used[g][i] = "direct"
        for g, i in np.argwhere(~ok):
            used[g][i] = "interval"
        lo, up, sweeps = map(
            np.array, _refine_grid(op, maybe, yes, lo, up, epsilon, max_iter)
        )
        iters = iters + sweeps
    seconds = time.perf_counter() - t0
    out = []
    for g, n in enumerate(ns):
        row = []
        for i in range(k):
            lower, upper = lo[g, i, :n], up[g, i, :n]
            bound = float(np.max(upper - lower) / 2) if n else 0.0
            row.append(
                ReachResult(
                    values=(lower + upper) / 2,
                    lower=lower,
                    upper=upper,
                    bound=bound,
                    certified=bound <= epsilon,
                    iterations=int(iters[g, i]),
                    method=used[g][i],
                    seconds=seconds,
                )
            )
        out.append(row)
    return out


def reach_labels(
    dtmc: Dtmc,
    labels=None,
    *,
    unsafe=UNSAFE_LABELS,
    epsilon: float = DEFAULT_EPSILON,
    method: str = "auto",
    layout: str = "ell",
) -> dict[str, ReachResult]:
    """The paper's readings: P(F label) for each label and `total` over `unsafe`."""
    return reach_labels_many(
        [dtmc], labels, unsafe=unsafe, epsilon=epsilon, method=method, layout=layout
    )[0]


def reach_labels_many(
    dtmcs,
    labels=None,
    *,
    unsafe=UNSAFE_LABELS,
    epsilon: float = DEFAULT_EPSILON,
    method: str = "auto",
    layout: str = "ell",
) -> list[dict[str, ReachResult]]:
    """`reach_labels` of several DTMCs, as one batch (`reach_many`) where they
    carry the same labels, else one by one."""
    dtmcs = list(dtmcs)
    jobs = []
    for d in dtmcs:
        names = list(labels) if labels is not None else [
            k for k in d.labels if k != "init"]  # fmt: skip
        masks = [d.mask(name) for name in names]
        present = [u for u in unsafe if u in d.labels]
        if present:
            names.append("total")
            masks.append(d.mask(present))
        jobs.append((names, np.stack(masks)))
    kw = dict(epsilon=epsilon, method=method, layout=layout)
    if len({tuple(n) for n, _ in jobs}) <= 1:
        results = reach_many(dtmcs, [m for _, m in jobs], **kw)
    else:
        results = [reach(d, m, **kw) for d, (_, m) in zip(dtmcs, jobs)]
    return [dict(zip(n, r)) for (n, _), r in zip(jobs, results)]

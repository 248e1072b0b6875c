"""Greedy policy repair (paper §III-D) as one jitted loop, and the optimal bound.

Repair works on a `ChoiceModel` and per-choice policy weights σ. Each sweep:
recompute x(s) = P(F unsafe) for the current σ (BiCGSTAB warm-started from the
last sweep, certified, refined by interval iteration: `reach.py`), then in every
state with at least two possible actions (choices with σ > 0) find
a_safe = argmin_a Σ_s' P(s' | s, a)·x(s') and move mass to it:

- `mode="delta"` (the paper; the reference's DeltaRepairer): every other action
  with σ > δ gives δ to a_safe, those as good as a_safe included (`ties=False`:
  only strictly worse ones). δ walks the schedule (0.2, 0.1, 0.05, 0.01) and
  moves to the next value when the improvement of x(init) is < ε or nothing changed.
- `mode="total"` (the reference's TotalRepairer, used by its monitor): every other
  action keeps only δ (1e-6), the rest goes to a_safe; stop when improvement < ε.

A step that would make x(init) worse is not taken (δ moves on instead), so the
trace of x(init) is non-increasing. The loop stops when the certified upper bound
of x(init) is ≤ λ ("bound"), when the schedule is exhausted ("schedule"), or after
`max_sweeps` ("max_sweeps"). Not reaching λ is an outcome, not an error.

The support of σ never changes (mass only moves between actions with σ > 0), so
the graph precomputation (prob0/prob1) is done once on the host.

`optimal_bound` (beyond the paper) is the least failure probability any policy on
the same model can reach: 1 − max_σ P(¬unsafe U goal), by policy iteration whose
evaluations are certified DTMC solves.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from mjx_standup.verify.dtmc import UNSAFE_LABELS, ChoiceModel
from mjx_standup.verify.reach import (
    DEFAULT_EPSILON,
    QUICK_SWEEPS,
    _bucket,
    certify,
    krylov_candidate,
    prob01,
    reach,
    refine,
)

PAPER_DELTAS = (0.2, 0.1, 0.05, 0.01)
TOTAL_DELTA = 1e-6
STOP_REASONS = ("running", "bound", "schedule", "max_sweeps")


@dataclass(frozen=True)
class RepairResult:
    weights: np.ndarray  # [C] float64, the repaired σ on the model's choices
    trace: np.ndarray  # [k] x(init) after each accepted sweep (first: before repair)
    trace_upper: np.ndarray  # [k] certified upper bound of x(init)
    deltas: np.ndarray  # [k] δ in force at each entry of the trace
    values: np.ndarray  # [S] x = P(F unsafe) under the repaired σ
    reason: str  # "bound" | "schedule" | "max_sweeps"
    sweeps: int
    bound_reached: bool
    seconds: float

    @property
    def before(self) -> float:
        return float(self.trace[0])

    @property
    def after(self) -> float:
        return float(self.trace[-1])


@dataclass(frozen=True)
class _Padded:
    cs: jax.Array  # [C_pad] choice -> state
    ec: jax.Array  # [E_pad] entry -> choice
    en: jax.Array  # [E_pad] entry -> next state
    ep: jax.Array  # [E_pad] P(s' | s, a)
    n_pad: int
    c_pad: int


def _pad_model(model: ChoiceModel) -> _Padded:
    n_pad = _bucket(model.n_states + 1)
    c_pad = _bucket(model.n_choices + 1)
    e = model.entry_choice.size
    e_pad = _bucket(e)
    cs = np.full(c_pad, n_pad - 1, np.int32)
    cs[: model.n_choices] = model.choice_state
    ec = np.full(e_pad, c_pad - 1, np.int32)
    en = np.full(e_pad, n_pad - 1, np.int32)
    ep = np.zeros(e_pad)
    ec[:e], en[:e], ep[:e] = model.entry_choice, model.entry_next, model.entry_prob
    return _Padded(*(jnp.asarray(a) for a in (cs, ec, en, ep)), n_pad, c_pad)


def _solve(pm, w, maybe, yes, x0, v0, epsilon, max_iter, krylov_maxiter):
    """Certified x for policy weights w, as `reach(method="auto")` does it: a short
    interval iteration from (0, 1), and only where that is not tight enough the
    warm-started Krylov candidate, its certificate and the refinement."""
    rows, vals = pm.cs[pm.ec], w[pm.ec] * pm.ep
    yesf = yes.astype(x0.dtype)
    lo, up, _ = refine(
        rows,
        pm.en,
        vals,
        maybe,
        yes,
        yesf,
        jnp.where(maybe, 1.0, yesf),
        epsilon,
        QUICK_SWEEPS,
    )

    def krylov(args):
        lo_q, up_q, _ = args
        x, v = krylov_candidate(
            rows, pm.en, vals, maybe, yes, x0, v0, 1e-13, krylov_maxiter
        )
        lo, up, _ = certify(rows, pm.en, vals, maybe, yes, x, v)
        lo, up = jnp.maximum(lo, lo_q), jnp.minimum(up, up_q)
        lo, up, _ = refine(rows, pm.en, vals, maybe, yes, lo, up, epsilon, max_iter)
        return lo, up, v

    lo, up, v = jax.lax.cond(
        jnp.max(up - lo) > 2 * epsilon, krylov, lambda a: a, (lo, up, v0)
    )
    return (lo + up) / 2, up, v


def _repair_step(pm, w, x, delta, repairable, total, ties=True):
    """One greedy sweep: move mass to a_safe in every repairable state, from every
    other action with σ > δ (`ties`: those as good as a_safe too, the paper's and
    the reference's rule) or only from strictly worse ones."""
    u_c = jax.ops.segment_sum(
        pm.ep * x[pm.en], pm.ec, num_segments=pm.c_pad, indices_are_sorted=True
    )
    live = w > 0
    big = jnp.inf
    u_live = jnp.where(live, u_c, big)
    best = jax.ops.segment_min(u_live, pm.cs, num_segments=pm.n_pad)
    idx = jnp.arange(pm.c_pad)
    is_best = live & (u_live <= best[pm.cs])
    safe = jax.ops.segment_min(jnp.where(is_best, idx, pm.c_pad), pm.cs, pm.n_pad)
    is_safe = idx == safe[pm.cs]
    can = repairable[pm.cs] & live & ~is_safe & (w > delta)
    if not ties:  # strictly worse actions only: ties with a_safe are left alone
        can = can & (u_c > best[pm.cs])
    give = jnp.where(can, jnp.where(total, w - delta, delta), 0.0)
    gain = jax.ops.segment_sum(
        give, pm.cs, num_segments=pm.n_pad, indices_are_sorted=True
    )
    w_new = w - give + jnp.where(is_safe, gain[pm.cs], 0.0)
    return w_new, jnp.any(can)


@partial(
    jax.jit,
    static_argnames=(
        "pm_n",
        "max_sweeps",
        "max_iter",
        "krylov_maxiter",
        "total",
        "ties",
    ),
)
def _repair_loop(
    cs,
    ec,
    en,
    ep,
    w0,
    maybe,
    yes,
    repairable,
    init,
    deltas,
    n_deltas,
    bound,
    improve_eps,
    epsilon,
    *,
    pm_n,
    max_sweeps,
    max_iter,
    krylov_maxiter,
    total,
    ties,
):
    pm = _Padded(cs, ec, en, ep, pm_n, w0.shape[0])
    solve = partial(
        _solve,
        pm,
        maybe=maybe,
        yes=yes,
        epsilon=epsilon,
        max_iter=max_iter,
        krylov_maxiter=krylov_maxiter,
    )
    n = pm_n
    x, up, v = solve(w0, x0=jnp.zeros(n), v0=jnp.ones(n))
    trace = jnp.full(max_sweeps + 1, jnp.nan).at[0].set(x[init])
    trace_up = jnp.full(max_sweeps + 1, jnp.nan).at[0].set(up[init])
    trace_d = jnp.full(max_sweeps + 1, jnp.nan).at[0].set(deltas[0])
    reason = jnp.where(up[init] <= bound, 1, 0)

    def cond(c):
        return c["reason"] == 0

    def body(c):
        delta = deltas[c["d"]]
        w_new, changed = _repair_step(
            pm, c["w"], c["x"], delta, repairable, total, ties
        )
        x_new, up_new, v_new = solve(w_new, x0=c["x"], v0=c["v"])
        gain = c["x"][init] - x_new[init]
        accept = changed & (gain >= 0)
        w = jnp.where(accept, w_new, c["w"])
        x = jnp.where(accept, x_new, c["x"])
        v = jnp.where(accept, v_new, c["v"])
        up_i = jnp.where(accept, up_new[init], c["up"])
        # δ moves on when nothing changed, the step was refused, or it gained < ε.
        d = jnp.where(~accept | (gain < improve_eps), c["d"] + 1, c["d"])
        k = c["k"] + accept.astype(jnp.int32)
        sweep = c["sweep"] + 1
        reason = jnp.select(
            [up_i <= bound, d >= n_deltas, sweep >= max_sweeps], [1, 2, 3], 0
        )
        return dict(
            w=w,
            x=x,
            v=v,
            up=up_i,
            d=d,
            k=k,
            sweep=sweep,
            reason=reason,
            trace=c["trace"].at[k].set(x[init]),
            trace_up=c["trace_up"].at[k].set(up_i),
            trace_d=c["trace_d"].at[k].set(delta),
        )

    c = dict(
        w=w0,
        x=x,
        v=v,
        up=up[init],
        d=jnp.int32(0),
        k=jnp.int32(0),
        sweep=jnp.int32(0),
        reason=reason,
        trace=trace,
        trace_up=trace_up,
        trace_d=trace_d,
    )
    c = jax.lax.while_loop(cond, body, c)
    return (
        c["w"],
        c["x"],
        c["trace"],
        c["trace_up"],
        c["trace_d"],
        c["k"],
        c["sweep"],
        c["reason"],
    )


def _unsafe_mask(model: ChoiceModel, unsafe) -> np.ndarray:
    names = [u for u in unsafe if u in model.labels]
    if not names:
        raise ValueError(f"the model has none of the unsafe labels {list(unsafe)}")
    return model.mask(names)


def repair(
    model: ChoiceModel,
    weights: np.ndarray,
    *,
    bound: float = 1e-3,
    deltas=None,
    improve_eps: float = 1e-6,
    mode: str = "delta",
    unsafe=UNSAFE_LABELS,
    epsilon: float = 1e-9,
    max_sweeps: int = 1000,
    max_iter: int = 100_000,
    krylov_maxiter: int = 2000,
    ties: bool = True,
) -> RepairResult:
    """Greedy repair of σ on `model` (see the module docstring). `ties=False`
    moves mass only from actions strictly worse than a_safe.

    `deltas` defaults to the mode's: (0.2, 0.1, 0.05, 0.01) for "delta", 1e-6
    for "total". `epsilon` is the precision of each inner reachability solve; it
    is kept well below `improve_eps` so that improvements are not lost in solver
    error.
    """
    if mode not in ("delta", "total"):
        raise ValueError(f"unknown repair mode {mode!r} (choose 'delta' or 'total')")
    if deltas is None:  # each mode's own: the paper's schedule, or total's one δ
        deltas = PAPER_DELTAS if mode == "delta" else (TOTAL_DELTA,)
    deltas = tuple(float(d) for d in deltas)
    if not deltas or any(not 0 < d < 1 for d in deltas):
        raise ValueError(f"every δ must be in (0, 1), got {deltas}")
    if not 0 <= bound <= 1:
        raise ValueError(f"the bound λ must be in [0, 1], got {bound}")
    t0 = time.perf_counter()
    w0 = np.asarray(weights, np.float64)
    target = _unsafe_mask(model, unsafe)
    no, yes = prob01(model.dtmc(w0).matrix(), target)
    with jax.enable_x64(True):
        pm = _pad_model(model)
    n = model.n_states

    def pad_s(a, fill=False):
        out = np.full(pm.n_pad, fill)
        out[:n] = a
        return out

    support = np.bincount(model.choice_state[w0 > 0], minlength=n)
    repairable = pad_s(support >= 2)
    wp = np.zeros(pm.c_pad)
    wp[: model.n_choices] = w0
    with jax.enable_x64(True):
        out = _repair_loop(
            pm.cs,
            pm.ec,
            pm.en,
            pm.ep,
            jnp.asarray(wp),
            jnp.asarray(pad_s(~no & ~yes)),
            jnp.asarray(pad_s(yes)),
            jnp.asarray(repairable),
            model.init,
            jnp.asarray(deltas),
            len(deltas),
            bound,
            improve_eps,
            epsilon,
            pm_n=pm.n_pad,
            max_sweeps=max_sweeps,
            max_iter=max_iter,
            krylov_maxiter=krylov_maxiter,
            total=mode == "total",
            ties=ties,
        )
        w, x, trace, trace_up, trace_d, k, sweeps, reason = map(np.asarray, out)
    k = int(k)
    return RepairResult(
        weights=w[: model.n_choices].copy(),
        trace=trace[: k + 1].copy(),
        trace_upper=trace_up[: k + 1].copy(),
        deltas=trace_d[: k + 1].copy(),
        values=x[:n].copy(),
        reason=STOP_REASONS[int(reason)],
        sweeps=int(sweeps),
        bound_reached=bool(trace_up[k] <= bound),
        seconds=time.perf_counter() - t0,
    )


@dataclass(frozen=True)
class OptimalBound:
    failure: float  # 1 − P_σ*(¬unsafe U goal) from init: achieved by `weights`
    bound: float  # certified error of `failure`
    weights: np.ndarray  # [C] a deterministic optimal policy on the model
    iterations: int


def optimal_bound(
    model: ChoiceModel,
    *,
    unsafe=UNSAFE_LABELS,
    goal: str = "goal",
    epsilon: float = DEFAULT_EPSILON,
    max_rounds: int = 100,
) -> OptimalBound:
    """Least P(fail to stand up safely) over all policies on the model.

    Policy iteration for max P(¬unsafe U goal): evaluate the current deterministic
    policy (a certified DTMC solve, unsafe states made absorbing), switch each
    state to a choice that is strictly better by more than the evaluation error,
    until no state switches. The result is achieved by the returned policy; it is
    optimal up to the evaluation bound.
    """
    unsafe_mask = _unsafe_mask(model, unsafe)
    goal_mask = model.mask(goal)
    n, cs = model.n_states, model.choice_state
    # Start from each state's first choice that is not the reset action.
    first = np.full(n, -1)
    order = np.lexsort((model.choice_action == model.reset_action, cs))
    for c in order[::-1]:
        first[cs[c]] = c
    choice = first.copy()
    absorbing = unsafe_mask | goal_mask
    rounds = 0
    while True:
        rounds += 1
        w = np.zeros(model.n_choices)
        w[choice[choice >= 0]] = 1.0
        dtmc = model.dtmc(w)
        # Make unsafe and goal states absorbing for the until-property.
        m = dtmc.matrix().tolil()
        for s in np.flatnonzero(absorbing):
            m.rows[s], m.data[s] = [int(s)], [1.0]
        from mjx_standup.verify.dtmc import Dtmc

        m = m.tocsr()
        d = Dtmc(
            m.indptr.astype(np.int64),
            m.indices.astype(np.int32),
            m.data,
            model.labels,
            model.init,
        )
        res = reach(d, goal_mask, epsilon=epsilon)[0]
        x = res.values
        q = np.bincount(
            model.entry_choice,
            weights=model.entry_prob * x[model.entry_next],
            minlength=model.n_choices,
        )
        best = np.full(n, -np.inf)
        np.maximum.at(best, cs, q)
        cur = np.where(choice >= 0, q[np.maximum(choice, 0)], -np.inf)
        improve = (best > cur + 4 * res.bound + 1e-12) & ~absorbing
        if not improve.any() or rounds >= max_rounds:
            return OptimalBound(
                failure=float(1 - x[model.init]),
                bound=res.bound,
                weights=w,
                iterations=rounds,
            )
        cand = np.flatnonzero(q >= best[cs] - 1e-15)
        new = np.full(n, -1)
        new[cs[cand[::-1]]] = cand[::-1]
        choice = np.where(improve, new, choice)

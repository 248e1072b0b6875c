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
the graph precomputation (prob0/prob1) is done once, before the loop: on the host
for a ChoiceModel, on the device for a DeviceModel (`verify.device`).

`repair_many` runs the repairs of several models (a sweep's scenarios) as one
program: the same loop under `jax.vmap`, each model stopping by its own rule.

`optimal_bound` (beyond the paper) is the least failure probability any policy on
the same model can reach: 1 − max_σ P(¬unsafe U goal), by policy iteration whose
evaluations are certified DTMC solves.
"""

from __future__ import annotations

import inspect
import time
from dataclasses import dataclass, field
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from mjx_standup.verify.device import DeviceModel, graph_sets
from mjx_standup.verify.dtmc import UNSAFE_LABELS, ChoiceModel
from mjx_standup.verify.reach import (
    DEFAULT_EPSILON,
    QUICK_SWEEPS,
    Coo,
    _bucket,
    batch_shape,
    certify,
    check_layout,
    ell_index,
    krylov_candidate,
    prob01,
    reach,
    refine,
    to_ell,
)

PAPER_DELTAS = (0.2, 0.1, 0.05, 0.01)
TOTAL_DELTA = 1e-6
STOP_REASONS = ("running", "bound", "schedule", "max_sweeps")
WORK = ("quick_sweeps", "krylov_solves", "refine_sweeps")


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
    # The solves' work over the whole repair (`WORK`): interval-iteration sweeps
    # of the short first try, Krylov solves, and sweeps refining their result.
    work: dict = field(default_factory=dict)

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


def _pad_model(model: ChoiceModel, sizes=None) -> _Padded:
    """The model's arrays padded to bucket sizes (or to `sizes` = (n_pad, c_pad,
    e_pad), at least as large, for a batch): padding choices sit in the last
    state, padding entries in the last choice, with probability 0."""
    n_pad, c_pad, e_pad = sizes or _sizes(model)
    if isinstance(model, DeviceModel):
        p = model.padded((n_pad, c_pad, e_pad))
        return _Padded(p.cs, p.ec, p.en, p.ep, n_pad, c_pad)
    e = model.entry_choice.size
    cs = np.full(c_pad, n_pad - 1, np.int32)
    cs[: model.n_choices] = model.choice_state
    ec = np.full(e_pad, c_pad - 1, np.int32)
    en = np.full(e_pad, n_pad - 1, np.int32)
    ep = np.zeros(e_pad)
    ec[:e], en[:e], ep[:e] = model.entry_choice, model.entry_next, model.entry_prob
    return _Padded(*(jnp.asarray(a) for a in (cs, ec, en, ep)), n_pad, c_pad)


def _sizes(model: ChoiceModel | DeviceModel) -> tuple[int, int, int]:
    if isinstance(model, DeviceModel):
        return model.sizes()
    return (
        _bucket(model.n_states + 1),
        _bucket(model.n_choices + 1),
        _bucket(model.entry_choice.size),
    )


def _model_operator(pm: _Padded, width: int, spill: int):
    """(the model's entries as an operator valued P(s' | s, a), in the ELL layout
    of `width` and `spill` or in COO for width 0; the choice of each of its
    values): built once per repair, since the support never changes, and
    weighed by σ at every solve (`_weigh`)."""
    coo = Coo(pm.cs[pm.ec], pm.en, pm.ep)
    if not width:
        return coo, pm.ec
    index = ell_index(coo.rows, pm.n_pad, width, spill)
    slot, _, sp, _ = index
    return to_ell(coo, index), (pm.ec[slot], pm.ec[sp])


def _weigh(base, choice, w):
    """The operator of policy weights w: each P(s' | s, a) of `base` times w of
    its choice (`_model_operator`; padding values are 0 and stay 0)."""
    if isinstance(base, Coo):
        return base._replace(vals=base.vals * w[choice])
    return base._replace(
        vals=base.vals * w[choice[0]], spill_vals=base.spill_vals * w[choice[1]]
    )


def _solve(
    base, choice, w, maybe, yes, x0, v0, epsilon, max_iter, krylov_maxiter, batched
):
    """Certified x for policy weights w, as `reach(method="auto")` does it: a short
    interval iteration from (0, 1), and only where that is not tight enough the
    warm-started Krylov candidate, its certificate and the refinement. `base`,
    `choice`: the model's operator (`_model_operator`).

    `batched` (static; `repair_many`, under vmap, where a `lax.cond` would run
    both branches in full): no cond, the Krylov and refinement loops are given
    zero iterations where the short iteration suffices and their result is not
    taken. Alone, the cond skips them (and their setup) entirely."""
    op = _weigh(base, choice, w)
    yesf = yes.astype(x0.dtype)
    lo_q, up_q, k_q = refine(
        op, maybe, yes, yesf, jnp.where(maybe, 1.0, yesf), epsilon, QUICK_SWEEPS
    )
    need = jnp.max(up_q - lo_q) > 2 * epsilon

    def krylov(krylov_iters, refine_iters):
        x, v = krylov_candidate(op, maybe, yes, x0, v0, 1e-13, krylov_iters)
        lo, up, _ = certify(op, maybe, yes, x, v)
        lo, up = jnp.maximum(lo, lo_q), jnp.minimum(up, up_q)
        lo, up, k = refine(op, maybe, yes, lo, up, epsilon, refine_iters)
        return lo, up, v, k

    if batched:
        lo, up, v, k_r = krylov(
            jnp.where(need, krylov_maxiter, 0), jnp.where(need, max_iter, 0)
        )
        lo, up = jnp.where(need, lo, lo_q), jnp.where(need, up, up_q)
        v = jnp.where(need, v, v0)
    else:
        lo, up, v, k_r = jax.lax.cond(
            need,
            lambda: krylov(krylov_maxiter, max_iter),
            lambda: (lo_q, up_q, v0, jnp.int32(0)),
        )
    # What the solve cost: quick sweeps, Krylov solves (0 or 1), refine sweeps.
    work = jnp.stack([k_q, need.astype(jnp.int32), jnp.where(need, k_r, 0)])
    return (lo + up) / 2, up, v, work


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


def _repair_core(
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
    width,
    spill,
    max_sweeps,
    max_iter,
    krylov_maxiter,
    total,
    ties,
    batched,
):
    pm = _Padded(cs, ec, en, ep, pm_n, w0.shape[0])
    solve = partial(
        _solve,
        *_model_operator(pm, width, spill),
        maybe=maybe,
        yes=yes,
        epsilon=epsilon,
        max_iter=max_iter,
        krylov_maxiter=krylov_maxiter,
        batched=batched,
    )
    n = pm_n
    x, up, v, work = solve(w0, x0=jnp.zeros(n), v0=jnp.ones(n))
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
        x_new, up_new, v_new, work = solve(w_new, x0=c["x"], v0=c["v"])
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
            work=c["work"] + work,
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
        work=work,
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
        c["work"],
    )


_STATIC = (
    "pm_n",
    "width",
    "spill",
    "max_sweeps",
    "max_iter",
    "krylov_maxiter",
    "total",
    "ties",
)
_repair_loop = jax.jit(partial(_repair_core, batched=False), static_argnames=_STATIC)


@partial(jax.jit, static_argnames=_STATIC)
def _repair_batch(*args, **static):
    """`_repair_core` over a leading scenario axis of every argument: one program
    whose loop runs until the last scenario stops (the others keep their
    results)."""
    return jax.vmap(partial(_repair_core, batched=True, **static))(*args)


def _unsafe_mask(model: ChoiceModel, unsafe) -> np.ndarray:
    names = [u for u in unsafe if u in model.labels]
    if not names:
        raise ValueError(f"the model has none of the unsafe labels {list(unsafe)}")
    return model.mask(names)


_JOB_OPTIONS = ("bound", "deltas", "improve_eps", "mode", "unsafe", "epsilon", "ties")


@dataclass(frozen=True)
class _Job:
    """One repair's host-side inputs (validated), before padding."""

    model: ChoiceModel
    w0: np.ndarray  # [C]
    maybe: np.ndarray  # [S] bool
    yes: np.ndarray  # [S] bool
    repairable: np.ndarray  # [S] bool
    deltas: tuple[float, ...]
    bound: float
    improve_eps: float
    epsilon: float
    total: bool
    ties: bool


def _job(model, weights, *, bound, deltas, improve_eps, mode, unsafe, epsilon, ties):
    if mode not in ("delta", "total"):
        raise ValueError(f"unknown repair mode {mode!r} (choose 'delta' or 'total')")
    if deltas is None:  # each mode's own: the paper's schedule, or total's one δ
        deltas = PAPER_DELTAS if mode == "delta" else (TOTAL_DELTA,)
    deltas = tuple(float(d) for d in deltas)
    if not deltas or any(not 0 < d < 1 for d in deltas):
        raise ValueError(f"every δ must be in (0, 1), got {deltas}")
    if not 0 <= bound <= 1:
        raise ValueError(f"the bound λ must be in [0, 1], got {bound}")
    w0 = np.asarray(weights, np.float64)
    target = _unsafe_mask(model, unsafe)
    if isinstance(model, DeviceModel):  # built on the device: stays there
        w0 = w0[: model.n_choices]
        no, yes, support = graph_sets(model, w0, target)
    else:
        no, yes = prob01(model.dtmc(w0).matrix(), target)
        support = np.bincount(model.choice_state[w0 > 0], minlength=model.n_states)
    return _Job(
        model,
        w0,
        ~no & ~yes,
        yes,
        support >= 2,
        deltas,
        float(bound),
        float(improve_eps),
        float(epsilon),
        mode == "total",
        bool(ties),
    )


def _arguments(job: _Job, sizes, n_deltas: int) -> tuple:
    """The positional arguments of `_repair_core` for one job, padded."""
    pm = _pad_model(job.model, sizes)
    n, n_pad = job.model.n_states, sizes[0]

    def pad_s(a):
        out = np.zeros(n_pad, bool)
        out[:n] = a
        return jnp.asarray(out)

    wp = np.zeros(sizes[1])
    wp[: job.model.n_choices] = job.w0
    deltas = np.full(n_deltas, job.deltas[-1])
    deltas[: len(job.deltas)] = job.deltas
    return (
        pm.cs,
        pm.ec,
        pm.en,
        pm.ep,
        jnp.asarray(wp),
        pad_s(job.maybe),
        pad_s(job.yes),
        pad_s(job.repairable),
        jnp.int32(job.model.init),
        jnp.asarray(deltas),
        jnp.int32(len(job.deltas)),
        jnp.float64(job.bound),
        jnp.float64(job.improve_eps),
        jnp.float64(job.epsilon),
    )


def _layout(cs, ec, n_pad: int, layout: str) -> dict:
    """The static `width` and `spill` of `_repair_core` for a batch of padded
    models (choice → state [G, C_pad], entry → choice [G, E_pad]): width 0 for
    COO."""
    if layout == "coo":
        return dict(width=0, spill=0)
    width, spill = batch_shape(jax.vmap(lambda c, e: c[e])(cs, ec), n_pad)
    return dict(width=width, spill=spill)


def _result(job: _Job, out, seconds: float) -> RepairResult:
    w, x, trace, trace_up, trace_d, k, sweeps, reason, work = map(np.asarray, out)
    k, n = int(k), job.model.n_states
    return RepairResult(
        weights=w[: job.model.n_choices].copy(),
        trace=trace[: k + 1].copy(),
        trace_upper=trace_up[: k + 1].copy(),
        deltas=trace_d[: k + 1].copy(),
        values=x[:n].copy(),
        reason=STOP_REASONS[int(reason)],
        sweeps=int(sweeps),
        bound_reached=bool(trace_up[k] <= job.bound),
        seconds=seconds,
        work=dict(zip(WORK, map(int, work))),
    )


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
    layout: str = "ell",
) -> RepairResult:
    """Greedy repair of σ on `model` (see the module docstring). `ties=False`
    moves mass only from actions strictly worse than a_safe.

    `deltas` defaults to the mode's: (0.2, 0.1, 0.05, 0.01) for "delta", 1e-6
    for "total". `epsilon` is the precision of each inner reachability solve; it
    is kept well below `improve_eps` so that improvements are not lost in solver
    error. `layout`: the solves' mat-vec ("ell" or "coo", `reach.Ell`/`Coo`).
    """
    t0 = time.perf_counter()
    check_layout(layout)
    job = _job(
        model,
        weights,
        bound=bound,
        deltas=deltas,
        improve_eps=improve_eps,
        mode=mode,
        unsafe=unsafe,
        epsilon=epsilon,
        ties=ties,
    )
    sizes = _sizes(model)
    with jax.enable_x64(True):
        args = _arguments(job, sizes, len(job.deltas))
        out = _repair_loop(
            *args,
            pm_n=sizes[0],
            **_layout(args[0][None], args[1][None], sizes[0], layout),
            max_sweeps=max_sweeps,
            max_iter=max_iter,
            krylov_maxiter=krylov_maxiter,
            total=job.total,
            ties=job.ties,
        )
        return _result(job, out, time.perf_counter() - t0)


def repair_many(
    models,
    weights,
    *,
    options=None,
    max_sweeps: int = 1000,
    max_iter: int = 100_000,
    krylov_maxiter: int = 2000,
    layout: str = "ell",
) -> list[RepairResult]:
    """`repair` of several models in one device program per (mode, ties) pair:
    the models are padded to common sizes and the repair loop runs over a leading
    scenario axis (`jax.vmap`), each model stopping by its own rule; the results
    are those `repair` gives each model alone (tested). `options` is one dict of
    `repair`'s keyword arguments per model (bound, deltas, improve_eps, mode,
    unsafe, epsilon, ties). Every result's `seconds` is its batch's; `layout`
    is the solves' mat-vec, as in `repair`, its ELL width the batch's.

    Worth it where the device has room to spare (a GPU): the batch costs its
    slowest member's sweeps on its largest member's sizes.
    """
    check_layout(layout)
    models = list(models)
    weights = list(weights)
    options = list(options) if options is not None else [{}] * len(models)
    if not len(models) == len(weights) == len(options):
        raise ValueError("need one weights array and one options dict per model")
    defaults = {
        k: p.default
        for k, p in inspect.signature(repair).parameters.items()
        if k in _JOB_OPTIONS
    }
    for o in options:
        if set(o) - set(_JOB_OPTIONS):
            raise ValueError(
                f"unknown repair options {sorted(set(o) - set(_JOB_OPTIONS))}"
            )
    jobs = [
        _job(m, w, **{**defaults, **o}) for m, w, o in zip(models, weights, options)
    ]
    results: list[RepairResult | None] = [None] * len(jobs)
    groups: dict[tuple[bool, bool], list[int]] = {}
    for i, job in enumerate(jobs):
        groups.setdefault((job.total, job.ties), []).append(i)
    for (total, ties), members in groups.items():
        t0 = time.perf_counter()
        sizes = tuple(max(_sizes(jobs[i].model)[k] for i in members) for k in range(3))
        n_deltas = max(len(jobs[i].deltas) for i in members)
        with jax.enable_x64(True):
            args = [_arguments(jobs[i], sizes, n_deltas) for i in members]
            stacked = [jnp.stack(a) for a in zip(*args)]
            out = _repair_batch(
                *stacked,
                pm_n=sizes[0],
                **_layout(stacked[0], stacked[1], sizes[0], layout),
                max_sweeps=max_sweeps,
                max_iter=max_iter,
                krylov_maxiter=krylov_maxiter,
                total=total,
                ties=ties,
            )
            out = [np.asarray(o) for o in out]
        seconds = time.perf_counter() - t0
        for j, i in enumerate(members):
            results[i] = _result(jobs[i], [o[j] for o in out], seconds)
    return results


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

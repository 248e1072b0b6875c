"""Learned models built on the device: `dtmc.build_choice_model` and
`graph.prob01` as jitted programs over padded arrays.

A sweep's check and repair need, per scenario and iteration, the choice model of
σ [S, A] and the counts M, and the P = 0 / P = 1 states of each reading. On the
host that is ~1 s of NumPy and SciPy per scenario at paper size (54K states, 434K
choices, 1.8M entries), more than the device's whole repair. Here σ and the counts
table stay where they are (the device) and the same model comes out, padded the
way `repair` pads it:

- `device_model(policy, key_sa, key_next, n, size, ...)` reads the counts as
  learn/'s table holds them (rows sorted by (s·A + a, s'), unique, the first `size`
  used) and builds the choices (σ's support; terminal states take one reset
  choice) and their entries (P(s' | s, a) with the reference's pseudo-counts to
  `far`) in two programs: one that counts them (one sync for the sizes: the
  padded shapes are static), one that writes them. Equal to `build_choice_model`
  (tested, entry by entry).
- `prob01_device(rows, cols, vals, target)`: backward reachability
  as a fixed point of one segment-max per round (as many rounds as the longest
  shortest path to the target: a few hundred on pipe models, each one pass over
  the entries). Equal to `graph.prob01` (tested).
- `reach_labels_device(models, weights, labels)`: `reach.reach_labels_many` of
  such models (the same certified stages, `reach._solve_problems`); the host's
  direct solve, where the device's candidate is not tight enough, gets that
  model's operator from the device.

`repair.repair_many` takes DeviceModels as it takes ChoiceModels. Everything here
runs in float64 (`jax.enable_x64`), as the verify programs do.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from mjx_standup.verify.dtmc import (
    UNSAFE_LABELS,
    ChoiceModel,
    SpecialStates,
    label_mask,
)
from mjx_standup.verify.host import DEFAULT_EPSILON, ReachResult
from mjx_standup.verify.reach import (
    Coo,
    _bucket,
    _check_options,
    _direct_candidate,
    _grid,
    _solve_problems,
    batch_operator,
    check_layout,
)


@dataclass(frozen=True)
class DeviceModel:
    """A learned choice model on the device, padded: choices [c_pad] (padding
    choices in the padding state n_pad − 1, weight 0), entries [e_pad] (padding
    entries in the last choice, probability 0). `w` are σ's weights."""

    cs: jax.Array  # [c_pad] int32 choice -> state
    ca: jax.Array  # [c_pad] int32 choice -> action
    ec: jax.Array  # [e_pad] int32 entry -> choice
    en: jax.Array  # [e_pad] int32 entry -> next state
    ep: jax.Array  # [e_pad] float64 P(s' | s, a)
    w: jax.Array  # [c_pad] float64 σ's weights
    n_states: int
    n_choices: int
    n_entries: int
    n_pad: int
    special: SpecialStates
    reset_action: int

    @property
    def c_pad(self) -> int:
        return int(self.cs.shape[0])

    @property
    def e_pad(self) -> int:
        return int(self.ec.shape[0])

    @property
    def init(self) -> int:
        return self.special.init

    @property
    def labels(self) -> dict[str, np.ndarray]:
        return self.special.labels()

    def sizes(self) -> tuple[int, int, int]:
        return self.n_pad, self.c_pad, self.e_pad

    def mask(self, names) -> np.ndarray:
        """Boolean [n_pad] mask of the states carrying any of the labels."""
        return label_mask(self.labels, self.n_pad, names)

    def padded(self, sizes) -> DeviceModel:
        """The same model padded to `sizes` = (n_pad, c_pad, e_pad), each at least
        as large (a batch of models)."""
        n_pad, c_pad, e_pad = sizes
        if n_pad < self.n_pad or c_pad < self.c_pad or e_pad < self.e_pad:
            raise ValueError(f"cannot pad {self.sizes()} down to {tuple(sizes)}")
        # Padding choices move to the new padding state, padding entries to the new
        # last choice (both real ones are untouched: they come first).
        real_c = jnp.arange(self.c_pad) < self.n_choices
        real_e = jnp.arange(self.e_pad) < self.n_entries

        def grow(a, size, fill):
            return jnp.concatenate([a, jnp.full(size - a.shape[0], fill, a.dtype)])

        cs = grow(jnp.where(real_c, self.cs, n_pad - 1), c_pad, n_pad - 1)
        ec = grow(jnp.where(real_e, self.ec, c_pad - 1), e_pad, c_pad - 1)
        en = grow(jnp.where(real_e, self.en, n_pad - 1), e_pad, n_pad - 1)
        return replace(
            self,
            cs=cs,
            ca=grow(self.ca, c_pad, 0),
            ec=ec,
            en=en,
            ep=grow(self.ep, e_pad, 0.0),
            w=grow(self.w, c_pad, 0.0),
            n_pad=n_pad,
        )

    def operator(self, w=None):
        """The DTMC of weights `w` (default σ's) as padded COO arrays (rows, cols,
        vals), one entry per model entry (equal (s, s') pairs of several choices
        stay separate: every use sums them)."""
        w = self.w if w is None else w
        return self.cs[self.ec], self.en, w[self.ec] * self.ep

    def weights(self, w) -> jax.Array:
        """Weights [n_choices] (or already [c_pad]) as a [c_pad] float64 device
        array."""
        with jax.enable_x64(True):
            w = jnp.asarray(w, jnp.float64)
            if w.shape == (self.c_pad,):
                return w
            if w.shape != (self.n_choices,):
                raise ValueError(f"{w.shape[0]} weights for {self.n_choices} choices")
            return jnp.zeros(self.c_pad).at[: self.n_choices].set(w)

    def host(self) -> tuple[ChoiceModel, np.ndarray]:
        """(the ChoiceModel, σ's weights), on the host, without padding."""
        c, e = self.n_choices, self.n_entries
        model = ChoiceModel(
            n_states=self.n_states,
            choice_state=np.asarray(self.cs[:c]),
            choice_action=np.asarray(self.ca[:c]),
            entry_choice=np.asarray(self.ec[:e]),
            entry_next=np.asarray(self.en[:e]),
            entry_prob=np.asarray(self.ep[:e]),
            labels=self.labels,
            init=self.init,
            reset_action=self.reset_action,
        )
        return model, np.asarray(self.w[:c])

    def dense_policy(self, w, n_actions: int) -> np.ndarray:
        """σ of weights `w` as a dense [S, n_actions] float64 host array."""
        with jax.enable_x64(True):
            w = self.weights(w)
            out = _dense(self.cs, self.ca, w, self.n_choices, self.n_states, n_actions)
            return np.asarray(out)


@partial(jax.jit, static_argnames=("n_states", "n_actions"))
def _dense(cs, ca, w, n_choices, n_states, n_actions):
    real = jnp.arange(cs.shape[0]) < n_choices
    flat = jnp.where(real, cs * n_actions + ca, n_states * n_actions)
    out = jnp.zeros(n_states * n_actions, w.dtype).at[flat].set(w, mode="drop")
    return out.reshape(n_states, n_actions)


def _support(policy, terminal, reset):
    """σ with every terminal state's row replaced by the reset action alone."""
    row = jnp.zeros(policy.shape[1], policy.dtype).at[reset].set(1.0)
    return policy.at[terminal].set(row)


def _pairs(key_sa, key_next, n, size, far):
    """Per table row: whether it starts its (s, a) pair, and of that pair: its
    number of successors, whether `far` is among them, how many lie before
    `far`, the pseudo-count estimate's unknown mass and denominator, and whether
    that mass adds an entry of its own (`extra`: unknown > 0, far not observed)."""
    cap = key_sa.shape[0]
    r = jnp.arange(cap)
    used = r < size
    first = used & jnp.concatenate([jnp.ones(1, bool), key_sa[1:] != key_sa[:-1]])
    seg = jnp.where(used, jnp.cumsum(first) - 1, cap)
    nf = jnp.where(used, n.astype(jnp.float64), 0.0)

    def per_pair(x):
        return jax.ops.segment_sum(
            x, seg, num_segments=cap + 1, indices_are_sorted=True
        )[seg]

    total = per_pair(nf)
    distinct = per_pair(used.astype(jnp.int32))
    far_seen = per_pair((used & (key_next == far)).astype(jnp.int32)) > 0
    before_far = per_pair((used & (key_next < far)).astype(jnp.int32))
    unknown = jnp.floor(100.0 * jnp.exp(-total * distinct / 50.0))
    return dict(
        used=used,
        first=first,
        distinct=distinct,
        extra=(unknown > 0) & ~far_seen,
        before_far=before_far,
        unknown=unknown,
        denom=total + unknown,
        nf=nf,
    )


@partial(jax.jit, static_argnames=("n_actions", "reset"))
def _plan(policy, key_sa, key_next, n, size, terminal, far, n_actions, reset):
    """(choices, entries, first bad state (S if none), first bad table row
    (capacity if none))."""
    sup = _support(policy, terminal, reset)
    s_ok = jnp.isfinite(sup) & (sup >= 0) & (sup <= 1 + 1e-12)
    sums = jnp.sum(jnp.where(s_ok, sup, 0.0), axis=1)
    bad_state = ~jnp.all(s_ok, axis=1) | ~(jnp.abs(sums - 1.0) <= 1e-9)
    n_choices = jnp.sum(sup > 0)
    p = _pairs(key_sa, key_next, n, size, far)
    cap = key_sa.shape[0]
    s, a = key_sa // n_actions, key_sa % n_actions
    rs = jnp.clip(s, 0, policy.shape[0] - 1)
    # An observed choice has the pair's entries (and one for the unknown mass)
    # instead of the one entry of an unobserved or reset choice.
    chosen = p["first"] & (a != reset) & (sup[rs, jnp.clip(a, 0, n_actions - 1)] > 0)
    more = jnp.where(chosen, p["distinct"] + p["extra"] - 1, 0)
    # The table must be what learn/ keeps: used rows sorted, unique, n > 0,
    # states and actions in range.
    prev_sa = jnp.concatenate([jnp.full(1, -1, key_sa.dtype), key_sa[:-1]])
    prev_nx = jnp.concatenate([jnp.full(1, -1, key_next.dtype), key_next[:-1]])
    ordered = (key_sa > prev_sa) | ((key_sa == prev_sa) & (key_next > prev_nx))
    in_range = (s >= 0) & (s < policy.shape[0]) & (key_next >= 0)
    in_range = in_range & (key_next < policy.shape[0]) & (key_sa >= 0)
    bad_row = p["used"] & ~(ordered & in_range & (n > 0))
    r = jnp.arange(cap)
    return (
        n_choices,
        n_choices + jnp.sum(more),
        jnp.min(jnp.where(bad_state, jnp.arange(policy.shape[0]), policy.shape[0])),
        jnp.min(jnp.where(bad_row, r, cap)),
    )


@partial(jax.jit, static_argnames=("n_actions", "reset", "n_pad", "c_pad", "e_pad"))
def _build(policy, key_sa, key_next, n, size, terminal, special, n_actions, reset,
           n_pad, c_pad, e_pad):  # fmt: skip
    init, far, goal = special
    sup = _support(policy, terminal, reset)
    flat = sup.reshape(-1)
    (idx,) = jnp.nonzero(flat > 0, size=c_pad, fill_value=flat.shape[0])
    real_c = idx < flat.shape[0]
    cs = jnp.where(real_c, idx // n_actions, n_pad - 1).astype(jnp.int32)
    ca = jnp.where(real_c, idx % n_actions, 0).astype(jnp.int32)
    w = jnp.where(real_c, flat[jnp.minimum(idx, flat.shape[0] - 1)], 0.0)
    # Each choice's pair in the table (the first row of its (s, a), if observed).
    cap = key_sa.shape[0]
    used_keys = jnp.where(jnp.arange(cap) < size, key_sa, jnp.iinfo(jnp.int32).max)
    key = (cs * n_actions + ca).astype(key_sa.dtype)
    pos = jnp.searchsorted(used_keys, key, side="left").astype(jnp.int32)
    at = jnp.minimum(pos, cap - 1)
    observed = real_c & (pos < cap) & (used_keys[at] == key) & (ca != reset)
    p = _pairs(key_sa, key_next, n, size, far)
    extra = observed & p["extra"][at]
    m = jnp.where(observed, p["distinct"][at] + extra, jnp.where(real_c, 1, 0))
    ends = jnp.cumsum(m)
    # Entry e belongs to the choice whose range [ends − m, ends) holds it.
    e = jnp.arange(e_pad)
    c = jnp.searchsorted(ends, e, side="right").astype(jnp.int32)
    real_e = c < c_pad
    cc = jnp.minimum(c, c_pad - 1)
    j = e - (ends[cc] - m[cc])
    q = p["before_far"][at[cc]]
    is_far = extra[cc] & (j == q)
    row = jnp.clip(pos[cc] + j - (extra[cc] & (j > q)), 0, cap - 1)
    denom = p["denom"][at[cc]]
    unknown = p["unknown"][at[cc]] / denom
    nx_row = key_next[row]
    obs_next = jnp.where(is_far, far, nx_row)
    obs_prob = jnp.where(
        is_far,
        unknown,
        p["nf"][row] / denom + jnp.where(nx_row == far, unknown, 0.0),
    )
    fixed_next = jnp.where(ca[cc] == reset, jnp.where(cs[cc] == goal, goal, init), far)
    ob = observed[cc]
    ec = jnp.where(real_e, cc, c_pad - 1).astype(jnp.int32)
    en = jnp.where(real_e, jnp.where(ob, obs_next, fixed_next), n_pad - 1)
    ep = jnp.where(real_e, jnp.where(ob, obs_prob, 1.0), 0.0)
    return cs, ca, ec, en.astype(jnp.int32), ep, w


def device_model(
    policy,
    key_sa,
    key_next,
    n,
    size,
    special: SpecialStates,
    *,
    n_actions: int,
    reset: int,
    sizes=None,
) -> DeviceModel:
    """The learned model of σ `policy` [S, n_actions] and the counts table (see the
    module docstring), on the device; `sizes` = (n_pad, c_pad, e_pad) pads it at
    least that far. Raises ValueError for σ rows that are not distributions and
    for a table that is not learn/'s (sorted, unique, n > 0), naming the first."""
    with jax.enable_x64(True):
        return _device_model(
            policy, key_sa, key_next, n, size, special, n_actions, reset, sizes
        )


def _device_model(policy, key_sa, key_next, n, size, special, n_actions, reset, sizes):
    policy = jnp.asarray(policy, jnp.float64)
    n_states = policy.shape[0]
    if policy.shape[1] != n_actions:
        raise ValueError(f"σ has {policy.shape[1]} actions, the vocabulary {n_actions}")
    terminal = jnp.array(
        sorted({special.goal, special.fallen, special.collided, special.far}),
        jnp.int32,
    )
    key_sa, key_next = jnp.asarray(key_sa, jnp.int32), jnp.asarray(key_next, jnp.int32)
    size = jnp.int32(size)
    plan = _plan(
        policy, key_sa, key_next, n, size, terminal, special.far, n_actions, reset
    )
    c, e, bad_state, bad_row = (int(v) for v in plan)
    if bad_state < n_states:
        raise ValueError(
            f"σ's row of state {bad_state} is not a probability distribution"
        )
    if bad_row < key_sa.shape[0]:
        raise ValueError(
            f"counts row {bad_row} is out of order, repeated, out of range or not "
            "positive (expected learn/'s sorted table)"
        )
    own = (_bucket(n_states + 1), _bucket(c + 1), _bucket(e))
    pads = own if sizes is None else tuple(max(a, b) for a, b in zip(own, sizes))
    cs, ca, ec, en, ep, w = _build(
        policy,
        key_sa,
        key_next,
        n,
        size,
        terminal,
        jnp.array([special.init, special.far, special.goal], jnp.int32),
        n_actions,
        reset,
        *pads,
    )
    return DeviceModel(cs, ca, ec, en, ep, w, n_states, c, e, pads[0], special, reset)


# ------------------------------------------------------------------ graph


def _backward(rows, cols, live, seeds):
    """States that reach `seeds` along live edges rows → cols (a fixed point)."""
    n_pad = seeds.shape[0]

    def cond(c):
        return c[1]

    def body(c):
        r, _ = c
        hit = jax.ops.segment_max(
            (live & r[cols]).astype(jnp.int32), rows, num_segments=n_pad
        )
        new = r | (hit > 0)
        return new, jnp.any(new != r)

    return jax.lax.while_loop(cond, body, (seeds, jnp.bool_(True)))[0]


@jax.jit
def prob01_device(rows, cols, vals, target):
    """(no, yes) masks [n_pad] for F target, as `graph.prob01`: targets are
    absorbing; `no` cannot reach a target, `yes` cannot reach `no` without one
    (targets included). Padding states (no edges) are `no`."""
    live = (vals > 0) & ~target[rows]
    no = ~_backward(rows, cols, live, target)
    yes = ~_backward(rows, cols, live, no) | target
    return no, yes


def graph_sets(model: DeviceModel, w, target: np.ndarray):
    """(no, yes, number of choices with weight > 0) per state [n_states], host
    arrays, for F target ([n_pad] mask) under weights `w`: what `repair` needs
    before its loop."""
    with jax.enable_x64(True):
        w = model.weights(w)
        no, yes = prob01_device(*model.operator(w), jnp.asarray(target))
        support = jax.ops.segment_sum(
            (w > 0).astype(jnp.int32), model.cs, num_segments=model.n_pad
        )
    n = model.n_states
    return np.asarray(no)[:n], np.asarray(yes)[:n], np.asarray(support)[:n]


_prob01_grid = jax.jit(_grid(prob01_device, 3, (0,)))  # [model, target, state]


def _host_matrix(model: DeviceModel, w):
    import scipy.sparse as sp

    rows, cols, vals = (np.asarray(a) for a in model.operator(w))
    keep = rows < model.n_states
    n = model.n_states
    m = sp.csr_matrix((vals[keep], (rows[keep], cols[keep])), shape=(n, n))
    m.sum_duplicates()
    return m


def reach_labels_device(
    models,
    weights,
    labels,
    *,
    unsafe=UNSAFE_LABELS,
    epsilon: float = DEFAULT_EPSILON,
    method: str = "auto",
    max_iter: int = 1_000_000,
    krylov_maxiter: int = 2000,
    layout: str = "ell",
) -> list[dict[str, ReachResult]]:
    """P(F label) for each of `labels` and `total` over `unsafe`, for every
    DeviceModel under its weights ([n_choices] or [c_pad]), as
    `reach.reach_labels_many` gives them for the models' DTMCs: padded to common
    sizes, graph precomputation and every certified stage on the device
    (`layout`: the mat-vec's, as in `reach.reach_many`)."""
    _check_options(method, epsilon)
    check_layout(layout)
    t0 = time.perf_counter()
    models = list(models)
    if len(weights) != len(models):
        raise ValueError("need one weights array per model")
    names = list(labels) + ["total"]
    with jax.enable_x64(True):
        sizes = tuple(max(m.sizes()[j] for m in models) for j in range(3))
        padded = [m.padded(sizes) for m in models]
        ws = [p.weights(m.weights(w)[: m.n_choices])
              for m, p, w in zip(models, padded, weights)]  # fmt: skip
        ops = [m.operator(w) for m, w in zip(padded, ws)]
        args = tuple(jnp.stack([op[j] for op in ops]) for j in range(3))
        targets = np.stack(
            [
                [m.mask(n) for n in labels]
                + [m.mask([u for u in unsafe if u in m.labels])]
                for m in padded
            ]
        )
        no, yes = (np.asarray(a) for a in _prob01_grid(*args, jnp.asarray(targets)))
    maybe = ~no & ~yes
    matrices: dict[int, object] = {}

    def direct(g, i):
        if g not in matrices:
            matrices[g] = _host_matrix(padded[g], ws[g])
        n = models[g].n_states
        return _direct_candidate(matrices[g], maybe[g, i, :n], yes[g, i, :n])

    with jax.enable_x64(True):
        op = batch_operator(Coo(*args), sizes[0], layout)
    results = _solve_problems(
        op,
        maybe,
        yes,
        [m.n_states for m in models],
        direct,
        t0,
        epsilon=epsilon,
        method=method,
        max_iter=max_iter,
        krylov_maxiter=krylov_maxiter,
    )
    return [dict(zip(names, r)) for r in results]

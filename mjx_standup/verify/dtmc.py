"""DTMCs and the learned choice model they are built from.

`Dtmc` is any sparse discrete-time Markov chain (CSR, host NumPy), with labels and
one initial state. `ChoiceModel` is the learned model of the paper's §III-C in
"choice" form: one choice per (state, action) that the policy σ may take, each with
its successor distribution P(s' | s, a) estimated from the observation counts M. A
policy σ is a weight per choice, so the DTMC P(s, s') = Σ_a σ(s, a) · P(s' | s, a)
has a fixed sparsity pattern and its values are a cheap function of σ: that is what
lets repair run as one jitted loop. No dense S×S or S×A×S array is ever formed.

Rules (docs/PROTOCOL.md, "DTMC"):
- σ from Q: softmax with temperature τ over the tried actions of a state (Q differs
  from its initial value), the null action excluded; τ = 0 is argmax. A state with no
  tried action, and every terminal state, takes the reset action.
- P(s' | s, a) = T(s, a, s') / (n + u) with u = floor(100 · exp(−n·k/50))
  pseudo-counts sent to `far` (n = Σ T(s, a, ·), k = distinct successors); an
  (s, a) never observed goes to `far` with probability 1.
- `goal` loops to itself; `fallen`, `collided`, `far` and the reset action go back to
  the initial state.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from mjx_standup.verify.graph import csr_indptr

UNSAFE_LABELS = ("fallen", "collided", "far")


@dataclass(frozen=True)
class ActionIds:
    """The caller's action vocabulary as verify/ needs it: `n` action ids, the
    `reset` id (ends an episode back at the initial state; σ's choice where no
    action was tried) and the ids σ never chooses (`never`, e.g. a null action).
    verify/ holds no robot constants: every caller passes its own."""

    n: int
    reset: int
    never: tuple[int, ...] = ()

    def __post_init__(self):
        ids = (self.reset, *self.never)
        if self.n < 1 or any(not 0 <= i < self.n for i in ids):
            raise ValueError(f"action ids {ids} must lie in 0..{self.n - 1}")


def label_mask(labels: dict, n: int, names) -> np.ndarray:
    """Boolean [n] mask of the states carrying any of the labels `names`
    (KeyError naming an unknown one)."""
    if isinstance(names, str):
        names = [names]
    out = np.zeros(n, bool)
    for name in names:
        if name not in labels:
            known = ", ".join(sorted(labels)) or "none"
            raise KeyError(f"no label {name!r} (labels: {known})")
        out[labels[name]] = True
    return out


def _sorted_csr(n: int, src: np.ndarray, dst: np.ndarray) -> np.ndarray | None:
    """The CSR indptr of (src, dst) pairs already in CSR order (rows
    non-decreasing, columns strictly increasing within a row, all in 0..n−1), or
    None: then SciPy sorts and sums duplicates. Spares a small model file
    SciPy's COO conversion, about as long as its whole check."""
    if src.size == 0 or src.shape != dst.shape:
        return None
    if min(src[0], dst.min()) < 0 or max(src[-1], dst.max()) >= n:
        return None
    step = np.diff(src)
    if np.any(step < 0) or np.any((step == 0) & (np.diff(dst) <= 0)):
        return None
    return csr_indptr(src, n)


@dataclass(frozen=True)
class Dtmc:
    """A sparse DTMC: CSR rows are source states, columns are successors."""

    indptr: np.ndarray  # [S+1] int64
    indices: np.ndarray  # [E] int32
    probs: np.ndarray  # [E] float64
    labels: dict[str, np.ndarray] = field(default_factory=dict)  # name -> ids
    init: int = 0
    rewards: np.ndarray | None = None  # [S] state rewards (DRN), if any

    @property
    def n_states(self) -> int:
        return int(self.indptr.size - 1)

    @property
    def n_transitions(self) -> int:
        return int(self.indices.size)

    @classmethod
    def from_coo(cls, n, src, dst, prob, *, labels=None, init=0) -> Dtmc:
        """Build from (src, dst, prob) triples; duplicates are summed."""
        src, dst = np.asarray(src, np.int64), np.asarray(dst, np.int64)
        prob = np.asarray(prob, np.float64)
        labels = {k: np.asarray(v, np.int64) for k, v in (labels or {}).items()}
        indptr = _sorted_csr(n, src, dst)
        if indptr is not None:  # already CSR order (a model file's usual order)
            indices, probs = dst.astype(np.int32), prob.copy()
        else:
            m = sp.coo_matrix((prob, (src, dst)), shape=(n, n)).tocsr()
            m.sum_duplicates()
            m.sort_indices()
            indptr, indices = m.indptr.astype(np.int64), m.indices.astype(np.int32)
            probs = m.data.astype(np.float64)
        return cls(
            indptr=indptr, indices=indices, probs=probs, labels=labels, init=int(init)
        )

    @property
    def inits(self) -> np.ndarray:
        """Every initial state: those labelled `init`, else `init` alone."""
        lab = self.labels.get("init")
        if lab is not None and np.asarray(lab).size:
            return np.unique(np.asarray(lab, np.int64))
        return np.array([self.init], np.int64)

    def matrix(self) -> sp.csr_matrix:
        n = self.n_states
        return sp.csr_matrix((self.probs, self.indices, self.indptr), shape=(n, n))

    def mask(self, names) -> np.ndarray:
        """Boolean [S] mask of the states carrying any of the labels `names`."""
        return label_mask(self.labels, self.n_states, names)

    def all_labels(self) -> dict[str, np.ndarray]:
        """Labels with `init` first (as Storm writes them)."""
        out = {"init": self.inits}
        out.update({k: v for k, v in self.labels.items() if k != "init"})
        return out

    def row_sums(self) -> np.ndarray:
        return np.add.reduceat(self.probs, self.indptr[:-1]) * (
            np.diff(self.indptr) > 0
        )


@dataclass(frozen=True)
class SpecialStates:
    """Ids of the initial state and the four special states of the pipe."""

    init: int
    fallen: int
    collided: int
    far: int
    goal: int

    def labels(self) -> dict[str, np.ndarray]:
        return {
            name: np.array([getattr(self, name)], np.int64)
            for name in ("init", "fallen", "collided", "far", "goal")
        }


@dataclass(frozen=True)
class ChoiceModel:
    """A learned model in choice form (see the module docstring)."""

    n_states: int
    choice_state: np.ndarray  # [C] int32, sorted
    choice_action: np.ndarray  # [C] int32, action id (or a local index)
    entry_choice: np.ndarray  # [E] int32, sorted
    entry_next: np.ndarray  # [E] int32
    entry_prob: np.ndarray  # [E] float64, P(s' | s, a); rows sum to 1 per choice
    labels: dict[str, np.ndarray]
    init: int
    reset_action: int = -1  # the action id of reset choices (-1: none, MDP files)

    @property
    def n_choices(self) -> int:
        return int(self.choice_state.size)

    def mask(self, names) -> np.ndarray:
        return label_mask(self.labels, self.n_states, names)

    def dtmc(self, weights: np.ndarray) -> Dtmc:
        """The DTMC of the policy with the given per-choice weights [C].

        Checked as a model file is: weights finite in [0, 1] and summing to one per
        state, every row of the result stochastic. A NaN anywhere on the way to σ
        would otherwise drop mass and read as a safe P(F unsafe) = 0."""
        w = np.asarray(weights, np.float64)
        if w.shape != (self.n_choices,):
            raise ValueError(f"{w.shape[0]} weights for {self.n_choices} choices")
        bad = np.flatnonzero(~np.isfinite(w) | (w < 0) | (w > 1 + 1e-12))
        if bad.size:
            s = int(self.choice_state[bad[0]])
            raise ValueError(
                f"policy weights must be finite probabilities: {bad.size} are not "
                f"(first: state {s}, action {int(self.choice_action[bad[0]])}, "
                f"{w[bad[0]]!r})"
            )
        per_state = np.bincount(self.choice_state, w, minlength=self.n_states)
        _check_sums(per_state, "the policy's weights")
        src = self.choice_state[self.entry_choice]
        val = w[self.entry_choice] * self.entry_prob
        keep = val > 0
        out = Dtmc.from_coo(
            self.n_states,
            src[keep],
            self.entry_next[keep],
            val[keep],
            labels=self.labels,
            init=self.init,
        )
        _check_sums(out.row_sums(), "the DTMC's rows")
        return out

    def dense_policy(self, weights: np.ndarray, n_actions: int):
        """σ as a dense [S, n_actions] array (only for small models and tests)."""
        out = np.zeros((self.n_states, n_actions))
        out[self.choice_state, self.choice_action] = weights
        return out


def _check_sums(sums: np.ndarray, what: str, tol: float = 1e-9) -> None:
    bad = np.flatnonzero(~(np.abs(sums - 1.0) <= tol))
    if bad.size:
        raise ValueError(
            f"{what} do not sum to one in {bad.size} states (first: state "
            f"{int(bad[0])}, sum {sums[bad[0]]!r})"
        )


def policy_from_q(
    q: np.ndarray,
    tau: float = 10.0,
    q_init: float = 10.0,
    *,
    actions: ActionIds,
    terminal=(),
    tried: np.ndarray | None = None,
) -> np.ndarray:
    """σ [S, A] from a Q-table by the reference's softmax rule (τ = 0: argmax)
    over the tried actions other than `actions.never` and `actions.reset`; a state
    with none, and every `terminal` state, takes `actions.reset`.

    The reference calls an action tried where its Q differs from the initial value.
    That misses tried actions whose updates landed on the initial value itself:
    with the paper's +1 step reward and γ = 0.9, 1 + 0.9·10 = 10 is a fixed point.
    Pass `tried` ([S, A] bool, e.g. `tried_from_counts`) to read it from the
    observations instead.
    """
    if not (np.isfinite(tau) and tau >= 0):
        raise ValueError(f"tau must be a finite number ≥ 0, got {tau!r}")
    q = np.asarray(q, np.float64)
    bad = np.argwhere(~np.isfinite(q))
    if bad.size:
        raise ValueError(
            f"Q has {len(bad)} non-finite entries (first: state {bad[0][0]}, "
            f"action {bad[0][1]}, {q[tuple(bad[0])]!r})"
        )
    tried = (q != q_init) if tried is None else np.array(tried, bool)
    if tried.shape != q.shape:
        raise ValueError(f"tried has shape {tried.shape}, Q has {q.shape}")
    if q.shape[1] != actions.n:
        raise ValueError(f"Q has {q.shape[1]} actions, the vocabulary {actions.n}")
    tried[:, list(actions.never)] = False
    tried[:, actions.reset] = False
    has = tried.any(axis=1)
    has[np.asarray(terminal, np.int64)] = False
    policy = np.zeros_like(q)
    if tau == 0:
        best = np.argmax(np.where(tried, q, -np.inf), axis=1)
        policy[np.arange(q.shape[0]), best] = 1.0
    else:
        z = np.where(tried, q / tau, -np.inf)
        top = np.where(has, z.max(axis=1), 0.0)
        z = z - top[:, None]
        e = np.where(tried, np.exp(z), 0.0)
        policy = e / np.maximum(e.sum(axis=1, keepdims=True), 1e-300)
    policy[~has] = 0.0
    policy[~has, actions.reset] = 1.0
    return policy


def tried_from_counts(counts, shape) -> np.ndarray:
    """[S, A] bool: the (s, a) pairs with at least one observation in `counts`
    (the learn/ format s, a, s_next, n)."""
    s, a, _, n = (np.asarray(x) for x in counts)
    out = np.zeros(shape, bool)
    keep = n > 0
    out[s[keep].astype(np.int64), a[keep].astype(np.int64)] = True
    return out


def _runs(key: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(start of each run of equal values, run index of each element) of a
    sorted array: np.unique's return_index and return_inverse, without sorting."""
    first = np.concatenate([[True], key[1:] != key[:-1]]) if key.size else key > 0
    return np.flatnonzero(first), np.cumsum(first) - 1


def transition_estimates(s, a, s_next, n, far: int, n_actions: int):
    """P(s' | s, a) from counts with the reference's unknown-mass pseudo-counts.

    Returns (pair_s, pair_a, entry_pair, entry_next, entry_prob): one pair per
    observed (s, a), its entries including the pseudo-count mass on `far`.
    """
    s, a = np.asarray(s, np.int64), np.asarray(a, np.int64)
    s_next, n = np.asarray(s_next, np.int64), np.asarray(n, np.float64)
    keep = n > 0
    s, a, s_next, n = s[keep], a[keep], s_next[keep], n[keep]
    key = (s * n_actions + a) * (s_next.max(initial=0) + 1) + s_next
    if np.any(key[1:] < key[:-1]):  # learn/'s counts table comes sorted
        order = np.argsort(key, kind="stable")
        s, a, s_next, n, key = s[order], a[order], s_next[order], n[order], key[order]
    # Sum duplicate (s, a, s') rows, then group by (s, a).
    start, _ = _runs(key)
    n = np.add.reduceat(n, start) if n.size else n
    s, a, s_next = s[start], a[start], s_next[start]
    pair_start, entry_pair = _runs(s * n_actions + a)
    total = np.bincount(entry_pair, weights=n)
    distinct = np.bincount(entry_pair)
    unknown = np.floor(100.0 * np.exp(-total * distinct / 50.0))
    denom = total + unknown
    prob = n / denom[entry_pair]
    pair_s, pair_a = s[pair_start], a[pair_start]
    # The far pseudo-count entry (merged into an observed far successor if any).
    pairs = np.arange(pair_start.size)
    e_pair = np.concatenate([entry_pair, pairs])
    e_next = np.concatenate([s_next, np.full(pairs.size, far)])
    e_prob = np.concatenate([prob, unknown / denom])
    m = sp.coo_matrix(
        (e_prob, (e_pair, e_next)), shape=(pairs.size, int(max(e_next.max(), far)) + 1)
    ).tocsr()
    m.sum_duplicates()
    m.eliminate_zeros()
    entry_pair = np.repeat(np.arange(pairs.size), np.diff(m.indptr))
    return pair_s, pair_a, entry_pair, m.indices.astype(np.int64), m.data


def build_choice_model(
    policy: np.ndarray,
    counts: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    special: SpecialStates,
    *,
    actions: ActionIds,
    extra_actions: bool = False,
) -> tuple[ChoiceModel, np.ndarray]:
    """The learned model and σ's weights on it, from policy σ [S, A] and counts.

    `counts` is the learn/ format (s, a, s_next, n). Choices are the support of σ
    (plus, with `extra_actions`, every observed (s, a): the action set that the
    optimal-bound computation may use). Returns (model, weights [C]).
    """
    policy = np.asarray(policy, np.float64)
    n_states = policy.shape[0]
    terminal = {special.goal, special.fallen, special.collided, special.far}
    if policy.shape[1] != actions.n:
        raise ValueError(f"σ has {policy.shape[1]} actions, the vocabulary {actions.n}")
    A, reset = actions.n, actions.reset
    pair_s, pair_a, entry_pair, entry_next, entry_prob = transition_estimates(
        *counts, far=special.far, n_actions=A
    )
    # Terminal states' observations are ignored: their rows are fixed.
    sup_s, sup_a = np.nonzero(policy > 0)
    keys = [sup_s.astype(np.int64) * A + sup_a]
    if extra_actions:
        keys.append(pair_s * A + pair_a)
    # σ's support from np.nonzero is sorted and unique already.
    key = keys[0] if len(keys) == 1 else np.unique(np.concatenate(keys))
    cs, ca = key // A, key % A
    keep = ~np.isin(cs, list(terminal))
    cs, ca, key = cs[keep], ca[keep], key[keep]
    pair_key = pair_s * A + pair_a
    pos = np.searchsorted(pair_key, key)
    pos_c = np.minimum(pos, max(pair_key.size - 1, 0))
    observed = (pair_key.size > 0) & (pair_key[pos_c] == key) & (ca != reset)
    # Entries: observed choices copy their estimate, others go to far (or init).
    e_choice, e_next, e_prob = [], [], []
    if pair_key.size:
        pair_to_choice = np.full(pair_key.size, -1)
        pair_to_choice[pos_c[observed]] = np.flatnonzero(observed)
        sel = pair_to_choice[entry_pair] >= 0
        e_choice.append(pair_to_choice[entry_pair][sel])
        e_next.append(entry_next[sel])
        e_prob.append(entry_prob[sel])
    unobs = np.flatnonzero(~observed)
    e_choice.append(unobs)
    e_next.append(np.where(ca[unobs] == reset, special.init, special.far))
    e_prob.append(np.ones(unobs.size))
    # Terminal rows: one fixed choice each (action id = reset).
    term = np.array(sorted(terminal), np.int64)
    t_choice = np.arange(term.size) + cs.size
    cs = np.concatenate([cs, term])
    ca = np.concatenate([ca, np.full(term.size, reset)])
    e_choice.append(t_choice)
    e_next.append(np.where(term == special.goal, special.goal, special.init))
    e_prob.append(np.ones(term.size))
    e_choice = np.concatenate(e_choice)
    e_next = np.concatenate(e_next)
    e_prob = np.concatenate(e_prob)
    # Sort choices by state, entries by choice.
    # lexsort of (state, action) and (choice, successor) as one int64 key each.
    corder = np.argsort(cs.astype(np.int64) * A + ca, kind="stable")
    rank = np.empty_like(corder)
    rank[corder] = np.arange(corder.size)
    e_choice = rank[e_choice]
    eorder = np.argsort(e_choice.astype(np.int64) * n_states + e_next, kind="stable")
    cs, ca = cs[corder], ca[corder]
    weights = np.where(np.isin(cs, term), 1.0, policy[cs, ca])
    model = ChoiceModel(
        n_states=n_states,
        choice_state=cs.astype(np.int32),
        choice_action=ca.astype(np.int32),
        entry_choice=e_choice[eorder].astype(np.int32),
        entry_next=e_next[eorder].astype(np.int32),
        entry_prob=e_prob[eorder].astype(np.float64),
        labels=special.labels(),
        init=special.init,
        reset_action=reset,
    )
    return model, weights


def build_dtmc(policy, counts, special: SpecialStates, actions: ActionIds) -> Dtmc:
    """The paper's DTMC from σ and M (convenience over `build_choice_model`)."""
    model, weights = build_choice_model(policy, counts, special, actions=actions)
    return model.dtmc(weights)

"""Observation counts M(s, a, s') in bounded memory: a sorted table of unique keys.

The paper's M is an S × A × S array (17,618 × 730 × 17,618 at paper scale: far too
big, and almost all zeros). We keep only the observed triples, as a fixed-capacity
table sorted by (s·A + a, s'): `key_sa` [C] int32, `key_next` [C] int32 and `n` [C]
float32, with `size` used rows. Memory is 12 bytes a row, stated by the capacity
(`Counts.nbytes`): 2^22 rows = 48 MiB hold every transition a paper-scale run sees.
A learning run's table starts at 2^16 rows and doubles as it fills, up to its
configured capacity (`Counts.start`, `add(..., limit=)`): the same counts, at the
cost of the rows in use (at 2^22 rows an add took 0.09 s on a 2-core CPU whatever
the batch, which made small batches on MuJoCo C half counting).

Adding a batch of transitions is one jitted program: the batch is sorted by the two
keys and its equal keys summed (`segment_sum`), then inserted into the sorted table
(binary search for each key, equal keys add, new keys shift the rows after them), so
the work is linear in the table, not a sort of it (at 2^22 rows on a 2-core CPU a
batch of 4,096 took 1.6 s sorted with the table, 0.09 s inserted). The first C
unique keys are kept; triples that do not fit are never
dropped silently: their number of observations is added to `overflow`, which every
report shows. The same program joins tables from several batches or devices.

`rescale` is the reference monitor's rule for runtime evidence: the counts of an
(s, a) whose total exceeds K = 1000 are scaled so that they sum to K.
"""

from __future__ import annotations

import dataclasses
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

EMPTY = np.iinfo(np.int32).max  # key of an unused row: sorts last
RESCALE_K = 1000.0
# Rows a growing table starts with (`Counts.start`); `add(..., limit=L)` doubles
# it as needed, up to L.
START_CAPACITY = 1 << 16


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Counts:
    """Observed transitions, sorted by (key_sa, key_next); rows ≥ size are EMPTY."""

    key_sa: jax.Array  # [C] int32, s * n_actions + a
    key_next: jax.Array  # [C] int32, s'
    n: jax.Array  # [C] float32, observations (float: rescaling makes them fractional)
    size: jax.Array  # [] int32, used rows
    overflow: jax.Array  # [] float32, observations that did not fit
    n_actions: int = dataclasses.field(metadata=dict(static=True), default=730)

    @property
    def capacity(self) -> int:
        return int(self.key_sa.shape[0])

    @property
    def nbytes(self) -> int:
        return 12 * self.capacity

    @classmethod
    def empty(cls, capacity: int, n_actions: int = 730) -> Counts:
        if capacity < 1:
            raise ValueError(f"capacity must be ≥ 1, got {capacity}")
        return cls(
            key_sa=jnp.full(capacity, EMPTY, jnp.int32),
            key_next=jnp.full(capacity, EMPTY, jnp.int32),
            n=jnp.zeros(capacity, jnp.float32),
            size=jnp.int32(0),
            overflow=jnp.float32(0),
            n_actions=n_actions,
        )

    @classmethod
    def start(cls, limit: int, n_actions: int = 730) -> Counts:
        """An empty table that `add(..., limit=limit)` grows as it fills: what a
        learning run keeps, at most `limit` rows."""
        return cls.empty(min(limit, START_CAPACITY), n_actions)

    def grown(self, capacity: int) -> Counts:
        """The same table with room for `capacity` rows (≥ the current)."""
        extra = capacity - self.capacity
        if extra < 0:
            raise ValueError(f"cannot shrink a table of {self.capacity} rows")
        if extra == 0:
            return self

        def pad(x, fill):
            return jnp.concatenate([x, jnp.full(extra, fill, x.dtype)])

        return dataclasses.replace(
            self,
            key_sa=pad(self.key_sa, EMPTY),
            key_next=pad(self.key_next, EMPTY),
            n=pad(self.n, 0.0),
        )

    def table_arrays(self, prefix: str = "") -> dict:
        """The table as plain arrays (for checkpoints), keys under `prefix`: its
        used rows and its capacity (the empty rows are not written: at paper
        scale a table is mostly room to grow)."""
        k = int(self.size)
        return {
            f"{prefix}key_sa": np.asarray(self.key_sa[:k]),
            f"{prefix}key_next": np.asarray(self.key_next[:k]),
            f"{prefix}n": np.asarray(self.n[:k]),
            f"{prefix}size": np.int64(k),
            f"{prefix}capacity": np.int64(self.capacity),
            f"{prefix}overflow": np.float64(self.overflow),
        }

    @classmethod
    def from_table_arrays(cls, z, prefix: str = "", n_actions: int = 730) -> Counts:
        """The table saved by `table_arrays` (also the whole-table form that
        earlier versions wrote, without `capacity`)."""
        key_sa = np.asarray(z[f"{prefix}key_sa"])
        cap = int(z[f"{prefix}capacity"]) if f"{prefix}capacity" in z else key_sa.size
        size = int(z[f"{prefix}size"])
        if not 0 <= size <= min(cap, key_sa.size):
            raise ValueError(
                f"counts table {prefix}holds {key_sa.size} rows, says {size} "
                f"used of {cap}"
            )

        def grow(a, fill, dtype):
            out = np.full(cap, fill, dtype)
            out[:size] = np.asarray(a)[:size]
            return jnp.asarray(out)

        return cls(
            key_sa=grow(key_sa, EMPTY, np.int32),
            key_next=grow(z[f"{prefix}key_next"], EMPTY, np.int32),
            n=grow(z[f"{prefix}n"], 0.0, np.float32),
            size=jnp.int32(size),
            overflow=jnp.float32(z[f"{prefix}overflow"]),
            n_actions=n_actions,
        )

    def arrays(self):
        """(s, a, s_next, n) NumPy arrays of the used rows: the learn/ format that
        verify.build_choice_model reads."""
        k = int(self.size)
        sa = np.asarray(self.key_sa[:k]).astype(np.int64)
        return (
            sa // self.n_actions,
            sa % self.n_actions,
            np.asarray(self.key_next[:k]).astype(np.int64),
            np.asarray(self.n[:k]).astype(np.float64),
        )


def _merge(key_sa, key_next, n, capacity):
    """Sort, sum equal keys, keep the first `capacity` unique ones (pure)."""
    n = jnp.where(key_sa == EMPTY, 0.0, n)
    order = jnp.lexsort((key_next, key_sa))
    ks, kn, w = key_sa[order], key_next[order], n[order]
    new = jnp.concatenate(
        [jnp.ones(1, bool), (ks[1:] != ks[:-1]) | (kn[1:] != kn[:-1])]
    )
    seg = jnp.cumsum(new) - 1  # unique-key index of every entry
    total = ks.shape[0]
    sums = jax.ops.segment_sum(w, seg, num_segments=total, indices_are_sorted=True)
    first = (
        jnp.full(total, total, jnp.int32)
        .at[seg]
        .min(jnp.arange(total, dtype=jnp.int32))
    )
    first = jnp.minimum(first, total - 1)
    uks, ukn = ks[first], kn[first]
    valid = (jnp.arange(total) <= seg[-1]) & (uks != EMPTY) & (sums > 0)
    n_unique = jnp.sum(valid).astype(jnp.int32)
    # Valid unique keys come first (EMPTY sorts last), so a prefix keeps them.
    lost = jnp.sum(jnp.where(valid & (jnp.arange(total) >= capacity), sums, 0.0))
    keep = valid[:capacity]
    return (
        jnp.where(keep, uks[:capacity], EMPTY),
        jnp.where(keep, ukn[:capacity], EMPTY),
        jnp.where(keep, sums[:capacity], 0.0),
        jnp.minimum(n_unique, capacity),
        lost,
    )


def _lower_bound(t_sa, t_next, b_sa, b_next):
    """For each key (b_sa, b_next): the first row of the sorted table whose key is
    not smaller (lexicographic order), by a binary search of ⌈log2(C + 1)⌉ steps."""
    capacity = t_sa.shape[0]
    lo = jnp.zeros(b_sa.shape, jnp.int32)
    hi = jnp.full(b_sa.shape, capacity, jnp.int32)

    def step(_, bounds):
        lo, hi = bounds
        mid = (lo + hi) // 2
        m = jnp.minimum(mid, capacity - 1)
        ms, mn = t_sa[m], t_next[m]
        less = (mid < hi) & ((ms < b_sa) | ((ms == b_sa) & (mn < b_next)))
        return jnp.where(less, mid + 1, lo), jnp.where(less | (mid >= hi), hi, mid)

    lo, _ = jax.lax.fori_loop(0, int(capacity).bit_length(), step, (lo, hi))
    return lo


def _insert(key_sa, key_next, n, b_sa, b_next, b_n):
    """The sorted table with sorted unique keys (b_sa, b_next) added (EMPTY =
    padding): equal keys sum, new keys are inserted in order, and what falls past
    the capacity is returned as lost (pure; what `_merge` of both gives, in work
    linear in the table instead of a sort of it)."""
    capacity = key_sa.shape[0]
    valid = (b_sa != EMPTY) & (b_n > 0)
    pos = _lower_bound(key_sa, key_next, b_sa, b_next)
    at = jnp.minimum(pos, capacity - 1)
    match = valid & (pos < capacity) & (key_sa[at] == b_sa) & (key_next[at] == b_next)
    n = n.at[jnp.where(match, pos, capacity)].add(b_n, mode="drop")
    new = valid & ~match
    # A table row moves down by the number of new keys inserted at or before it;
    # a new key lands at its insertion point plus the new keys before it.
    before = (
        jnp.zeros(capacity + 1, jnp.int32)
        .at[jnp.where(new, pos, capacity)]
        .add(new.astype(jnp.int32))
    )
    row_to = jnp.arange(capacity, dtype=jnp.int32) + jnp.cumsum(before)[:capacity]
    new_to = jnp.where(new, pos + jnp.cumsum(new) - 1, 2 * capacity + 1)
    used = key_sa != EMPTY
    lost = jnp.sum(jnp.where(used & (row_to >= capacity), n, 0.0)) + jnp.sum(
        jnp.where(new & (new_to >= capacity), b_n, 0.0)
    )
    dest = jnp.concatenate([jnp.where(used, row_to, 2 * capacity + 1), new_to])
    out = [
        jnp.full(capacity, fill, x.dtype).at[dest].set(x, mode="drop")
        for fill, x in (
            (EMPTY, jnp.concatenate([key_sa, b_sa])),
            (EMPTY, jnp.concatenate([key_next, b_next])),
            (0.0, jnp.concatenate([n, b_n])),
        )
    ]
    size = jnp.minimum(jnp.sum(used) + jnp.sum(new), capacity).astype(jnp.int32)
    return (*out, size, lost)


@partial(jax.jit, static_argnames=("n_actions",))
def _add(counts_arrays, s, a, s_next, weight, n_actions):
    """The batch sorted and summed by itself (`_merge`, work of its own size), then
    inserted into the sorted table (`_insert`, linear in the table)."""
    key_sa, key_next, n, overflow = counts_arrays
    ok = weight > 0
    b_sa, b_next, b_n, _, _ = _merge(
        jnp.where(ok, s * n_actions + a, EMPTY).astype(jnp.int32),
        jnp.where(ok, s_next, EMPTY).astype(jnp.int32),
        jnp.where(ok, weight, 0.0),
        s.shape[0],
    )
    ks, kn, w, size, lost = _insert(key_sa, key_next, n, b_sa, b_next, b_n)
    return ks, kn, w, size, overflow + lost


def add(counts: Counts, s, a, s_next, weight=None, *, limit: int | None = None):
    """Counts with a batch of transitions added ([B] each; weight 0 = padding).

    `limit`: a table smaller than it first grows, doubling, to hold all of the
    batch's keys (at most `limit` rows), so nothing is lost before the table is
    `limit` rows long and the result is what a table of `limit` rows gives, while
    each add costs work linear in the rows used so far, not in `limit` (reads the
    used size: one sync)."""
    if limit is not None and counts.capacity < limit:
        need = int(counts.size) + int(np.size(s))
        if need > counts.capacity:
            counts = counts.grown(min(limit, 1 << max(need - 1, 1).bit_length()))
    s = jnp.asarray(s, jnp.int32).ravel()
    a = jnp.asarray(a, jnp.int32).ravel()
    s_next = jnp.asarray(s_next, jnp.int32).ravel()
    weight = (
        jnp.ones(s.shape, jnp.float32)
        if weight is None
        else jnp.asarray(weight, jnp.float32).ravel()
    )
    ks, kn, w, size, overflow = _add(
        (counts.key_sa, counts.key_next, counts.n, counts.overflow),
        s,
        a,
        s_next,
        weight,
        counts.n_actions,
    )
    return dataclasses.replace(
        counts, key_sa=ks, key_next=kn, n=w, size=size, overflow=overflow
    )


def merge(a: Counts, b: Counts) -> Counts:
    """One table holding both (capacity of `a`); what does not fit is overflow."""
    if a.n_actions != b.n_actions:
        raise ValueError("cannot merge counts over different action sets")
    sa = b.key_sa // b.n_actions
    out = add(
        a,
        sa,
        b.key_sa % b.n_actions,
        b.key_next,
        jnp.where(b.key_sa == EMPTY, 0.0, b.n),
    )
    return dataclasses.replace(out, overflow=out.overflow + b.overflow)


@jax.jit
def _rescale(key_sa, n, k):
    seg = (
        jnp.cumsum(jnp.concatenate([jnp.ones(1, bool), key_sa[1:] != key_sa[:-1]])) - 1
    )
    total = jax.ops.segment_sum(
        n, seg, num_segments=n.shape[0], indices_are_sorted=True
    )
    t = total[seg]
    return jnp.where(t > k, n * (k / jnp.maximum(t, 1e-30)), n)


def rescale(counts: Counts, k: float = RESCALE_K) -> Counts:
    """Scale the counts of every (s, a) whose total exceeds k so they sum to k."""
    return dataclasses.replace(counts, n=_rescale(counts.key_sa, counts.n, k))

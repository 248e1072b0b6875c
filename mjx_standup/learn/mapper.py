"""Discretizer and nearest-state mapper: raw 25-vector → state id, batched and jitted.

Rules of the paper's reference implementation: a raw observation is rounded to
the nearest point of a uniform grid spanned by per-dimension bounds (50 cells per COM
axis, 20 per quaternion component, 12 per joint angle), then mapped to the nearest
stored state (exact Euclidean nearest neighbour: a blocked distance matmul on the
device shortlists candidates, rescored exactly; for observations on the host, as
the MuJoCo C rollouts have them, a k-d tree shortlists instead, `HostMapper`, with
the same ids). Farther than `far_distance` (0.2)
from every stored state → far; within `goal_distance` (0.5) of the goal state's
vector → goal. Simulator outcomes override:
fallen first, then collided; numerical blow-up (unstable) maps to far, since such a
state is outside anything the model knows.

The table is growable (STYLE: capacity + count, not a shape baked into functions):
`StateTable.vectors` has a fixed capacity, `n` rows are used, and the four special
states have explicit ids.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from mjx_standup.sim import task

COM_CELLS, QUAT_CELLS, JOINT_CELLS = 50, 20, 12
FAR_DISTANCE, GOAL_DISTANCE = 0.2, 0.5
# The initial state's id: the first stored state (the pipe keeps first-seen order
# and sees the unperturbed reset pose first). Every episode starts there.
INIT_STATE = 0


def default_cells(n_joints: int = 18) -> np.ndarray:
    """[25] cells per dimension: COM xyz, quaternion, joints (the paper's grid)."""
    return np.array([COM_CELLS] * 3 + [QUAT_CELLS] * 4 + [JOINT_CELLS] * n_joints)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Grid:
    lo: jax.Array  # [D] float32, lower bounds
    hi: jax.Array  # [D] float32, upper bounds
    cells: jax.Array  # [D] float32, cells per dimension

    def discretize(self, x):
        """Nearest point of the grid's lattice to x [..., D].

        Not clipped into the bounds (the reference implementation's rule): a pose
        outside the pipe's sampled range stays outside, and maps to far when it is
        farther than `far_distance` from every stored state."""
        width = (self.hi - self.lo) / self.cells
        return self.lo + jnp.round((x - self.lo) / width) * width


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class StateTable:
    vectors: jax.Array  # [C, D] float32, discretized state vectors; rows ≥ n unused
    n: jax.Array  # [] int32, used rows (ordinary states and the special ones)
    fallen: jax.Array  # [] int32, special ids
    collided: jax.Array  # [] int32
    far: jax.Array  # [] int32
    goal: jax.Array  # [] int32
    goal_vector: jax.Array  # [D] float32, the goal state's (discretized) vector
    ordinary: jax.Array  # [C] bool, rows that the nearest-state search may return
    # [] bool, the mapping's precedence: far overrides goal (the reference's rule,
    # True) or goal overrides far (False; see `map_states`)
    far_first: jax.Array = dataclasses.field(default_factory=lambda: jnp.bool_(True))

    @classmethod
    def build(
        cls, vectors, special, goal_vector, capacity=None, far_first: bool = True
    ) -> StateTable:
        """A table of the rows `vectors` [n, D] (room for `capacity` rows), whose
        rows `special` = (fallen, collided, far, goal) are not searched."""
        vectors = np.asarray(vectors, np.float32)
        n = vectors.shape[0]
        cap = max(capacity or n, n)
        padded = np.zeros((cap, vectors.shape[1]), np.float32)
        padded[:n] = vectors
        ordinary = np.arange(cap) < n
        ordinary[np.asarray(special)] = False
        fallen, collided, far, goal = (jnp.int32(i) for i in special)
        return cls(
            vectors=jnp.asarray(padded),
            n=jnp.int32(n),
            fallen=fallen,
            collided=collided,
            far=far,
            goal=goal,
            goal_vector=jnp.asarray(goal_vector, jnp.float32),
            ordinary=jnp.asarray(ordinary),
            far_first=jnp.bool_(far_first),
        )


def _rescore(x, table_vectors, cand, ok):
    """(index, squared distance) of the nearest of the candidate rows `cand` [B, k]
    (usable where `ok`) to each x [B, D]: exactly Σ(x − y)² in the input's
    precision; of equally near rows the lowest index wins."""
    exact = jnp.sum((x[:, None, :] - table_vectors[cand]) ** 2, axis=2)
    exact = jnp.where(ok, exact, jnp.inf)
    d = jnp.min(exact, axis=1)
    i = jnp.min(jnp.where(exact == d[:, None], cand, jnp.iinfo(jnp.int32).max), axis=1)
    # No usable candidate, or a NaN observation: (0, inf), no row found.
    finite = jnp.isfinite(d)
    return jnp.where(finite, i, 0).astype(jnp.int32), jnp.where(finite, d, jnp.inf)


def nearest(table_vectors, usable, x, block: int = 4096, shortlist: int = 16):
    """(index, distance) of the nearest usable row for each x [B, D].

    Per block of rows, ‖x − y‖² = ‖x‖² + ‖y‖² − 2x·y (a matmul, on data centred on
    the block's mean, ranked in float32) shortlists `shortlist` candidates, which
    are then rescored exactly as Σ(x − y)²; of equally near rows the lowest index
    wins. The matmul form alone is not exact in float32: grid neighbours differ by
    less than its cancellation error.
    """
    c = table_vectors.shape[0]
    block = min(block, c)
    k = min(shortlist, block)
    pad = (-c) % block
    y = jnp.pad(table_vectors, ((0, pad), (0, 0)))
    ok = jnp.pad(usable, (0, pad))
    y = y.reshape(-1, block, y.shape[1])
    ok = ok.reshape(-1, block)

    def scan(carry, blk):
        best_d, best_i, start = carry
        yb, okb = blk
        centre = jnp.mean(yb, axis=0)
        xc, yc = x - centre, yb - centre
        with jax.default_matmul_precision("highest"):
            d2 = (
                jnp.sum(xc * xc, axis=1)[:, None]
                + jnp.sum(yc * yc, axis=1)[None]
                - 2.0 * xc @ yc.T
            )
        d2 = jnp.where(okb[None], d2, jnp.inf)
        # The shortlist from float32 keys: XLA:CPU's top_k is about 40x slower in
        # float64 (55 ms against 1.5 ms for 64 x 4,831), and the candidates are
        # rescored in the input's precision below.
        _, cand = jax.lax.top_k(-d2.astype(jnp.float32), k)  # [B, k]
        # Among equally near rows the lowest index (here and, by the strict
        # comparison, across blocks), whatever order the shortlist came in.
        i, d = _rescore(x, yb, cand, okb[cand])
        better = d < best_d
        return (
            jnp.where(better, d, best_d),
            jnp.where(better, start + i, best_i),
            start + block,
        ), None

    init = (
        jnp.full(x.shape[0], jnp.inf),
        jnp.zeros(x.shape[0], jnp.int32),
        jnp.int32(0),
    )
    (d2, idx, _), _ = jax.lax.scan(scan, init, (y, ok))
    return idx.astype(jnp.int32), jnp.sqrt(d2)


def _decide(table: StateTable, x, idx, dist, outcome):
    """State ids [B] from the discretized x [B, D] and its nearest stored state
    (idx, distance): the rules of `map_states`."""
    to_goal = jnp.sqrt(jnp.sum((x - table.goal_vector) ** 2, axis=1))
    is_far = dist > FAR_DISTANCE
    is_goal = to_goal < GOAL_DISTANCE
    if outcome is not None:
        unstable = outcome == task.UNSTABLE  # a broken simulation is never goal
        is_far = is_far | unstable
        is_goal = (is_goal & ~unstable) | (outcome == task.GOAL)
    goal_wins = is_goal & ~(is_far & table.far_first)
    sid = jnp.where(is_far, table.far, idx)
    sid = jnp.where(goal_wins, table.goal, sid)
    if outcome is not None:
        sid = jnp.where(outcome == task.COLLIDED, table.collided, sid)
        sid = jnp.where(outcome == task.FALLEN, table.fallen, sid)
    return sid.astype(jnp.int32)


@jax.jit
def map_states(table: StateTable, grid: Grid, raw, outcome=None):
    """State ids [B] for raw observations [B, D] and simulator outcomes [B].

    The nearest stored state; `far` when it is farther than FAR_DISTANCE (or the
    simulation went unstable); `goal` within GOAL_DISTANCE of the goal vector (or
    when the simulator's standing test says goal: the episode ends there in the
    simulator). With `table.far_first` (the reference) far overrides goal,
    otherwise goal overrides far. The simulator's fallen, then collided, override
    both."""
    x = grid.discretize(raw)
    usable = table.ordinary & (jnp.arange(table.vectors.shape[0]) < table.n)
    idx, dist = nearest(table.vectors, usable, x)
    return _decide(table, x, idx, dist, outcome)


@jax.jit
def _map_candidates(table: StateTable, grid: Grid, raw, cand, ok, outcome):
    x = grid.discretize(raw)
    idx, d2 = _rescore(x, table.vectors, cand, ok)
    return _decide(table, x, idx, jnp.sqrt(d2), outcome)


class HostMapper:
    """`map_states` for observations on the host, with a k-d tree of the usable
    stored states (scipy.spatial.cKDTree, built once per table) in place of the
    device's blocked distance search: the tree shortlists each observation's
    `shortlist` nearest rows (float64 distances), which are rescored by
    `_rescore`, as `nearest` rescores its shortlist, so the ids are
    `map_states`'s. An observation whose shortlist may not hold all its equally
    near rows (the farthest candidate within a relative 1e-4 of the nearest) is
    mapped by `map_states` itself. On a CPU this is 3.5-5x faster than the
    blocked search (256-2,048 robots, 19,655 states, 2-core VM:
    benchmarks/bench_mapper.py); it serves the MuJoCo C rollouts."""

    def __init__(self, shortlist: int = 16):
        self.shortlist = shortlist
        self._key = None

    def _tree(self, table: StateTable, grid: Grid):
        # Keyed on the table's and grid's arrays (a grown table is a new one) and
        # n; the arrays are held so that their ids stay theirs.
        key = (id(table.vectors), id(table.ordinary), int(table.n), id(grid.lo))
        if self._key != key:
            from scipy.spatial import cKDTree

            n = int(table.n)
            vectors = np.asarray(table.vectors)
            ordinary = np.asarray(table.ordinary)
            rows = np.flatnonzero(ordinary & (np.arange(vectors.shape[0]) < n))
            tree = cKDTree(vectors[rows].astype(np.float64)) if rows.size else None
            lo, hi, cells = (
                np.asarray(a, np.float64) for a in (grid.lo, grid.hi, grid.cells)
            )
            self._hold = (table.vectors, table.ordinary, grid.lo)
            self._state = (tree, rows.astype(np.int32), lo, (hi - lo) / cells)
            self._key = key
        return self._state

    def __call__(self, table: StateTable, grid: Grid, raw, outcome=None):
        """State ids [B] (a device array) for raw observations [B, D] (host)."""
        tree, rows, lo, width = self._tree(table, grid)
        raw = np.asarray(raw)
        b = raw.shape[0]
        outcome = (
            np.full(b, task.RUNNING, np.int32)
            if outcome is None
            else np.asarray(outcome, np.int32)
        )
        k = min(self.shortlist, rows.size)
        hard = np.zeros(b, bool)
        if k == 0:
            cand = np.zeros((b, 1), np.int32)
            ok = np.zeros((b, 1), bool)
        else:
            # The query point: the grid's lattice point in float64 (the exact
            # one, in the model's precision, is recomputed in the rescoring).
            x = lo + np.round((raw.astype(np.float64) - lo) / width) * width
            bad = ~np.isfinite(x).all(axis=1)
            x[bad] = 0.0  # an unstable robot: any candidates (it maps to far)
            d, j = tree.query(x, k=k, workers=-1)
            d, j = d.reshape(b, k), j.reshape(b, k)
            cand = rows[j]
            ok = np.ones((b, k), bool)
            if k < rows.size:  # rows beyond the shortlist might tie with it
                hard = ~bad & (d[:, -1] ** 2 <= d[:, 0] ** 2 * (1 + 1e-4) + 1e-12)
        sid = _map_candidates(
            table, grid, jnp.asarray(raw), jnp.asarray(cand), jnp.asarray(ok),
            jnp.asarray(outcome),
        )  # fmt: skip
        if hard.any():
            which = np.flatnonzero(hard)
            # Padded to a power of two (repeating the last), so that few shapes
            # compile.
            size = max(8, 1 << (len(which) - 1).bit_length())
            pick = np.concatenate([which, np.full(size - len(which), which[-1])])
            exact = map_states(
                table, grid, jnp.asarray(raw[pick]), jnp.asarray(outcome[pick])
            )
            sid = np.asarray(sid).copy()
            sid[which] = np.asarray(exact)[: len(which)]
            sid = jnp.asarray(sid)
        return sid


def add_states(table: StateTable, vectors) -> tuple[StateTable, np.ndarray]:
    """The state-space growth hook: `vectors` [K, D] (already discretized) become
    ordinary states n..n+K−1 of a table with room for them; the special ids stay.
    Returns the new table and the new ids. Raises ValueError when the capacity is
    exhausted (load the table with a larger `capacity`)."""
    vectors = np.asarray(vectors, np.float32).reshape(-1, table.vectors.shape[1])
    n, k = int(table.n), vectors.shape[0]
    cap = table.vectors.shape[0]
    if n + k > cap:
        raise ValueError(f"state table full: {n} + {k} states > capacity {cap}")
    ids = np.arange(n, n + k)
    new = dataclasses.replace(
        table,
        vectors=table.vectors.at[n : n + k].set(vectors),
        n=jnp.int32(n + k),
        ordinary=table.ordinary.at[n : n + k].set(True),
    )
    return new, ids

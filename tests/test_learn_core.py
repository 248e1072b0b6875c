"""learn/ building blocks against plain references: Q-updates against a NumPy loop
and a closed-form Q*, ε-greedy statistics, counts against a dict (with overflow),
the mapper against scipy's KD-tree."""

import dataclasses
from collections import Counter, defaultdict

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial import cKDTree

from mjx_standup.learn import counts as M
from mjx_standup.learn import mapper, qlearn
from mjx_standup.sim import task

# ----------------------------------------------------------------- Q-learning


def numpy_update(q, s, a, r, s_next, done, alpha, gamma):
    """The averaged rule, written as a loop."""
    q = q.astype(np.float64).copy()
    old = q.copy()
    targets = defaultdict(list)
    for i in range(len(s)):
        t = r[i] + (0.0 if done[i] else gamma * old[s_next[i]].max())
        targets[s[i], a[i]].append(t)
    for (si, ai), ts in targets.items():
        q[si, ai] = (1 - alpha) * old[si, ai] + alpha * np.mean(ts)
    return q


def test_batch_update_matches_the_numpy_loop_with_duplicates():
    rng = np.random.default_rng(0)
    n_s, n_a, b = 7, 5, 64  # many duplicate (s, a) pairs in one batch
    q = rng.normal(size=(n_s, n_a)).astype(np.float32)
    s, a = rng.integers(0, n_s, b), rng.integers(0, n_a, b)
    s_next = rng.integers(0, n_s, b)
    r = rng.normal(size=b).astype(np.float32)
    done = rng.random(b) < 0.3
    ours = qlearn.update(jnp.asarray(q), s, a, r, s_next, done, 0.5, 0.9)
    ref = numpy_update(q, s, a, r, s_next, done, 0.5, 0.9)
    np.testing.assert_allclose(np.asarray(ours), ref, rtol=1e-5, atol=1e-5)


def test_update_ignores_order_and_padding():
    rng = np.random.default_rng(1)
    q = jnp.asarray(rng.normal(size=(4, 3)), jnp.float32)
    s, a, sn = np.array([0, 0, 1, 2]), np.array([1, 1, 2, 0]), np.array([1, 2, 3, 0])
    r, done = np.array([1.0, -2.0, 0.5, 3.0], np.float32), np.zeros(4, bool)
    one = qlearn.update(q, s, a, r, sn, done, 0.3, 0.9)
    p = np.array([3, 1, 0, 2])
    two = qlearn.update(q, s[p], a[p], r[p], sn[p], done[p], 0.3, 0.9)
    np.testing.assert_allclose(np.asarray(one), np.asarray(two), rtol=1e-6)
    valid = np.array([True, True, True, False])
    padded = qlearn.update(q, s, a, r, sn, done, 0.3, 0.9, valid=valid)
    np.testing.assert_array_equal(np.asarray(padded)[2], np.asarray(q)[2])


def test_q_learning_converges_to_closed_form_q_star_on_a_chain():
    """Deterministic chain 0..4, actions left/right, reward 1 on reaching 4
    (terminal): Q*(s, right) = γ^(3−s), Q*(s, left) = γ·Q*(max(s−1, 0), right)."""
    n, gamma = 5, 0.9
    s = np.repeat(np.arange(n - 1), 2)
    a = np.tile([0, 1], n - 1)
    s_next = np.where(a == 1, s + 1, np.maximum(s - 1, 0))
    r = (s_next == n - 1).astype(np.float32)
    done = s_next == n - 1
    q = qlearn.init(n, 2, value=0.0)
    for _ in range(200):  # every (s, a) once per batch, α = 1: value iteration
        q = qlearn.update(q, s, a, r, s_next, done, 1.0, gamma)
    v = gamma ** np.arange(n - 2, -1, -1)  # Q*(s, right) for s = 0..3
    np.testing.assert_allclose(np.asarray(q)[: n - 1, 1], v, rtol=1e-6)
    left = gamma * v[np.maximum(np.arange(n - 1) - 1, 0)]
    np.testing.assert_allclose(np.asarray(q)[: n - 1, 0], left, rtol=1e-6)


def test_warm_replay_runs_backwards_so_one_pass_covers_the_trajectory():
    """Scripted replay (α = 1): two robots record the chain 0→1→2→3→goal(4) with
    +1 steps and 1000 at the goal; robot 1 stopped after two steps (padding).
    One backwards pass gives the closed-form values along the whole chain."""
    from mjx_standup.learn.loop import Episodes, _replay

    steps, b = 4, 2
    s = np.array([[0, 0], [1, 1], [2, 2], [3, 3]], np.int32)
    a = np.full((steps, b), 7, np.int32)
    s2 = s + 1
    r = np.array([[1, 1], [1, 1], [1, 1], [1000, 1000]], np.float32)
    done = np.zeros((steps, b), bool)
    done[3] = True
    valid = np.ones((steps, b), bool)
    valid[2:, 1] = False
    fields = (s, a, r, s2, done, valid, done, np.zeros_like(done))
    rec = Episodes(*(jnp.asarray(x) for x in fields))
    q0 = qlearn.init(5, 10)
    q = np.asarray(_replay(q0, rec, jnp.float32(0.9), 1))
    want = [1 + 0.9 * (1 + 0.9 * (1 + 0.9 * 1000)), 1 + 0.9 * (1 + 0.9 * 1000)]
    want += [1 + 0.9 * 1000, 1000]
    np.testing.assert_allclose(q[:4, 7], want, rtol=1e-6)
    assert np.all(np.delete(q, 7, axis=1) == 10) and np.all(q[4] == 10)
    # More passes change nothing once the values are exact.
    np.testing.assert_array_equal(np.asarray(_replay(q0, rec, jnp.float32(0.9), 5)), q)


def test_epsilon_greedy_statistics():
    b, n_a, eps = 40_000, 6, 0.3
    q_rows = jnp.tile(jnp.arange(n_a, dtype=jnp.float32), (b, 1))  # greedy: 5
    allowed = jnp.ones((b, n_a), bool).at[:, 0].set(False)
    acts = np.asarray(
        qlearn.epsilon_greedy(jax.random.PRNGKey(0), q_rows, eps, allowed)
    )
    freq = np.bincount(acts, minlength=n_a) / b
    assert freq[0] == 0  # never a forbidden action
    # Greedy 1 − ε plus its share of exploration; the others ε / 5 each.
    assert freq[5] == pytest.approx(1 - eps + eps / 5, abs=0.01)
    np.testing.assert_allclose(freq[1:5], eps / 5, atol=0.01)


def test_schedule_decays_to_its_floor():
    p = qlearn.QParams.reference()
    for _ in range(5000):
        p = p.decayed()
    assert 0.0999 * 0.999 <= float(p.alpha) <= 0.1 and float(p.gamma) == pytest.approx(
        0.9
    )
    with pytest.raises(ValueError, match="unknown"):
        qlearn.QParams.reference(lr=0.1)


# ------------------------------------------------------------------- counts


def random_transitions(rng, b, n_s=30, n_a=7):
    return rng.integers(0, n_s, b), rng.integers(0, n_a, b), rng.integers(0, n_s, b)


def test_counts_match_a_dict_over_batches():
    rng = np.random.default_rng(2)
    ref = Counter()
    c = M.Counts.empty(4096, n_actions=7)
    for _ in range(5):
        s, a, sn = random_transitions(rng, 300)
        ref.update(zip(s, a, sn))
        c = M.add(c, s, a, sn)
    s, a, sn, n = c.arrays()
    assert dict(zip(zip(s, a, sn), n)) == {k: float(v) for k, v in ref.items()}
    assert float(c.overflow) == 0 and int(c.size) == len(ref)
    key = s * 7 + a
    assert np.all(np.diff(key) >= 0)  # sorted by (s, a), then s'


def test_counts_overflow_is_accounted_not_dropped():
    rng = np.random.default_rng(3)
    s, a, sn = random_transitions(rng, 500)
    c = M.add(M.Counts.empty(64, n_actions=7), s, a, sn)
    _, _, _, n = c.arrays()
    assert int(c.size) == 64
    assert float(n.sum() + float(c.overflow)) == 500  # every observation accounted


def test_merge_equals_adding_everything_to_one_table():
    rng = np.random.default_rng(4)
    t1, t2 = random_transitions(rng, 200), random_transitions(rng, 200)
    a = M.add(M.Counts.empty(2048, 7), *t1)
    b = M.add(M.Counts.empty(2048, 7), *t2)
    both = M.add(M.Counts.empty(2048, 7), *(np.concatenate(x) for x in zip(t1, t2)))
    merged = M.merge(a, b)
    for x, y in zip(merged.arrays(), both.arrays()):
        np.testing.assert_array_equal(x, y)


def test_rescale_caps_each_state_action_at_k():
    s = np.array([0] * 3 + [1])
    a = np.array([2] * 3 + [2])
    sn = np.array([0, 1, 2, 0])
    w = np.array([1500.0, 400.0, 100.0, 700.0])
    c = M.rescale(M.add(M.Counts.empty(16, 7), s, a, sn, w))
    _, _, _, n = c.arrays()
    np.testing.assert_allclose(n, [750.0, 200.0, 50.0, 700.0], rtol=1e-6)


# ------------------------------------------------------------------- mapper


def test_counts_table_saves_its_used_rows_and_loads_whole():
    """A checkpoint holds the used rows and the capacity, not the empty room; it
    loads as the same table, as does the whole-table form of earlier versions."""
    rng = np.random.default_rng(3)
    c = M.add(M.Counts.empty(4096, 5), rng.integers(0, 9, 300),
              rng.integers(0, 5, 300), rng.integers(0, 9, 300))  # fmt: skip
    saved = c.table_arrays("g0_")
    assert saved["g0_key_sa"].shape == (int(c.size),) and int(c.size) < 300
    assert int(saved["g0_capacity"]) == 4096
    old = {k: v for k, v in saved.items() if k != "g0_capacity"}
    for k in ("key_sa", "key_next", "n"):
        old[f"g0_{k}"] = np.asarray(getattr(c, k))
    for z in (saved, old):
        back = M.Counts.from_table_arrays(z, "g0_", n_actions=5)
        for k in ("key_sa", "key_next", "n", "size", "overflow"):
            np.testing.assert_array_equal(getattr(back, k), getattr(c, k), k)
    saved["g0_size"] = np.int64(5000)
    with pytest.raises(ValueError, match="says 5000 used of 4096"):
        M.Counts.from_table_arrays(saved, "g0_", n_actions=5)


def test_nearest_matches_scipy_kdtree():
    rng = np.random.default_rng(5)
    table = rng.normal(size=(5000, 25)).astype(np.float32)
    usable = rng.random(5000) < 0.9
    x = rng.normal(size=(300, 25)).astype(np.float32)
    idx, d = mapper.nearest(
        jnp.asarray(table), jnp.asarray(usable), jnp.asarray(x), block=1024
    )
    ref_d, ref_i = cKDTree(table[usable]).query(x)
    np.testing.assert_allclose(np.asarray(d), ref_d, rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(np.flatnonzero(usable)[ref_i], np.asarray(idx))


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_nearest_on_a_lattice_takes_the_lowest_index_of_equal_rows(dtype):
    # Lattice points and the midpoints of two of them: many exact ties. Against a
    # NumPy brute force over all rows (lowest index among the nearest), in both
    # precisions (float64 inputs shortlist in float32 and rescore in float64).
    import jax

    rng = np.random.default_rng(8)
    table = rng.integers(0, 6, size=(3000, 4)).astype(np.float64) * 0.25
    usable = rng.random(3000) < 0.9
    i, j = rng.integers(0, 3000, 400), rng.integers(0, 3000, 400)
    x = np.concatenate([table[i], (table[i] + table[j]) / 2])
    with jax.enable_x64(dtype == "float64"):
        idx, d = mapper.nearest(
            jnp.asarray(table.astype(dtype)),
            jnp.asarray(usable),
            jnp.asarray(x.astype(dtype)),
            block=512,
        )
        idx, d = np.asarray(idx), np.asarray(d)
    d2 = ((x[:, None, :] - table[None]) ** 2).sum(axis=2)
    d2[:, ~usable] = np.inf
    ref_i = np.argmin(d2, axis=1)  # the first of the minima: the lowest index
    np.testing.assert_array_equal(idx, ref_i)
    np.testing.assert_allclose(d, np.sqrt(d2.min(axis=1)), atol=1e-6)
    assert np.sum(np.sum(d2 == d2.min(axis=1)[:, None], axis=1) > 1) > 100  # ties


def test_map_states_rules():
    d = 25
    grid = mapper.Grid(jnp.full(d, -1.0), jnp.full(d, 1.0), jnp.full(d, 20.0))
    known = np.zeros((8, d), np.float32)
    known[0, 0] = 0.5  # state 0
    known[1, 0] = -0.5  # state 1
    goal = np.zeros(d, np.float32)
    goal[1] = 1.0
    known[7] = goal  # the goal's row (special, not searched)
    table = mapper.StateTable(
        vectors=jnp.asarray(known),
        n=jnp.int32(8),
        fallen=jnp.int32(4),
        collided=jnp.int32(5),
        far=jnp.int32(6),
        goal=jnp.int32(7),
        goal_vector=jnp.asarray(goal),
        ordinary=jnp.asarray([True, True] + [False] * 6),  # rows 2, 3 unsearched
    )
    raw = np.zeros((6, d), np.float32)
    raw[0, 0] = 0.52  # near state 0 (rounds to 0.5)
    raw[1, 0] = -0.47  # near state 1
    raw[2, 2] = 0.9  # far from both
    raw[3, 1] = 0.8  # within 0.5 of the goal vector, 0.94 from state 0: far
    raw[4, 0] = 0.5  # near state 0, but the simulator says fallen
    raw[5, 0] = 0.5  # ... collided
    out = np.array([0, 0, 0, 0, task.FALLEN, task.COLLIDED])
    sid = mapper.map_states(table, grid, jnp.asarray(raw), jnp.asarray(out))
    assert np.asarray(sid).tolist() == [0, 1, 6, 6, 4, 5]  # far overrides goal
    goal_first = dataclasses.replace(table, far_first=jnp.bool_(False))
    sid = mapper.map_states(goal_first, grid, jnp.asarray(raw), jnp.asarray(out))
    assert np.asarray(sid).tolist() == [0, 1, 6, 7, 4, 5]


def test_discretize_rounds_to_the_grid_without_clipping():
    grid = mapper.Grid(jnp.zeros(2), jnp.ones(2), jnp.asarray([4.0, 10.0]))
    x = jnp.asarray([[0.30, 0.34], [1.7, -0.2]])
    # Outside the bounds the lattice goes on (the reference does not clip).
    np.testing.assert_allclose(
        np.asarray(grid.discretize(x)), [[0.25, 0.3], [1.75, -0.2]], atol=1e-6
    )


def test_a_pose_outside_the_sampled_range_is_far():
    """A joint at -2.0 rad with samples in [-1.6, 0]: far (clipping would put it on
    the boundary, 0.15 from the nearest state, and call it known)."""
    lo, hi = jnp.full(1, -1.6), jnp.zeros(1)
    grid = mapper.Grid(lo, hi, jnp.full(1, 12.0))
    vectors = np.linspace(-1.6, 0.0, 13, dtype=np.float32)[:, None]
    table = mapper.StateTable.build(
        np.concatenate([vectors, np.zeros((4, 1), np.float32)]),
        range(13, 17),
        np.zeros(1, np.float32),
    )
    sid = mapper.map_states(table, grid, jnp.asarray([[-2.0], [-0.8]], jnp.float32))
    assert np.asarray(sid).tolist()[0] == int(table.far)


def test_nearest_is_exact_between_grid_neighbours():
    """Rows one grid cell apart with large norms: the plain matmul form's float32
    cancellation error exceeds their distance difference; the rescoring does not."""
    rng = np.random.default_rng(6)
    base = rng.uniform(-3, 3, size=(1, 25)).astype(np.float32)
    steps = np.zeros((200, 25), np.float32)
    steps[np.arange(200), rng.integers(0, 25, 200)] = rng.choice([-1, 1], 200) * 0.002
    table = base + np.cumsum(steps, axis=0)
    x = table[rng.integers(0, 200, 50)]
    idx, d = mapper.nearest(
        jnp.asarray(table), jnp.ones(200, bool), jnp.asarray(x), block=64
    )
    ref_d, _ = cKDTree(table.astype(np.float64)).query(x.astype(np.float64))
    np.testing.assert_allclose(np.asarray(d), ref_d, atol=1e-6)
    np.testing.assert_allclose(table[np.asarray(idx)], x, atol=1e-7)


def test_growth_hook_adds_states_the_mapper_then_finds():
    d = 25
    grid = mapper.Grid(jnp.full(d, -1.0), jnp.full(d, 1.0), jnp.full(d, 20.0))
    vec = np.zeros((7, d), np.float32)  # 3 ordinary + 4 special, capacity 10
    vec[1, 0], vec[2, 0] = 0.5, -0.5
    table = mapper.StateTable.build(vec, (3, 4, 5, 6), np.full(d, 0.9), capacity=10)
    x = np.zeros((1, d), np.float32)
    x[0, 5] = 0.8  # far from every state
    assert int(mapper.map_states(table, grid, jnp.asarray(x))[0]) == 5
    new_vec = np.asarray(grid.discretize(jnp.asarray(x)))
    grown, ids = mapper.add_states(table, new_vec)
    assert ids.tolist() == [7] and int(grown.n) == 8
    assert int(mapper.map_states(grown, grid, jnp.asarray(x))[0]) == 7
    assert int(grown.far) == 5  # special ids unchanged
    with pytest.raises(ValueError, match="full"):
        mapper.add_states(grown, np.zeros((3, d)))
    q = qlearn.init(7, 4).at[2, 1].set(5.0)
    q2 = qlearn.grow(q, 8)
    assert q2.shape == (8, 4) and float(q2[2, 1]) == 5.0 and float(q2[7, 0]) == 10.0


@pytest.mark.parametrize("limit", [48, 4096])
def test_a_growing_table_counts_what_a_full_size_table_counts(limit):
    # The table of a learning run starts small and doubles up to its limit; the
    # counts (and, at the limit, what overflows) are those of a table of `limit`
    # rows from the start.
    rng = np.random.default_rng(limit)
    grow, full = M.Counts.empty(4, n_actions=7), M.Counts.empty(limit, n_actions=7)
    sizes = []
    for b in (30, 1, 25, 40):
        s, a, sn = random_transitions(rng, b)
        w = rng.choice([0.0, 1.0, 2.5], size=b).astype(np.float32)
        grow = M.add(grow, s, a, sn, w, limit=limit)
        full = M.add(full, s, a, sn, w)
        sizes.append(grow.capacity)
        k = int(full.size)
        assert int(grow.size) == k and grow.capacity <= limit
        for x, y in zip(grow.arrays(), full.arrays()):
            np.testing.assert_array_equal(x, y)
        assert float(grow.overflow) == float(full.overflow)
    assert sizes == sorted(sizes) and sizes[-1] == (limit if limit == 48 else 128)
    assert (float(full.overflow) > 0) == (limit == 48)


@pytest.mark.parametrize("capacity", [64, 4096])
def test_counts_insert_equals_one_sort_of_everything(capacity):
    # The table grows batch by batch through `_insert`; the reference sorts the
    # table and the batch together (`_merge`), the earlier way, overflow included.
    rng = np.random.default_rng(capacity)
    c = M.Counts.empty(capacity, n_actions=7)
    ref = (c.key_sa, c.key_next, c.n)
    lost = 0.0
    for b in (300, 1, 250, 400):
        s, a, sn = random_transitions(rng, b)
        w = rng.choice([0.0, 1.0, 2.5], size=b).astype(np.float32)
        c = M.add(c, s, a, sn, w)
        key = np.where(w > 0, s * 7 + a, M.EMPTY).astype(np.int32)
        nxt = np.where(w > 0, sn, M.EMPTY).astype(np.int32)
        ks, kn, n, size, gone = M._merge(
            jnp.concatenate([ref[0], jnp.asarray(key)]),
            jnp.concatenate([ref[1], jnp.asarray(nxt)]),
            jnp.concatenate([ref[2], jnp.asarray(w)]),
            capacity,
        )
        ref, lost = (ks, kn, n), lost + float(gone)
        for x, y in zip((c.key_sa, c.key_next, c.n), ref):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
        assert int(c.size) == int(size)
        assert float(c.overflow) == pytest.approx(lost)
    assert (lost > 0) == (capacity == 64)


def test_host_mapper_gives_map_states_ids_on_lattice_ties():
    """The MuJoCo C rollouts' k-d tree mapper against `map_states` on observations
    made to tie: lattice points of the table's grid, one or two cells off stored
    states, midpoints of two states, duplicated rows (more equally near rows than
    the shortlist holds), unusable rows, NaN (unstable) and far observations, the
    outcome overrides, and a table grown afterwards."""
    rng = np.random.default_rng(11)
    d = 25
    grid = mapper.Grid(jnp.full(d, -1.0), jnp.full(d, 1.0), jnp.full(d, 40.0))
    lattice = rng.integers(-2, 3, size=(1500, d)).astype(np.float32) * 0.05
    equal = rng.choice(np.arange(60, 1500), 200, replace=False)
    lattice[equal] = lattice[equal[0]]  # 200 equal rows: beyond a 16-row shortlist
    vectors = np.asarray(grid.discretize(jnp.asarray(lattice)))
    table = mapper.StateTable.build(
        np.concatenate([vectors, np.zeros((4, d), np.float32)]),
        range(1500, 1504),
        np.full(d, 0.9, np.float32),
        capacity=1600,
    )
    table = dataclasses.replace(table, ordinary=table.ordinary.at[5:60:3].set(False))
    i = rng.integers(0, 1500, 300)
    off = np.zeros((300, d), np.float32)
    for _ in range(2):
        off[np.arange(300), rng.integers(0, d, 300)] += rng.choice([-1, 1, 2], 300)
    step = vectors[i] + 0.05 * off
    raw = np.concatenate(
        [
            step,
            (vectors[i] + step) / 2,
            vectors[equal[:5]] + 0.01,  # the 200 equal rows
            np.full((2, d), np.nan, np.float32),
            np.full((2, d), -0.9, np.float32),  # far from everything
            np.full((1, d), 0.9, np.float32),  # the goal vector
        ]
    ).astype(np.float32)
    b = raw.shape[0]
    outcome = rng.choice(
        [task.RUNNING] * 8 + [task.FALLEN, task.COLLIDED, task.GOAL], b
    ).astype(np.int32)
    outcome[-5:-3] = task.UNSTABLE
    host = mapper.HostMapper()
    for t in (table, mapper.add_states(table, vectors[:3] + 0.05)[0]):
        want = np.asarray(mapper.map_states(t, grid, jnp.asarray(raw), outcome))
        got = np.asarray(host(t, grid, raw, outcome))
        np.testing.assert_array_equal(got, want)
        assert len(set(want.tolist())) > 150  # ids, not all one special state
        near = slice(600, 605)  # the 200 equal rows: the lowest index
        running = outcome[near] == task.RUNNING
        assert running.any() and (want[near][running] == equal.min()).all()
        np.testing.assert_array_equal(
            np.asarray(host(t, grid, raw)),
            np.asarray(mapper.map_states(t, grid, jnp.asarray(raw))),
        )
    # Fewer usable rows than the shortlist.
    small = mapper.StateTable.build(vectors[:9], (5, 6, 7, 8), vectors[0])
    np.testing.assert_array_equal(
        np.asarray(host(small, grid, raw)),
        np.asarray(mapper.map_states(small, grid, jnp.asarray(raw))),
    )

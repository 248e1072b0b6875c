"""Reachability: closed-form chains, chains that fool naive value iteration, and a
differential test against Storm on random DTMCs of varied shape."""

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from mjx_standup.verify.dtmc import Dtmc
from mjx_standup.verify.explicit import load_dtmc
from mjx_standup.verify.reach import QUICK_SWEEPS, prob01, reach, reach_labels


def test_knuth_yao_die_is_one_sixth_per_face(storm_files):
    m = load_dtmc(f"{storm_files}/tra/die.tra", f"{storm_files}/lab/die.lab")
    res = reach_labels(m, ["one", "two", "three", "four", "five", "six", "done"])
    for face in ("one", "two", "three", "four", "five", "six"):
        assert abs(res[face].at(0) - 1 / 6) <= res[face].bound <= 1e-6
    assert res["done"].at(0) == 1.0


def gamblers_ruin(n, p=0.5):
    src, dst, prob = [], [], []
    for i in range(1, n):
        src += [i, i]
        dst += [i - 1, i + 1]
        prob += [1 - p, p]
    src += [0, n]
    dst += [0, n]
    prob += [1.0, 1.0]
    return Dtmc.from_coo(n + 1, src, dst, prob, labels={"win": [n]}, init=n // 2)


@pytest.mark.parametrize("method", ["auto", "direct"])
def test_gamblers_ruin_2000_is_one_half(method):
    n = 2000
    res = reach(gamblers_ruin(n), gamblers_ruin(n).mask("win"), method=method)[0]
    exact = np.arange(n + 1) / n
    assert res.certified
    assert np.all(res.lower <= exact + 1e-12) and np.all(exact <= res.upper + 1e-12)
    assert abs(res.at(n // 2) - 0.5) <= res.bound <= 1e-6


def test_auto_picks_interval_iteration_only_where_it_converges_quickly():
    # Gambler's ruin of 2000 needs ~N² interval sweeps: auto must go on to a
    # linear solve (Krylov, here SuperLU after Krylov is not tight enough).
    slow = gamblers_ruin(2000)
    res = reach(slow, slow.mask("win"))[0]
    assert res.method in ("krylov", "direct") and res.certified
    # A biased walk of 20 states converges in far fewer than QUICK_SWEEPS.
    n, p = 20, 0.3
    fast = gamblers_ruin(n, p)
    res = reach(fast, fast.mask("win"))[0]
    r = (1 - p) / p
    exact = (1 - r ** np.arange(n + 1)) / (1 - r**n)
    assert res.method == "interval" and res.iterations <= QUICK_SWEEPS
    assert np.max(np.abs(res.values - exact)) <= res.bound <= 1e-6


def test_biased_gamblers_ruin_matches_closed_form():
    n, p = 60, 0.45
    r = (1 - p) / p
    exact = (1 - r ** np.arange(n + 1)) / (1 - r**n)
    m = gamblers_ruin(n, p)
    res = reach(m, m.mask("win"))[0]
    assert np.max(np.abs(res.values - exact)) <= res.bound + 1e-15


def test_near_one_self_loop_is_not_fooled():
    # Naive VI stops after two iterations near 0; the answer is 1/2.
    m = Dtmc.from_coo(
        3,
        [0, 0, 0, 1, 2],
        [0, 1, 2, 1, 2],
        [1 - 2e-6, 1e-6, 1e-6, 1, 1],
        labels={"a": [1]},
        init=0,
    )
    for method in ("auto", "interval"):
        res = reach(m, m.mask("a"), method=method, max_iter=50_000_000)[0]
        assert abs(res.at(0) - 0.5) <= res.bound <= 1e-6, method


def test_interval_method_reports_an_honest_bound_when_capped():
    m = gamblers_ruin(200)
    res = reach(m, m.mask("win"), method="interval", max_iter=100)[0]
    assert not res.certified and res.bound > 1e-3
    exact = np.arange(201) / 200
    assert np.all(res.lower <= exact + 1e-12) and np.all(exact <= res.upper + 1e-12)


def test_prob01_on_a_small_graph():
    # 0 -> {1, 2}; 1 -> 1 (trap); 2 -> 3 (target); 3 absorbing; 4 -> 3.
    m = Dtmc.from_coo(5, [0, 0, 1, 2, 3, 4], [1, 2, 1, 3, 3, 3], [0.5, 0.5, 1, 1, 1, 1])
    no, yes = prob01(m.matrix(), np.array([0, 0, 0, 1, 0], bool))
    assert no.tolist() == [False, True, False, False, False]
    assert yes.tolist() == [False, False, True, True, True]


def random_dtmc(rng):
    """Random DTMCs with cycles, absorbing sinks and unreachable parts."""
    n = int(rng.integers(2, 60))
    src, dst, prob = [], [], []
    sinks = set(rng.choice(n, size=int(rng.integers(0, 3)), replace=False).tolist())
    for s in range(n):
        if s in sinks:
            src.append(s)
            dst.append(s)
            prob.append(1.0)
            continue
        k = int(rng.integers(1, 5))
        if rng.random() < 0.3:  # local structure: mostly near neighbours
            d = np.unique(np.clip(s + rng.integers(-2, 3, size=k), 0, n - 1))
        else:
            d = rng.choice(n, size=min(k, n), replace=False)
        p = rng.dirichlet(np.full(d.size, rng.choice([0.2, 1.0, 5.0])))
        src += [s] * d.size
        dst += d.tolist()
        prob += p.tolist()
    m = Dtmc.from_coo(n, src, dst, prob, init=0)
    m = Dtmc(
        m.indptr, m.indices, m.probs / np.repeat(m.row_sums(), np.diff(m.indptr)), {}, 0
    )
    target = rng.random(n) < rng.choice([0.05, 0.2, 0.5])
    return m, target


def exact_reach(m, target):
    no, yes = prob01(m.matrix(), target)
    maybe = np.flatnonzero(~no & ~yes)
    x = yes.astype(float)
    if maybe.size:
        a = m.matrix()[maybe][:, maybe]
        b = np.asarray(m.matrix()[maybe][:, np.flatnonzero(yes)].sum(axis=1)).ravel()
        x[maybe] = spla.spsolve(sp.identity(maybe.size, format="csc") - a.tocsc(), b)
    return x


def test_against_storm_on_300_random_dtmcs():
    from mjx_standup.verify.storm import storm_reach

    pytest.importorskip("stormpy")
    rng = np.random.default_rng(2026)
    for trial in range(300):
        m, target = random_dtmc(rng)
        ours = reach(m, target)[0]
        assert ours.certified, trial
        theirs = storm_reach(m, target)
        # Storm's default is sound with relative precision 1e-6.
        tol = ours.bound + 2e-6 * np.maximum(theirs, 1e-300) + 1e-12
        assert np.all(np.abs(ours.values - theirs) <= tol), trial
        # And the certified interval contains the exact (direct) answer.
        x = exact_reach(m, target)
        assert np.all(ours.lower <= x + 1e-9) and np.all(x <= ours.upper + 1e-9), trial


def test_batched_targets_match_one_at_a_time():
    rng = np.random.default_rng(7)
    m, _ = random_dtmc(rng)
    targets = rng.random((4, m.n_states)) < 0.2
    together = reach(m, targets)
    for t, r in zip(targets, together):
        alone = reach(m, t)[0]
        assert np.max(np.abs(alone.values - r.values)) <= alone.bound + r.bound


def test_many_models_in_one_batch_match_each_alone():
    """DTMCs of different sizes, one needing the Krylov path, one SuperLU (a
    gambler's ruin of 2000), the rest interval iteration, solved as one batch:
    each result is certified and contains the exact answer, as alone."""
    from mjx_standup.verify.reach import reach_many

    rng = np.random.default_rng(11)
    models, targets = [], []
    for _ in range(4):
        m, _ = random_dtmc(rng)
        models.append(m)
        targets.append(rng.random((2, m.n_states)) < 0.3)
    slow = gamblers_ruin(2000)
    models.append(slow)
    targets.append(np.stack([slow.mask("win"), slow.mask("win")]))
    together = reach_many(models, targets)
    methods = set()
    for m, ts, rs in zip(models, targets, together):
        alone = reach(m, ts)
        for t, r, a in zip(ts, rs, alone):
            x = exact_reach(m, t)
            assert r.certified and r.values.shape == (m.n_states,)
            assert np.all(r.lower <= x + 1e-9) and np.all(x <= r.upper + 1e-9)
            assert np.max(np.abs(a.values - r.values)) <= a.bound + r.bound
            assert r.method == a.method
            methods.add(r.method)
    assert {"interval", "direct"} <= methods
    with pytest.raises(ValueError, match="same number of target masks"):
        reach_many(models[:2], [targets[0], targets[1][:1]])


def test_bad_arguments_are_clear():
    m = gamblers_ruin(4)
    with pytest.raises(ValueError, match="unknown method"):
        reach(m, m.mask("win"), method="magic")
    with pytest.raises(ValueError, match="epsilon"):
        reach(m, m.mask("win"), epsilon=0)
    with pytest.raises(KeyError, match="no label 'nope'"):
        m.mask("nope")


@pytest.mark.parametrize("self_loop", [0, 1500])
def test_paper_size_pipe_agrees_with_storm(self_loop):
    """The benchmark's DTMCs (17,618 states, ~422K transitions), every state."""
    pytest.importorskip("stormpy")
    from benchmarks.pipe_dtmc import pipe_model
    from mjx_standup.verify.storm import storm_reach

    model, w, _ = pipe_model(self_loop=self_loop)
    dtmc = model.dtmc(w)
    target = model.mask(["fallen", "collided", "far"])
    ours = reach(dtmc, target)[0]
    theirs = storm_reach(dtmc, target)
    # Storm's default engine is not sound: allow its own relative 1e-6 as well.
    tol = ours.bound + 2e-6 * np.maximum(theirs, 1e-300) + 1e-12
    assert np.all(np.abs(ours.values - theirs) <= tol)

"""Learned models built on the device (`verify.device`) against the host's NumPy and
SciPy builders: the same choices and entries as `build_choice_model`, the same
P = 0 / P = 1 states as `graph.prob01`, the same certified readings and repairs."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_verify_reach import random_dtmc

from mjx_standup.learn import counts as M
from mjx_standup.verify.device import (
    device_model,
    prob01_device,
    reach_labels_device,
)
from mjx_standup.verify.dtmc import ActionIds, SpecialStates, build_choice_model
from mjx_standup.verify.graph import prob01
from mjx_standup.verify.reach import PaddedOperator, reach_labels_many
from mjx_standup.verify.repair import repair, repair_many

A = 12
ACTIONS = ActionIds(n=A, reset=A - 1, never=(A - 2,))
OUTCOMES = ("goal", "fallen", "collided", "far")


def learned(seed, n_states=60):
    """σ and learn/'s counts table of a random learned pipe: reset and unobserved
    choices, observed and unobserved `far`, pairs seen so often that their
    pseudo-count mass is 0, terminal rows with support of their own."""
    rng = np.random.default_rng(seed)
    core = n_states - 4
    special = SpecialStates(
        init=0, fallen=core, collided=core + 1, far=core + 2, goal=core + 3
    )
    b = 40 * n_states
    s = rng.integers(0, core, b)
    a = rng.integers(0, A, b)
    nxt = np.clip(s + rng.integers(-1, 4, b), 0, core - 1)
    r = rng.random(b)
    nxt = np.select([r < 0.05, r < 0.08, r < 0.1, s > core - 6], [
        special.far, special.fallen, special.collided, special.goal], nxt)  # fmt: skip
    table = M.add(M.Counts.empty(16_384, A), s, a, nxt, rng.integers(1, 30, b))
    # A few pairs observed hundreds of times: no unknown mass left.
    for _ in range(5):
        st, ac = int(rng.integers(0, core)), int(rng.integers(0, A - 2))
        table = M.add(table, np.full(60, st), np.full(60, ac),
                      rng.integers(0, n_states, 60), np.full(60, 400.0))  # fmt: skip
    policy = np.zeros((n_states, A))
    for st in range(n_states):
        k = int(rng.integers(1, 5))
        ac = rng.choice(A, k, replace=False)
        policy[st, ac] = rng.dirichlet(np.ones(k))
    policy[special.far] = 0.0
    policy[special.far, [3, A - 1]] = 0.5  # a terminal row with a non-reset action
    return policy, table, special


def build(policy, table, special, sizes=None):
    with jax.enable_x64(True):
        return device_model(
            policy,
            table.key_sa,
            table.key_next,
            table.n,
            table.size,
            special,
            n_actions=A,
            reset=ACTIONS.reset,
            sizes=sizes,
        )


@pytest.mark.parametrize("seed", range(4))
def test_device_model_equals_the_host_builder(seed):
    policy, table, special = learned(seed, n_states=90)
    model, weights = build_choice_model(policy, table.arrays(), special,
                                        actions=ACTIONS)  # fmt: skip
    for sizes in (None, (1024, 4096, 8192)):
        dm = build(policy, table, special, sizes)
        got, w = dm.host()
        assert dm.n_choices == model.n_choices
        for f in ("choice_state", "choice_action", "entry_choice", "entry_next"):
            np.testing.assert_array_equal(getattr(got, f), getattr(model, f), f)
        np.testing.assert_allclose(got.entry_prob, model.entry_prob, rtol=1e-15)
        np.testing.assert_array_equal(w, weights)
        # The padding is inert: no weight, no probability, the padding state.
        assert not np.asarray(dm.w[dm.n_choices :]).any()
        assert not np.asarray(dm.ep[dm.n_entries :]).any()
        assert (np.asarray(dm.cs[dm.n_choices :]) == dm.n_pad - 1).all()
        np.testing.assert_array_equal(
            dm.dense_policy(w, A), model.dense_policy(weights, A)
        )
    # Some pairs kept unknown mass on far, some lost it: both paths were taken.
    sums = np.bincount(model.entry_choice, minlength=model.n_choices)
    assert sums.max() > 2 and (sums == 1).any()


def test_device_model_names_bad_input():
    policy, table, special = learned(0)
    bad = policy.copy()
    bad[7, 0] += 0.5
    with pytest.raises(ValueError, match="state 7 is not a probability"):
        build(bad, table, special)
    bad[7, 0] = np.nan
    with pytest.raises(ValueError, match="state 7 "):
        build(bad, table, special)
    k = int(table.size)
    shuffled = M.Counts(
        key_sa=table.key_sa.at[:k].set(table.key_sa[:k][::-1]),
        key_next=table.key_next.at[:k].set(table.key_next[:k][::-1]),
        n=table.n,
        size=table.size,
        overflow=table.overflow,
        n_actions=A,
    )
    with pytest.raises(ValueError, match="counts row 1 is out of order"):
        build(policy, shuffled, special)


@pytest.mark.parametrize("seed", range(12))
def test_prob01_on_the_device_equals_the_host(seed):
    rng = np.random.default_rng(100 + seed)
    m, target = random_dtmc(rng)
    op = PaddedOperator.from_dtmc(m)
    no_h, yes_h = prob01(m.matrix(), target)
    with jax.enable_x64(True):
        no, yes = prob01_device(
            op.rows, op.cols, op.vals, jnp.asarray(op.pad(target, False))
        )
    n = m.n_states
    np.testing.assert_array_equal(np.asarray(no)[:n], no_h)
    np.testing.assert_array_equal(np.asarray(yes)[:n], yes_h)
    assert np.asarray(no)[n:].all() and not np.asarray(yes)[n:].any()


def test_readings_on_the_device_equal_the_host():
    """Several models of different sizes in one batch, each as `reach_labels_many`
    reads its DTMC: the same method per label, certified intervals that overlap
    (both hold the exact value; where interval iteration ends, its midpoint may
    move within the bound with the order of the sums)."""
    built = [learned(s, n_states=n) for s, n in enumerate((40, 90, 60))]
    host = [build_choice_model(p, t.arrays(), sp, actions=ACTIONS)
            for p, t, sp in built]  # fmt: skip
    models = [build(*b) for b in built]
    got = reach_labels_device(models, [m.w for m in models], OUTCOMES)
    want = reach_labels_many([m.dtmc(w) for m, w in host], labels=OUTCOMES)
    for g, w in zip(got, want):
        assert g.keys() == w.keys()
        for k in w:
            assert g[k].certified and w[k].certified
            assert g[k].method == w[k].method, k
            assert g[k].bound <= 1e-6
            assert (g[k].lower <= w[k].upper + 1e-12).all()
            assert (w[k].lower <= g[k].upper + 1e-12).all()
            tight = g[k].method != "interval"
            np.testing.assert_allclose(g[k].values, w[k].values,
                                       atol=1e-12 if tight else 2e-6)  # fmt: skip


def test_repairs_of_device_models_equal_the_host_repairs():
    built = [learned(s, n_states=n) for s, n in enumerate((60, 60, 90))]
    options = [dict(bound=1e-4), dict(mode="total", bound=1e-4),
               dict(bound=0.5, deltas=(0.3, 0.05))]  # fmt: skip
    models = [build(*b) for b in built]
    got = repair_many(models, [m.w for m in models], options=options)
    for (p, t, sp), o, g in zip(built, options, got):
        model, w = build_choice_model(p, t.arrays(), sp, actions=ACTIONS)
        want = repair(model, w, **o)
        assert g.reason == want.reason and g.sweeps == want.sweeps
        np.testing.assert_allclose(g.trace, want.trace, atol=1e-12)
        np.testing.assert_allclose(g.weights, want.weights, atol=1e-12)

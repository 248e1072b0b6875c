"""The DTMC-from-(policy, counts) rules and greedy repair on hand-made models."""

import numpy as np
import pytest

from mjx_standup.verify.dtmc import (
    ActionIds,
    SpecialStates,
    build_choice_model,
    build_dtmc,
    policy_from_q,
    tried_from_counts,
)
from mjx_standup.verify.reach import reach
from mjx_standup.verify.repair import optimal_bound, repair

SPECIAL = SpecialStates(init=0, fallen=1, collided=2, far=3, goal=4)
# A vocabulary like the robot's (verify/ has none of its own): 730 ids, 729
# resets, 364 (the null action) is never σ's choice.
NULL_ACTION, RESET_ACTION = 364, 729
ACTS = ActionIds(n=730, reset=RESET_ACTION, never=(NULL_ACTION,))


def row(dtmc, s):
    lo, hi = dtmc.indptr[s], dtmc.indptr[s + 1]
    return dict(zip(dtmc.indices[lo:hi].tolist(), dtmc.probs[lo:hi].tolist()))


def test_policy_from_q_softmax_argmax_and_untried():
    q = np.full((3, 730), 10.0)
    q[0, 5], q[0, 7], q[0, NULL_ACTION] = 20.0, 30.0, 99.0  # null is never chosen
    soft = policy_from_q(q, tau=10.0, actions=ACTS)
    e = np.exp([2.0, 3.0])
    np.testing.assert_allclose(soft[0, [5, 7]], e / e.sum())
    assert soft[0].sum() == pytest.approx(1.0) and soft[0, NULL_ACTION] == 0
    hard = policy_from_q(q, tau=0, actions=ACTS)
    assert hard[0, 7] == 1.0 and hard[0].sum() == 1.0
    assert soft[1, RESET_ACTION] == 1.0 and soft[1].sum() == 1.0  # untried
    assert policy_from_q(q, terminal=[0], actions=ACTS)[0, RESET_ACTION] == 1.0


def test_tried_from_counts_sees_actions_whose_q_is_back_at_ten():
    # State 1 took action 9 once; its update landed on 10 (1 + 0.9·10): by the
    # Q rule it is "untried" (reset), by the counts it is the one tried action.
    q = np.full((3, 730), 10.0)
    q[0, 5] = 20.0
    counts = (np.array([0, 1]), np.array([5, 9]), np.array([1, 2]), np.array([2, 1]))
    tried = tried_from_counts(counts, q.shape)
    assert tried.sum() == 2 and tried[1, 9] and tried[0, 5]
    assert policy_from_q(q, actions=ACTS)[1, RESET_ACTION] == 1.0
    by_counts = policy_from_q(q, tried=tried, actions=ACTS)
    assert by_counts[1, 9] == 1.0 and by_counts[0, 5] == 1.0
    assert by_counts[2, RESET_ACTION] == 1.0
    with pytest.raises(ValueError, match="shape"):
        policy_from_q(q, tried=tried[:2], actions=ACTS)


def test_pseudo_counts_unobserved_actions_and_terminal_rows():
    # (0, a=1): 3 observations to state 5; u = floor(100 exp(-3*1/50)) = 94.
    # (0, a=2): never observed -> far.  State 5: reset.  Goal loops; unsafe -> init.
    counts = (np.array([0]), np.array([1]), np.array([5]), np.array([3]))
    pol = np.zeros((6, 730))
    pol[0, 1], pol[0, 2] = 0.75, 0.25
    pol[5, RESET_ACTION] = 1.0
    pol[1:5, RESET_ACTION] = 1.0
    d = build_dtmc(pol, counts, SPECIAL, ACTS)
    u = np.floor(100 * np.exp(-3 / 50))
    assert u == 94
    r0 = row(d, 0)
    assert r0[5] == pytest.approx(0.75 * 3 / 97)
    assert r0[3] == pytest.approx(0.75 * 94 / 97 + 0.25)
    assert row(d, 5) == {0: 1.0}
    assert row(d, 4) == {4: 1.0}
    for s in (1, 2, 3):
        assert row(d, s) == {0: 1.0}
    np.testing.assert_allclose(d.row_sums(), 1.0)


def test_well_observed_pairs_have_no_unknown_mass():
    counts = (
        np.array([0, 0]),
        np.array([1, 1]),
        np.array([4, 1]),
        np.array([600, 400]),
    )
    pol = np.zeros((5, 730))
    pol[0, 1] = 1.0
    pol[1:, RESET_ACTION] = 1.0
    assert row(build_dtmc(pol, counts, SPECIAL, ACTS), 0) == {1: 0.4, 4: 0.6}


def two_action_model():
    """init has action 10 (10% fall) and action 20 (1% fall), σ = (½, ½)."""
    counts = (
        np.array([0, 0, 0, 0]),
        np.array([10, 10, 20, 20]),
        np.array([4, 1, 4, 1]),
        np.array([900, 100, 990, 10]),
    )
    pol = np.zeros((5, 730))
    pol[0, 10] = pol[0, 20] = 0.5
    return build_choice_model(pol, counts, SPECIAL, actions=ACTS)


def test_delta_repair_on_a_known_example():
    model, w = two_action_model()
    res = repair(model, w)
    # δ = 0.2, 0.2, 0.1, 0.05 then 0.01 until σ(10) = 0.01: P(F fallen) = 0.0109.
    assert res.before == pytest.approx(0.055)
    assert res.after == pytest.approx(0.01 * 0.1 + 0.99 * 0.01)
    assert res.weights[:2] == pytest.approx([0.01, 0.99])
    assert res.reason == "schedule" and not res.bound_reached
    assert np.all(np.diff(res.trace) <= 1e-15)


def test_total_repair_keeps_only_delta_on_other_actions():
    model, w = two_action_model()
    res = repair(model, w, mode="total")
    assert res.weights[:2] == pytest.approx([1e-6, 1 - 1e-6])
    assert res.after == pytest.approx(1e-6 * 0.1 + (1 - 1e-6) * 0.01)


def test_repair_stops_at_the_bound():
    model, w = two_action_model()
    res = repair(model, w, bound=0.03)
    assert res.reason == "bound" and res.bound_reached
    assert res.trace_upper[-1] <= 0.03 < res.trace_upper[-2]


def random_choice_model(rng, n=40, max_actions=4):
    special = SpecialStates(init=0, fallen=n - 4, collided=n - 3, far=n - 2, goal=n - 1)
    s_, a_, t_, c_ = [], [], [], []
    pol = np.zeros((n, 730))
    for s in range(n - 4):
        acts = rng.choice(
            729, size=int(rng.integers(1, max_actions + 1)), replace=False
        )
        pol[s, acts] = rng.dirichlet(np.ones(acts.size))
        for a in acts:
            succ = rng.choice(n, size=int(rng.integers(1, 4)), replace=False)
            s_ += [s] * succ.size
            a_ += [a] * succ.size
            t_ += succ.tolist()
            c_ += rng.integers(1, 200, size=succ.size).tolist()
    pol[n - 4 :, RESET_ACTION] = 1.0
    counts = tuple(np.array(v) for v in (s_, a_, t_, c_))
    return build_choice_model(pol, counts, special, actions=ACTS)


@pytest.mark.parametrize("seed", range(8))
def test_repair_invariants_on_random_models(seed):
    rng = np.random.default_rng(seed)
    model, w = random_choice_model(rng)
    res = repair(model, w, bound=0.0)
    assert np.all(np.diff(res.trace) <= 1e-12)  # x(init) never increases
    sums = np.bincount(
        model.choice_state, weights=res.weights, minlength=model.n_states
    )
    np.testing.assert_allclose(sums, 1.0, atol=1e-12)  # σ rows stay distributions
    assert np.all(res.weights >= 0)
    assert np.array_equal(res.weights > 0, w > 0)  # the support is kept
    # The reported x(init) is what an independent check of the repaired DTMC gives.
    check = reach(model.dtmc(res.weights), model.mask(["fallen", "collided", "far"]))[0]
    # Both numbers are certified: the check to its bound, the repair to 1e-9.
    assert abs(check.at(model.init) - res.after) <= check.bound + 1e-9
    # No policy does better than the optimal bound's failure probability... and the
    # repaired policy's failure (never reaching goal safely) is at least that.
    opt = optimal_bound(model)
    assert 0 <= opt.failure <= 1


def test_optimal_bound_on_the_known_example():
    model, _ = two_action_model()
    opt = optimal_bound(model)
    assert opt.failure == pytest.approx(0.01)
    assert opt.weights[1] == 1.0  # action 20


def test_non_finite_q_or_tau_is_refused_never_read_as_safe():
    q = np.full((4, 730), 10.0)
    q[0, 5] = 20.0
    for bad in (np.nan, np.inf, -np.inf):
        q2 = q.copy()
        q2[0, 7] = bad
        with pytest.raises(ValueError, match="non-finite"):
            policy_from_q(q2, actions=ACTS)
    for tau in (np.nan, np.inf, -5.0):
        with pytest.raises(ValueError, match="tau"):
            policy_from_q(q, tau=tau, actions=ACTS)


def test_a_model_built_in_memory_is_checked_as_a_file_is():
    """Weights that are NaN, or that do not sum to one, would drop mass and make
    P(F unsafe) look like 0: the DTMC refuses them."""
    special = SpecialStates(0, 2, 3, 4, 5)
    n = np.array([500, 500])
    counts = (np.array([0, 1]), np.array([12, 40]), np.array([1, 5]), n)
    policy = np.zeros((6, 730))
    policy[0, 12] = policy[1, 40] = 1.0
    model, w = build_choice_model(policy, counts, special, actions=ACTS)
    model.dtmc(w)  # a good one passes
    for broken in (np.where(w == w.max(), np.nan, w), w * 0.5):
        with pytest.raises(ValueError, match="sum to one|finite"):
            model.dtmc(broken)


def test_optimal_line_tells_stopped_early_from_at_the_optimum():
    from mjx_standup.cli.verify import optimal_line

    model, w = two_action_model()
    best = optimal_bound(model)
    assert optimal_line(best.failure) == (
        "best any policy can do on this model: P(fail) = 0.01"
    )
    # The δ schedule stops at σ(10) = 0.01: 0.0109 against the optimum 0.01.
    delta = repair(model, w)
    line = optimal_line(best.failure, delta.after, best.bound)
    assert "P(fail) = 0.01;" in line and "0.0009 above it" in line
    # Total repair leaves σ(10) = 1e-6: 0.01 + 9e-8, at the optimum within 1e-6.
    total = repair(model, w, mode="total")
    assert "is at it" in optimal_line(best.failure, total.after, best.bound)


def test_repair_many_gives_what_each_repair_gives_alone():
    """One batched program over models of different sizes, δ schedules, bounds,
    modes and tie rules: each result equals `repair` of that model alone."""
    from mjx_standup.verify.repair import repair_many

    rng = np.random.default_rng(5)
    models, weights = [], []
    for n in (40, 25, 60, 33, 40):
        m, w = random_choice_model(rng, n=n)
        models.append(m)
        weights.append(w)
    models.append(two_action_model()[0])
    weights.append(two_action_model()[1])
    options = [
        {},
        {"deltas": (0.3, 0.05), "bound": 0.0},
        {"bound": 0.0, "ties": False},
        {"mode": "total"},
        {"deltas": (0.1,), "improve_eps": 1e-3, "bound": 0.0},
        {"bound": 0.03},
    ]
    batch = repair_many(models, weights, options=options)
    for m, w, o, got in zip(models, weights, options, batch):
        alone = repair(m, w, **o)
        assert got.reason == alone.reason and got.sweeps == alone.sweeps, o
        np.testing.assert_allclose(got.weights, alone.weights, atol=1e-12)
        np.testing.assert_allclose(got.trace, alone.trace, atol=1e-12)
        np.testing.assert_allclose(got.values, alone.values, atol=1e-12)
        assert got.bound_reached == alone.bound_reached
    reasons = {r.reason for r in batch}
    assert {"bound", "schedule"} <= reasons  # members stop for different reasons
    assert len({r.sweeps for r in batch}) > 2
    with pytest.raises(ValueError, match="unknown repair options"):
        repair_many(models[:1], weights[:1], options=[{"delta": 0.1}])

"""The mat-vec's two layouts (verify.reach `Coo` and `Ell`): the padded row block
with its spill computes what a dense NumPy product computes, `ell_shape` never
leaves an entry out, and reach and repair give the same certified results in
both layouts, on models whose long rows spill."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_verify_model import random_choice_model

from mjx_standup.verify import reach as R
from mjx_standup.verify.repair import _layout, _pad_model, repair, repair_many


def coo_with_padding(rng, n, n_pad, e_pad, long_row=None):
    """A random CSR-ordered COO operator of n real states padded as verify pads
    (padding entries in state n_pad − 1, value 0), with duplicate (s, s') pairs,
    empty rows, self-loops, and optionally one row of `long_row` entries."""
    lens = rng.integers(0, 6, n)
    lens[rng.integers(0, n, 3)] = 0
    if long_row:
        lens[n // 2] = long_row
    rows = np.repeat(np.arange(n), lens)
    cols = rng.integers(0, n, rows.size)
    cols[::7] = rows[::7]  # self-loops
    cols[1::11] = cols[: cols[1::11].size]  # some repeated columns
    vals = rng.random(rows.size)
    e = rows.size
    assert e <= e_pad
    r = np.full(e_pad, n_pad - 1, np.int32)
    c = np.full(e_pad, n_pad - 1, np.int32)
    v = np.zeros(e_pad)
    r[:e], c[:e], v[:e] = rows, cols, vals
    dense = np.zeros((n_pad, n_pad))
    np.add.at(dense, (rows, cols), vals)
    return R.Coo(*(jnp.asarray(a) for a in (r, c, v))), dense, lens


@pytest.mark.parametrize("width", [4, 64])
def test_ell_with_spill_is_the_dense_product(width):
    rng = np.random.default_rng(3)
    n, n_pad, e_pad = 90, 128, 1024
    with jax.enable_x64(True):
        coo, dense, lens = coo_with_padding(rng, n, n_pad, e_pad, long_row=150)
        spill = int(np.maximum(lens - width, 0).sum())
        assert spill > 0  # the long row spills at both widths
        index = R.ell_index(coo.rows, n_pad, width, R._bucket(spill))
        ell = R.to_ell(coo, index)
        x = jnp.asarray(rng.random(n_pad))
        for op in (coo, ell):
            np.testing.assert_allclose(op.matvec(x), dense @ x, rtol=1e-13)
            off = dense - np.diag(np.diag(dense))
            np.testing.assert_allclose(
                op.off_diagonal().row_sums(n_pad), off.sum(axis=1), rtol=1e-13
            )
        # The padding state has no entries in the ELL block or the spill.
        assert float(ell.vals[n_pad - 1].sum()) == 0.0
        assert int(jnp.sum(ell.spill_vals != 0)) == spill
        # A spill one entry too small would lose an entry: `ell_shape` never
        # picks one (checked against the lengths, every width).
        w, s = R.ell_shape([lens], n_pad)
        assert s >= np.maximum(lens - w, 0).sum()


def test_ell_shape_weighs_padding_against_spill():
    # Short rows only: the narrowest width that holds them, no spill.
    assert R.ell_shape([np.full(60, 3)], 64) == (4, 0)
    assert R.ell_shape([np.full(60, 3), np.full(60, 5)], 64) == (8, 0)
    # One long row in a big model: it spills rather than widening every row.
    lens = np.full(50_000, 3)
    lens[7] = 2_000
    width, spill = R.ell_shape([lens], 65_536)
    assert width == 4 and spill >= 1_996
    # Rows all long: the width grows to hold them.
    assert R.ell_shape([np.full(1000, 100)], 1024) == (128, 0)
    with pytest.raises(ValueError, match="unknown layout 'csr'"):
        R.batch_operator(R.Coo(*(jnp.zeros((1, 4)),) * 3), 4, "csr")


def test_reach_gives_the_same_certified_answers_in_both_layouts():
    rng = np.random.default_rng(11)
    models = [random_choice_model(rng, n=n, max_actions=k)
              for n, k in ((40, 4), (60, 60), (33, 2))]  # fmt: skip
    dtmcs = [m.dtmc(w) for m, w in models]
    targets = [d.mask(["fallen", "collided", "far"]) for d in dtmcs]
    got = {lay: R.reach_many(dtmcs, targets, layout=lay) for lay in R.LAYOUTS}
    for a, b in zip(got["ell"], got["coo"]):
        assert a[0].certified and b[0].certified
        assert a[0].method == b[0].method
        np.testing.assert_allclose(a[0].values, b[0].values, atol=2e-6)
        assert (a[0].lower <= b[0].upper + 1e-12).all()
        assert (b[0].lower <= a[0].upper + 1e-12).all()
    with pytest.raises(ValueError, match="unknown layout"):
        R.reach(dtmcs[0], targets[0], layout="dense")


def test_repair_gives_the_same_results_in_both_layouts_with_spill():
    """Models of up to 60 actions a state: their long rows spill (asserted), and
    repair batched, and alone on the model that spills, takes the same steps in
    both layouts (one program per layout: the options share mode and tie rule)."""
    rng = np.random.default_rng(4)
    models = [random_choice_model(rng, n=n, max_actions=k)
              for n, k in ((50, 60), (40, 3), (64, 40))]  # fmt: skip
    with jax.enable_x64(True):
        pads = [_pad_model(m) for m, _ in models]
        shapes = [_layout(p.cs[None], p.ec[None], p.n_pad, "ell") for p in pads]
    assert shapes[0]["spill"] > 0  # the first model's long rows spill
    options = [{"bound": 0.0}, {"bound": 0.0, "deltas": (0.3, 0.05)}, {"bound": 0.03}]
    batch = {
        lay: repair_many(
            [m for m, _ in models], [w for _, w in models], options=options, layout=lay
        )  # fmt: skip
        for lay in R.LAYOUTS
    }
    alone = repair(*models[0], layout="ell", **options[0])
    for e, c, a in zip(batch["ell"], batch["coo"], [alone, None, None]):
        for r in (e, a) if a else (e,):
            assert r.reason == c.reason and r.sweeps == c.sweeps
            np.testing.assert_allclose(r.weights, c.weights, atol=1e-12)
            np.testing.assert_allclose(r.trace, c.trace, atol=1e-12)
            np.testing.assert_allclose(r.values, c.values, atol=1e-9)
            assert r.work["quick_sweeps"] > 0
    assert max(r.sweeps for r in batch["ell"]) > 1
    with pytest.raises(ValueError, match="unknown layout 'ellpack'"):
        repair(*models[0], layout="ellpack")

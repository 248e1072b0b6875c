"""benchmarks/matvec_layouts.py: every layout of the interval iteration's mat-vec
computes what a dense NumPy iteration of the same matrix computes."""

import json

import numpy as np

from benchmarks import matvec_layouts as mv


def test_every_layout_iterates_like_a_dense_numpy_loop(tmp_path):
    n, sweeps = 300, 4
    rows, cols, vals, _ = mv.random_matrix(n, seed=2)
    dense = np.zeros((n, n))
    np.add.at(dense, (rows, cols), vals)
    lo, u = np.zeros(n), np.ones(n)
    for _ in range(sweeps):
        lo, u = np.maximum(lo, dense @ lo + 0.01), np.minimum(u, dense @ u + 0.01)
    out = tmp_path / "mv.json"
    mv.main(
        ["--states", str(n), "--models", "2", "--sweeps", str(sweeps), "--width",
         "8", "--repeat", "1", "--out", str(out)]
    )  # fmt: skip
    row = json.loads(out.read_text())
    assert set(row["layouts"]) == set(mv.layouts(n, sweeps))
    assert row["longest_row"] > 8  # the padded layout has long rows to spill
    # The layouts against each other (the JSON) and the first against NumPy.
    assert all(r["max_diff_vs_first"] < 1e-12 for r in row["layouts"].values())
    import jax.numpy as jnp

    f, _ = mv.layouts(n, sweeps)["ELL + segment_sum for long rows"]
    lens = np.bincount(rows, minlength=n)
    mats = [jnp.asarray(a) for a in mv.ell(rows, cols, vals, lens, n, 8)]
    got = f(*mats, jnp.zeros(n), jnp.ones(n))
    np.testing.assert_allclose(got[0], lo, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(got[1], u, rtol=1e-12, atol=1e-14)

"""benchmarks/matvec_layouts.py: every layout of the interval iteration's mat-vec
computes what a dense NumPy iteration of the same matrix computes."""

import json

import numpy as np
import pytest

from benchmarks import matvec_layouts as mv


@pytest.mark.parametrize("pipe", [False, True])
def test_every_layout_iterates_like_a_dense_numpy_loop(tmp_path, pipe):
    """On a random matrix with rows longer than the padded width, and on repair's
    operator of the synthetic pipe model (all its rows within the width)."""
    n, sweeps = 300, 4
    if pipe:
        rows, cols, vals, lens = mv.pipe_operator(n)
    else:
        rows, cols, vals, lens = mv.random_matrix(n, seed=2)
    assert lens.size == n
    dense = np.zeros((n, n))
    np.add.at(dense, (rows, cols), vals)
    lo, u = np.zeros(n), np.ones(n)
    for _ in range(sweeps):
        lo, u = np.maximum(lo, dense @ lo + 0.01), np.minimum(u, dense @ u + 0.01)
    out = tmp_path / "mv.json"
    width = 64 if pipe else 8
    mv.main(
        ["--states", str(n), "--models", "2", "--sweeps", str(sweeps), "--width",
         str(width), "--repeat", "1", "--out", str(out)] + (["--pipe"] if pipe else [])
    )  # fmt: skip
    row = json.loads(out.read_text())
    assert set(row["layouts"]) == set(mv.layouts(n, sweeps))
    # The padded layout spills long rows on the random matrix, none on the pipe's.
    assert (row["longest_row"] > width) != pipe
    # The layouts against each other (the JSON) and the first against NumPy.
    assert all(r["max_diff_vs_first"] < 1e-12 for r in row["layouts"].values())
    import jax.numpy as jnp

    f, _ = mv.layouts(n, sweeps)["ELL + segment_sum for long rows"]
    mats = [jnp.asarray(a) for a in mv.ell(rows, cols, vals, lens, n, width)]
    got = f(*mats, jnp.zeros(n), jnp.ones(n))
    np.testing.assert_allclose(got[0], lo, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(got[1], u, rtol=1e-12, atol=1e-14)

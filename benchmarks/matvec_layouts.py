"""The sparse mat-vec of the sweep's interval iteration in four layouts, on the
device JAX has: one `segment_sum` per bound (what verify/reach.py does), both
bounds as one [n, 2] `segment_sum`, both as one 1-D `segment_sum` over 2n
segments, and a padded row layout (ELL, the first `--width` entries of each row
gathered and summed along the row, the rest by `segment_sum`). A random
row-stochastic-like matrix of the paper model's size (54,268 states, about 1.8M
entries per model, row lengths log-normal), `--models` of them under `jax.vmap`
as `repair_many` batches them, `--sweeps` sweeps of both bounds in a `fori_loop`.
`--pipe` takes instead the operator repair iterates on: the entries of the
synthetic pipe-shaped learned model (`benchmarks.pipe_dtmc`, self-loops 20 as in
the sweep benchmarks) under its σ, one per (choice, successor), rows by state.

On the H100 (2026-12-22) the [n, 2] form made the batched repair 3.1x slower
than one `segment_sum` per bound, where on the 2-core CPU it was 1.5x faster;
the ELL form (0.37 against 2.25 ms a sweep here, `--pipe`) made it 3.6x faster
and is what verify/ uses (`verify.reach.Ell`; BENCHMARKS.md): the layout is
chosen by measuring the whole program, not this kernel alone.

    python -m benchmarks.matvec_layouts --out matvec.json
    python -m benchmarks.matvec_layouts --pipe --out matvec_pipe.json
    python -m benchmarks.matvec_layouts --states 3000 --models 2 --sweeps 5  # a CPU
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np


def random_matrix(n: int, seed: int = 0):
    """(rows, cols, vals, lengths): CSR-ordered entries, rows of log-normal length
    (mean about 34, at most 2,000), each row's values summing to 1/1.01."""
    rng = np.random.default_rng(seed)
    lens = np.minimum(rng.lognormal(3.2, 0.8, n).astype(int) + 1, 2000)
    rows = np.repeat(np.arange(n), lens).astype(np.int32)
    cols = rng.integers(0, n, rows.size).astype(np.int32)
    vals = rng.random(rows.size)
    vals /= np.bincount(rows, vals)[rows] * 1.01
    return rows, cols, vals, lens


def pipe_operator(n: int, seed: int = 0):
    """(rows, cols, vals, lengths) of repair's entry operator on the synthetic
    pipe model of n states: P(s' | s, a) · σ(s, a) per entry, rows sorted."""
    from benchmarks.pipe_dtmc import pipe_model

    model, weights, _ = pipe_model(n, seed=seed, self_loop=20)
    rows = model.choice_state[model.entry_choice].astype(np.int32)
    vals = weights[model.entry_choice] * model.entry_prob
    lens = np.bincount(rows, minlength=model.n_states)
    return rows, model.entry_next.astype(np.int32), vals, lens


def ell(rows, cols, vals, lens, n, width):
    """(ell_cols [n, width], ell_vals, rest_rows, rest_cols, rest_vals)."""
    pos = np.arange(rows.size) - np.repeat(np.cumsum(lens) - lens, lens)
    inside = pos < width
    ec = np.zeros((n, width), np.int32)
    ev = np.zeros((n, width))
    ec[rows[inside], pos[inside]] = cols[inside]
    ev[rows[inside], pos[inside]] = vals[inside]
    return ec, ev, rows[~inside], cols[~inside], vals[~inside]


def _seg(r, c, v, x, n):
    return jax.ops.segment_sum(v * x[c], r, num_segments=n, indices_are_sorted=True)


def layouts(n: int, sweeps: int):
    """name -> f(matrix arrays..., lo, u) -> (lo, u) after `sweeps` sweeps."""

    def loop(step):
        def run(*args):
            *m, lo, u = args
            return jax.lax.fori_loop(0, sweeps, lambda i, s: step(*m, *s), (lo, u))

        return run

    def per_bound(r, c, v, lo, u):
        return (
            jnp.maximum(lo, _seg(r, c, v, lo, n) + 0.01),
            jnp.minimum(u, _seg(r, c, v, u, n) + 0.01),
        )

    def stacked(r, c, v, lo, u):
        x = jnp.stack([lo, u], axis=1)
        f = jax.ops.segment_sum(
            v[:, None] * x[c], r, num_segments=n, indices_are_sorted=True
        )
        return jnp.maximum(lo, f[:, 0] + 0.01), jnp.minimum(u, f[:, 1] + 0.01)

    def concat(r, c, v, lo, u):
        r2 = jnp.concatenate([r, r + n])
        f = jax.ops.segment_sum(
            jnp.concatenate([v * lo[c], v * u[c]]),
            r2,
            num_segments=2 * n,
            indices_are_sorted=True,
        )
        return jnp.maximum(lo, f[:n] + 0.01), jnp.minimum(u, f[n:] + 0.01)

    def padded(ec, ev, rr, rc, rv, lo, u):
        def mv(x):
            return (ev * x[ec]).sum(axis=1) + _seg(rr, rc, rv, x, n)

        return jnp.maximum(lo, mv(lo) + 0.01), jnp.minimum(u, mv(u) + 0.01)

    return {
        "segment_sum per bound": (loop(per_bound), "coo"),
        "one [n, 2] segment_sum": (loop(stacked), "coo"),
        "one 1-D segment_sum, 2n segments": (loop(concat), "coo"),
        "ELL + segment_sum for long rows": (loop(padded), "ell"),
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--states", type=int, default=54_268)
    ap.add_argument("--models", type=int, default=9)
    ap.add_argument("--sweeps", type=int, default=100)
    ap.add_argument("--width", type=int, default=64)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument(
        "--pipe", action="store_true", help="repair's operator on the pipe model"
    )
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    jax.config.update("jax_enable_x64", True)  # verify/ iterates in float64
    b = args.models
    if args.pipe:
        rows, cols, vals, lens = pipe_operator(args.states)
    else:
        rows, cols, vals, lens = random_matrix(args.states)
    n = lens.size

    def batch(*arrays):
        return [jnp.asarray(np.broadcast_to(a, (b, *a.shape)).copy()) for a in arrays]

    mats = {
        "coo": batch(rows, cols, vals),
        "ell": batch(*ell(rows, cols, vals, lens, n, args.width)),
    }
    lo0, u0 = jnp.zeros((b, n)), jnp.ones((b, n))
    row = dict(
        date=time.strftime("%Y-%m-%d"),
        device=str(jax.devices()[0]),
        jax=jax.__version__,
        states=n,
        matrix="pipe model under σ" if args.pipe else "random",
        models=b,
        entries_per_model=int(rows.size),
        longest_row=int(lens.max()),
        sweeps=args.sweeps,
        width=args.width,
        layouts={},
    )
    first = None
    for name, (f, kind) in layouts(n, args.sweeps).items():
        g = jax.jit(jax.vmap(f))
        t = time.perf_counter()
        out = jax.block_until_ready(g(*mats[kind], lo0, u0))
        compile_s = time.perf_counter() - t
        warm = []
        for _ in range(args.repeat):
            t = time.perf_counter()
            jax.block_until_ready(g(*mats[kind], lo0, u0))
            warm.append(time.perf_counter() - t)
        first = out if first is None else first
        diff = max(float(jnp.max(jnp.abs(a - c))) for a, c in zip(out, first))
        row["layouts"][name] = dict(
            first_s=compile_s,
            warm_s=min(warm),
            per_sweep_ms=min(warm) / args.sweeps * 1e3,
            max_diff_vs_first=diff,
        )
        print(f"{name}: {min(warm) / args.sweeps * 1e3:.3f} ms a sweep", flush=True)
    if args.out:
        with open(args.out, "w") as fh:
            json.dump(row, fh, indent=1)
    print(json.dumps(row))


if __name__ == "__main__":
    main()

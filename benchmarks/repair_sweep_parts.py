"""Where one greedy-repair sweep's certified solve spends its time, and whether a
warm start from the last sweep's solution would shorten it.

On a synthetic pipe-shaped learned model (`benchmarks.pipe_dtmc`, the paper's δ
schedule, repair's inner precision 1e-9) it times, warm (compile apart), each
part of `verify.repair._solve`: the short interval iteration from (0, 1), the
Krylov candidate cold and warm-started with its certificate, and the refinement
after it; then, after one repair step (δ = 0.2), it iterates the Jacobi operator
of the new policy from the old solution and reports every 4th sweep's residual
and whether `reach.certify` proves a bound from it with the old step counts v.
Then the whole repair, warm.

    PYTHONPATH=. python -m benchmarks.repair_sweep_parts --states 12000
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp

from benchmarks.pipe_dtmc import pipe_model
from mjx_standup.verify import repair as R
from mjx_standup.verify.reach import (
    QUICK_SWEEPS,
    certify,
    jacobi,
    krylov_candidate,
    leaving,
    refine,
)

EPSILON = 1e-9  # repair's default inner precision


def _timed(f, *args):
    jax.block_until_ready(f(*args))  # compile
    t0 = time.perf_counter()
    out = jax.block_until_ready(f(*args))
    return time.perf_counter() - t0, out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--states", type=int, default=12_000)
    ap.add_argument("--self-loop", type=int, default=20, dest="self_loop")
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    model, w, _ = pipe_model(args.states, self_loop=args.self_loop)
    job = R._job(
        model,
        w,
        bound=1e-3,
        deltas=None,
        improve_eps=1e-6,
        mode="delta",
        unsafe=R.UNSAFE_LABELS,
        epsilon=EPSILON,
        ties=True,
    )
    sizes = R._sizes(model)
    cs, ec, en, ep, w0, maybe, yes, repairable = R._arguments(job, sizes, 4)[:8]
    pm = R._Padded(cs, ec, en, ep, sizes[0], sizes[1])
    n = sizes[0]

    def system(wv):  # the COO operator of weights wv (as repair's `_solve`)
        return R.Coo(pm.cs[pm.ec], pm.en, wv[pm.ec] * pm.ep)

    @jax.jit
    def quick(wv):
        yesf = yes.astype(jnp.float64)
        hi = jnp.where(maybe, 1.0, yesf)
        return refine(system(wv), maybe, yes, yesf, hi, EPSILON, QUICK_SWEEPS)

    @jax.jit
    def krylov(wv, x0, v0):
        op = system(wv)
        x, v = krylov_candidate(op, maybe, yes, x0, v0, 1e-13, 2000)
        return (x, v, *certify(op, maybe, yes, x, v))

    row = dict(
        date=time.strftime("%Y-%m-%d"),
        device=str(jax.devices()[0]),
        jax=jax.__version__,
        states=model.n_states,
        choices=model.n_choices,
        entries=int(model.entry_choice.size),
    )
    t, (lo_q, up_q, k_q) = _timed(quick, w0)
    row["quick_s"], row["quick_sweeps"] = t, int(k_q)
    row["quick_gap"] = float(jnp.max(up_q - lo_q))
    t, (x, v, lo, up, ok) = _timed(krylov, w0, jnp.zeros(n), jnp.ones(n))
    row["krylov_cold_s"], row["krylov_cold_ok"] = t, bool(ok)
    t, _ = _timed(krylov, w0, x, v)
    row["krylov_warm_same_w_s"] = t
    x_mid = (lo_q + up_q) / 2
    w1, _ = R._repair_step(pm, w0, x_mid, 0.2, repairable, False, True)
    t, (x1, *_rest) = _timed(krylov, w1, x, v)
    row["krylov_warm_next_w_s"] = t
    t, (_, _, k1) = _timed(quick, w1)
    row["quick_next_w_s"], row["quick_next_w_sweeps"] = t, int(k1)

    # The warm start: the new policy's Jacobi operator from the old solution.
    op1 = system(w1)
    off, out = leaving(op1, n)
    F = jax.jit(lambda y: jacobi(off, out, maybe, yes, y))
    cert = jax.jit(lambda y, s: certify(op1, maybe, yes, y, s))
    y, trail = x_mid, []
    for k in range(64):
        if k % 4 == 0:
            lo_w, up_w, ok_w = cert(y, v)
            res = jnp.max(jnp.abs(jnp.where(maybe, F(y) - y, 0.0)))
            trail.append(
                dict(
                    sweeps=k,
                    residual=float(res),
                    certified=bool(ok_w),
                    gap=float(jnp.max(up_w - lo_w)),
                )  # fmt: skip
            )
        y = F(y)
    row["warm_start"] = trail
    row["init_change"] = float(x1[model.init] - x_mid[model.init])
    R.repair(model, w)  # compile
    t0 = time.perf_counter()
    rep = R.repair(model, w)
    row["repair_warm_s"], row["repair_sweeps"] = time.perf_counter() - t0, rep.sweeps
    row["per_sweep_s"] = row["repair_warm_s"] / max(rep.sweeps, 1)
    print(json.dumps(row, indent=1))
    if args.out:
        with open(args.out, "w") as f:
            json.dump(row, f, indent=1)
    return row


if __name__ == "__main__":
    main()

"""Benchmark verify/ against Storm on a paper-size pipe DTMC (one run, one machine).

Measures, in this order and on the same machine:
- our certified reachability P(F unsafe) (warm, compile reported apart);
- stormpy 2.0's default sound check, in memory and via .tra/.lab files as the
  reference implementation did at every repair step;
- a full greedy repair: ours (one jitted loop) against the same greedy loop with
  Storm computing x at every sweep (via files). The Storm loop is run for
  `--storm-sweeps` sweeps and its per-sweep time is extrapolated to our sweep count.

    python -m benchmarks.bench_verify [--storm-sweeps 5] [--out bench_verify.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import tempfile
import time

import jax
import numpy as np

from benchmarks.pipe_dtmc import pipe_model
from mjx_standup.verify.explicit import write_lab, write_tra
from mjx_standup.verify.reach import reach
from mjx_standup.verify.repair import repair

UNSAFE = ["fallen", "collided", "far"]


def timed(fn, repeat):
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def device_solve_time(dtmc, target, repeat):
    """The jitted part alone (Krylov candidate, certificate, refinement), with the
    operator and the prob0/prob1 masks already on the device."""
    import importlib

    import jax.numpy as jnp

    R = importlib.import_module("mjx_standup.verify.reach")
    no, yes = R.prob01(dtmc.matrix(), target)
    op = R.PaddedOperator.from_dtmc(dtmc)
    with jax.enable_x64(True):
        # One model, one problem: the [model, problem, state] layout of reach.
        maybe = jnp.asarray(op.pad(~no & ~yes, False)[None, None])
        yes_d = jnp.asarray(op.pad(yes, False)[None, None])
        x0 = jnp.zeros((1, 1, op.n_pad))
        v0 = jnp.ones((1, 1, op.n_pad))
        coo = R.Coo(op.rows[None], op.cols[None], op.vals[None])
        args = (R.batch_operator(coo, op.n_pad), maybe, yes_d)

        def run():
            x, v = R._krylov_grid(*args, x0, v0, 1e-13, 2000)
            lo, up, ok = R._certify_grid(*args, x, v)
            lo, up, k = R._refine_grid(*args, lo, up, 1e-6, 100_000)
            return up.block_until_ready()

        run()
        t, _ = timed(run, repeat)
    return t


def storm_files_check(dtmc, target, tmp):
    import stormpy

    ext = dict(dtmc.labels)
    ext["unsafe"] = np.flatnonzero(target)
    from mjx_standup.verify.dtmc import Dtmc

    d = Dtmc(dtmc.indptr, dtmc.indices, dtmc.probs, ext, dtmc.init)
    write_tra(f"{tmp}/m.tra", d)
    write_lab(f"{tmp}/m.lab", d)
    model = stormpy.build_model_from_explicit(f"{tmp}/m.tra", f"{tmp}/m.lab")
    prop = stormpy.parse_properties('P=? [F "unsafe"]')[0]
    return np.asarray(stormpy.model_checking(model, prop).get_value_vector())


def storm_repair_loop(model, w, target, sweeps, tmp, delta=0.2):
    """The reference's loop: Storm via files for x, greedy δ shift in NumPy."""
    w = w.copy()
    cs = model.choice_state
    support = np.bincount(cs[w > 0], minlength=model.n_states)
    trace = []
    for _ in range(sweeps):
        x = storm_files_check(model.dtmc(w), target, tmp)
        trace.append(float(x[model.init]))
        u = np.bincount(
            model.entry_choice,
            weights=model.entry_prob * x[model.entry_next],
            minlength=model.n_choices,
        )
        u_live = np.where(w > 0, u, np.inf)
        best = np.full(model.n_states, np.inf)
        np.minimum.at(best, cs, u_live)
        idx = np.arange(model.n_choices)
        safe = np.full(model.n_states, model.n_choices)
        cand = idx[(w > 0) & (u_live <= best[cs])]
        np.minimum.at(safe, cs[cand], cand)
        is_safe = idx == safe[cs]
        can = (support[cs] >= 2) & (w > delta) & ~is_safe & (u > best[cs])
        give = np.where(can, delta, 0.0)
        gain = np.bincount(cs, weights=give, minlength=model.n_states)
        w = w - give + np.where(is_safe, gain[cs], 0.0)
    return trace


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--storm-sweeps", type=int, default=5)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--no-storm", action="store_true")
    ap.add_argument(
        "--self-loop",
        type=int,
        default=0,
        help="pipe_model self_loop (1500: ~8K naive VI sweeps)",
    )
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)

    model, w, special = pipe_model(self_loop=args.self_loop)
    dtmc = model.dtmc(w)
    target = model.mask(UNSAFE)
    row = {
        "date": time.strftime("%Y-%m-%d"),
        "machine": f"{platform.node()} {os.cpu_count()} cpus",
        "device": str(jax.devices()[0]),
        "jax": jax.__version__,
        "states": dtmc.n_states,
        "transitions": dtmc.n_transitions,
        "choices": model.n_choices,
        "self_loop": args.self_loop,
    }
    t0 = time.perf_counter()
    reach(dtmc, target)
    row["reach_first_s"] = time.perf_counter() - t0
    row["reach_s"], res = timed(lambda: reach(dtmc, target)[0], args.repeat)
    row.update(reach_value=res.at(0), reach_bound=res.bound, reach_method=res.method)
    row["reach_device_s"] = device_solve_time(dtmc, target, args.repeat)
    for method in ("direct", "interval"):
        reach(dtmc, target, method=method)
        row[f"reach_{method}_s"], r = timed(
            lambda m=method: reach(dtmc, target, method=m)[0], 1
        )
        row[f"reach_{method}_bound"] = r.bound

    t0 = time.perf_counter()
    rep = repair(model, w)
    row["repair_first_s"] = time.perf_counter() - t0
    row["repair_s"], rep = timed(lambda: repair(model, w), 2)
    row.update(
        repair_sweeps=rep.sweeps,
        repair_before=rep.before,
        repair_after=rep.after,
        repair_reason=rep.reason,
    )
    if not args.no_storm:
        import stormpy

        from mjx_standup.verify.storm import to_storm

        ext = {"unsafe": np.flatnonzero(target)}
        t0 = time.perf_counter()
        sm = to_storm(dtmc, ext)
        row["storm_build_s"] = time.perf_counter() - t0
        prop = stormpy.parse_properties('P=? [F "unsafe"]')[0]
        row["storm_check_s"], r = timed(
            lambda: stormpy.model_checking(sm, prop).get_value(dtmc.init), 3
        )
        row["storm_value"] = r
        row["storm_agrees"] = abs(r - res.at(0)) <= res.bound + 2e-6 * r
        with tempfile.TemporaryDirectory() as tmp:
            row["storm_files_s"], _ = timed(
                lambda: storm_files_check(dtmc, target, tmp), 3
            )
            k = min(args.storm_sweeps, max(rep.sweeps, 1))
            t0 = time.perf_counter()
            trace = storm_repair_loop(model, w, target, k, tmp)
            per = (time.perf_counter() - t0) / k
        row["storm_repair_per_sweep_s"] = per
        row["storm_repair_extrapolated_s"] = per * rep.sweeps
        row["storm_repair_first_x"] = trace[0]
        row["reach_speedup_vs_storm_check"] = row["storm_check_s"] / row["reach_s"]
        row["reach_speedup_vs_storm_files"] = row["storm_files_s"] / row["reach_s"]
        row["repair_speedup"] = row["storm_repair_extrapolated_s"] / row["repair_s"]
    print(json.dumps(row, indent=1))
    if args.out:
        with open(args.out, "w") as f:
            json.dump(row, f, indent=1)


if __name__ == "__main__":
    main()

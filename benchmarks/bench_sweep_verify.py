"""Benchmark one sweep iteration's check and repair, from σ and the counts to the
repaired σ: one scenario at a time on the host's model (the CPU default) against
all scenarios batched, their models built on the device (the GPU default; issue
12, item 4: ≤ 1 s per scenario-iteration at paper size).

Per scenario, both paths do what `monitor.loop` does each iteration: build the
learned model of σ and the counts, read P(F goal | fallen | collided | far) and
the total, repair σ (the sweep's schedules in turn: the paper's δ schedule, then
"total"), read again, and write the repaired σ as a dense [S, 730] array. The
models are synthetic pipe-shaped learned models (`benchmarks.pipe_dtmc`); building
one takes ~13 s of Python, so `--distinct` of them are made and the scenarios
cycle through them (each scenario is still checked and repaired on its own).

    python -m benchmarks.bench_sweep_verify --states 54268 --scenarios 27 \
        --one-by-one 1 --out F.json
    python -m benchmarks.bench_sweep_verify --states 3000 --scenarios 4   # a CPU
"""

from __future__ import annotations

import json
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks.bench_repair_many import scenario_arguments, scenario_options
from benchmarks.pipe_dtmc import pipe_counts
from mjx_standup import files
from mjx_standup.learn import counts as M
from mjx_standup.learn.run import ACTIONS
from mjx_standup.monitor.loop import readings_many
from mjx_standup.verify import reach as R
from mjx_standup.verify.device import device_model
from mjx_standup.verify.dtmc import build_choice_model
from mjx_standup.verify.reach import LAYOUTS
from mjx_standup.verify.repair import repair, repair_many

PRECISION = 1e-6
PARTS: list[dict] = []  # each batched run's parts: models, readings, repairs


def _table(counts):
    s, a, s2, n = counts
    cap = 1 << int(np.ceil(np.log2(2 * len(s) + 1024)))
    return M.add(M.Counts.empty(cap), s, a, s2, np.asarray(n, np.float32))


def one_by_one(scenarios, options):
    """The host's model, then the device's repair, a scenario at a time."""
    out = []
    for (policy, table, special), o in zip(scenarios, options):
        model, w = build_choice_model(policy, table.arrays(), special,
                                      actions=ACTIONS)  # fmt: skip
        before = readings_many([model], [w], [PRECISION])[0]
        rep = repair(model, w, **o)
        after = readings_many([model], [rep.weights], [PRECISION])[0]
        out.append((before[0], after[0], rep, model.dense_policy(rep.weights, 730)))
    return out


def batched(scenarios, options, layout="ell"):
    """Every scenario's model built on the device; readings, repairs and
    readings as batched programs, their mat-vecs in `layout`. Its parts' times
    go to PARTS."""
    t_build = time.perf_counter()
    with jax.enable_x64(True):
        models = [
            device_model(
                jnp.asarray(policy),
                t.key_sa,
                t.key_next,
                t.n,
                t.size,
                special,
                n_actions=ACTIONS.n,
                reset=ACTIONS.reset,
            )
            for policy, t, special in scenarios
        ]
    precisions = [PRECISION] * len(models)
    t = [time.perf_counter()]
    STAGES.clear()
    before = readings_many(models, [m.w for m in models], precisions, layout)
    t.append(time.perf_counter())
    stages_before = dict(STAGES)
    reps = repair_many(models, [m.w for m in models], options=options, layout=layout)
    t.append(time.perf_counter())
    after = readings_many(models, [r.weights for r in reps], precisions, layout)
    t.append(time.perf_counter())
    parts = dict(
        models_s=t[0] - t_build,
        readings_before_s=t[1] - t[0],
        repairs_s=t[2] - t[1],
        readings_after_s=t[3] - t[2],
    )
    if stages_before:
        parts["stages_before"] = stages_before
        parts["stages_after"] = {
            k: v - stages_before.get(k, 0) for k, v in STAGES.items()
        }
    PARTS.append(parts)
    return [
        (b[0], a[0], r, m.dense_policy(r.weights, 730))
        for b, a, r, m in zip(before, after, reps, models)
    ]


STAGES: dict[str, float] = {}  # --stages: seconds per verify stage, this run


def time_stages() -> None:
    """Wrap the readings' device stages (graph precomputation, layout, the
    interval, Krylov and certificate grids, the host's direct solve) so that
    each run's PARTS say where the readings' time went (each stage synchronised:
    a little slower than without)."""
    from mjx_standup.verify import device as D
    from mjx_standup.verify import reach as R

    def wrap(name, f):
        def timed(*a, **k):
            t = time.perf_counter()
            out = jax.block_until_ready(f(*a, **k))
            STAGES[name] = STAGES.get(name, 0.0) + time.perf_counter() - t
            return out

        return timed

    for mod, name in [(R, "_refine_grid"), (R, "_krylov_grid"), (R, "_certify_grid"),
                      (D, "_prob01_grid"), (D, "_direct_candidate"),
                      (D, "batch_operator")]:  # fmt: skip
        setattr(mod, name, wrap(name.strip("_"), getattr(mod, name)))


def _same(x, y) -> bool:
    (b1, a1, r1, p1), (b2, a2, r2, p2) = x, y
    close = all(abs(b1[k] - b2[k]) <= 2e-6 and abs(a1[k] - a2[k]) <= 2e-6 for k in b1)
    return (
        close
        and r1.reason == r2.reason
        and r1.sweeps == r2.sweeps
        and np.allclose(p1, p2, atol=1e-9)
    )


def main(argv=None):
    ap = scenario_arguments(__doc__.splitlines()[0])
    ap.add_argument("--distinct", type=int, default=3)
    ap.add_argument(
        "--layout",
        nargs="+",
        choices=LAYOUTS,
        default=["ell"],
        help="the batched path's mat-vec layouts, each timed (first and warm)",
    )
    ap.add_argument(
        "--stages", action="store_true", help="time the readings' stages (PARTS)"
    )
    ap.add_argument(
        "--spill-cost",
        type=float,
        nargs="+",
        default=[],
        help="also run the ELL layout with verify.reach.SPILL_COST set to each "
        "(the width it picks: each variant's `ell_shape` in the JSON)",
    )
    args = ap.parse_args(argv)
    if args.stages:
        time_stages()
    t0 = time.perf_counter()
    distinct = []
    for g in range(min(args.distinct, args.scenarios)):
        policy, counts, special = pipe_counts(
            args.states, seed=g, self_loop=args.self_loop
        )
        distinct.append((policy, _table(counts), special))
    scenarios = [distinct[g % len(distinct)] for g in range(args.scenarios)]
    options = scenario_options(args.scenarios, args.bound)
    build_s = time.perf_counter() - t0
    print(f"{len(distinct)} learned runs of {args.states} states made in "
          f"{build_s:.1f} s", flush=True)  # fmt: skip
    k = args.scenarios if args.one_by_one is None else args.one_by_one
    # The first layout's times are the row's `batched_*` (the target's number);
    # each other layout's are `batched_<layout>_*` and each spill cost's
    # `batched_c<cost>_*` (the ELL layout), their results compared. A run:
    # (name, first or warm, layout, SPILL_COST; None for the one by one).
    spill_cost = R.SPILL_COST
    variants = [("batched", args.layout[0], spill_cost)]
    variants += [(f"batched_{lay}", lay, spill_cost) for lay in args.layout[1:]]
    variants += [(f"batched_c{c:g}", "ell", c) for c in args.spill_cost]
    runs = [(v[0], call, *v[1:]) for v in variants for call in ("first", "warm")]
    if k:
        runs += [("one_by_one", call, None, None) for call in ("first", "warm")]
    times, results = {}, {}
    row = dict(
        date=time.strftime("%Y-%m-%d"),
        machine=platform.node(),
        device=str(jax.devices()[0]),
        jax=jax.__version__,
        command="python -m benchmarks.bench_sweep_verify " + " ".join(argv or []),
        states=args.states,
        scenarios=args.scenarios,
        distinct=len(distinct),
        one_by_one=k,
        make_s=build_s,
        target_per_scenario_s=1.0,
        layouts=args.layout,
        spill_cost=spill_cost,
        spill_costs=args.spill_cost,
        ell_shape=_shapes(scenarios, [spill_cost, *args.spill_cost]),
    )
    # Batched first (the number the target is about), then the host's one by
    # one; the JSON is rewritten after each run, so a call cut short keeps what
    # it measured.
    for name, call, layout, cost in runs:
        t = time.perf_counter()
        if layout is None:
            results[name] = one_by_one(scenarios[:k], options[:k])
        else:
            R.SPILL_COST = cost
            results[name] = batched(scenarios, options, layout)
            R.SPILL_COST = spill_cost
        times[f"{name}_{call}_s"] = time.perf_counter() - t
        print(f"{name} {call}: {times[f'{name}_{call}_s']:.2f} s", flush=True)
        row.update(_summary(results, times, args.scenarios, k))
        if args.out:
            files.write_text(args.out, json.dumps(row, indent=1))
    print(json.dumps(row))


def _shapes(scenarios, costs) -> dict:
    """The (width, spill) `ell_shape` picks for the scenarios' entries (their
    rows' lengths from the host's model) at each spill cost."""
    lengths = []
    for policy, table, special in scenarios[:3]:
        m, _ = build_choice_model(policy, table.arrays(), special, actions=ACTIONS)
        lengths.append(
            np.bincount(m.choice_state[m.entry_choice], minlength=m.n_states)
        )
    n_pad = R._bucket(max(x.size for x in lengths) + 1)
    out = {}
    for c in costs:
        R.SPILL_COST, keep = c, R.SPILL_COST
        out[f"{c:g}"] = R.ell_shape(lengths, n_pad)
        R.SPILL_COST = keep
    return out


def _summary(results, times, scenarios, k) -> dict:
    """The row's results and times so far (batched always ran first)."""
    batch = results["batched"]
    same = [_same(a, b) for a, b in zip(results.get("one_by_one", []), batch)]

    def per(key, n):  # seconds per scenario of a run, None where it did not run
        return times[key] / n if key in times else None

    others = {
        f"same_results_{name.split('_', 1)[1]}": all(
            _same(a, b) for a, b in zip(res, batch)
        )
        for name, res in results.items()
        if name.startswith("batched_")
    }
    per_layout = {
        f"per_scenario_{key}": per(key, scenarios)
        for key in times
        if key.startswith("batched_") and key.count("_") == 3
    }
    return dict(
        **others,
        **per_layout,
        parts=PARTS,
        work=[r[2].work for r in batch],
        sweeps=[r[2].sweeps for r in batch],
        reasons=[r[2].reason for r in batch],
        total_before=[r[0]["total"] for r in batch],
        total_after=[r[1]["total"] for r in batch],
        same_results=all(same) if same else None,  # None: none compared
        **times,
        per_scenario_batched_first_s=per("batched_first_s", scenarios),
        per_scenario_batched_warm_s=per("batched_warm_s", scenarios),
        per_scenario_one_by_one_warm_s=per("one_by_one_warm_s", k),
    )


if __name__ == "__main__":
    import sys

    main(sys.argv[1:])

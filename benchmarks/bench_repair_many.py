"""Benchmark the sweep's repairs: one by one (`repair`) against one batched device
program (`repair_many`), on synthetic pipe-shaped learned models (one run, one
machine, both in the same process).

Each scenario is its own model (another seed of `benchmarks.pipe_dtmc`), repaired
with the sweep's schedules in turn (the paper's δ schedule, then "total"), λ =
0.001. Reports first calls (compilation included) and warm calls of both, and
whether every batched result equals its one-by-one result.

    python -m benchmarks.bench_repair_many --states 54268 --scenarios 9 \
        --one-by-one 2 --out F.json
    python -m benchmarks.bench_repair_many --states 3000 --scenarios 4   # a CPU
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import jax
import numpy as np

from benchmarks.pipe_dtmc import pipe_model
from mjx_standup.verify.repair import repair, repair_many

SCHEDULES = ({"mode": "delta"}, {"mode": "total"})


def scenario_arguments(description: str) -> argparse.ArgumentParser:
    """The options of the sweep-verification benchmarks: model size, scenarios,
    self-loops, λ, how many run one by one, the JSON file."""
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("--states", type=int, default=54_268)
    ap.add_argument("--scenarios", type=int, default=9)
    ap.add_argument("--self-loop", type=int, default=20, dest="self_loop")
    ap.add_argument("--bound", type=float, default=1e-3)
    ap.add_argument(
        "--one-by-one",
        type=int,
        dest="one_by_one",
        help="run only the first N scenarios one by one (default: all), once to "
        "compile and once warm; their results are compared with the batch's",
    )
    ap.add_argument("--out")
    return ap


def scenario_options(n: int, bound: float) -> list[dict]:
    """`repair` options of n scenarios: the sweep's schedules in turn, λ."""
    return [dict(SCHEDULES[g % len(SCHEDULES)], bound=bound) for g in range(n)]


def main(argv=None):
    args = scenario_arguments(__doc__.splitlines()[0]).parse_args(argv)
    t0 = time.perf_counter()
    built = [
        pipe_model(args.states, seed=g, self_loop=args.self_loop)[:2]
        for g in range(args.scenarios)
    ]
    models, weights = [b[0] for b in built], [b[1] for b in built]
    options = scenario_options(args.scenarios, args.bound)
    build_s = time.perf_counter() - t0
    print(f"{args.scenarios} models of {models[0].n_states} states built in "
          f"{build_s:.1f} s", flush=True)  # fmt: skip

    k = args.scenarios if args.one_by_one is None else args.one_by_one

    def one_by_one():
        return [
            repair(m, w, **o) for m, w, o in list(zip(models, weights, options))[:k]
        ]

    def batched():
        return repair_many(models, weights, options=options)

    times = {}
    for name, fn in (("one_by_one", one_by_one), ("batched", batched)):
        for call in ("first", "warm"):
            t = time.perf_counter()
            out = fn()
            times[f"{name}_{call}_s"] = time.perf_counter() - t
            print(f"{name} {call}: {times[f'{name}_{call}_s']:.2f} s", flush=True)
        times[name] = out
    alone, batch = times.pop("one_by_one"), times.pop("batched")
    same = all(
        a.reason == b.reason
        and a.sweeps == b.sweeps
        and np.allclose(a.weights, b.weights, atol=1e-12)
        and np.allclose(a.trace, b.trace, atol=1e-12)
        for a, b in zip(alone, batch)
    )
    row = dict(
        date=time.strftime("%Y-%m-%d"),
        machine=platform.node(),
        device=str(jax.devices()[0]),
        jax=jax.__version__,
        states=models[0].n_states,
        choices=models[0].n_choices,
        scenarios=args.scenarios,
        one_by_one=k,
        sweeps=[b.sweeps for b in batch],
        reasons=[b.reason for b in batch],
        same_results=bool(same) if k else None,  # None: none compared
        build_s=build_s,
        **times,
        per_scenario_batched_warm_s=times["batched_warm_s"] / args.scenarios,
        per_scenario_one_by_one_warm_s=times["one_by_one_warm_s"] / max(k, 1),
    )
    print(json.dumps(row))
    if args.out:
        with open(args.out, "w") as f:
            json.dump(row, f, indent=1)


if __name__ == "__main__":
    main()

"""Benchmark learn/: pipe generation time and Q-learning episodes/s, one run.

Pipe: `--prefixes` prefixes × `--actions` actions (the first N non-null ids, or all
728) × `--repetitions`, timed end to end with compile reported apart (a second,
warm call). Q-learning: `--batches` batches of B robots for each B in `--batch`, on each
backend of `--backends` (mjx, mujoco),
on the pipe just built, warm (the first batch of each B, which compiles, is timed
apart). Targets (learn issue): paper-scale pipe ≤ 60 s and ≥ 100K episodes in
≤ 5 min on one H100.

    python -m benchmarks.bench_learn --prefixes 14 --actions 728 --repetitions 10 \\
        --batch 1024,4096 --batches 5 --out bench_learn.json
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks import run_header
from mjx_standup.learn import counts as M
from mjx_standup.learn import loop, pipe
from mjx_standup.sim import constants as C
from mjx_standup.sim.cpu_batch import make_env


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--prefixes", type=int, default=2)
    ap.add_argument("--actions", type=int, default=8, help="how many (728 = all)")
    ap.add_argument("--repetitions", type=int, default=2)
    ap.add_argument("--chunk", type=int, default=8192)
    ap.add_argument("--batch", default="8,32")
    ap.add_argument("--batches", type=int, default=3)
    ap.add_argument("--max-steps", type=int, default=30, dest="max_steps")
    ap.add_argument("--out")
    ap.add_argument("--dtype", choices=["float64", "float32"], default="float64")
    ap.add_argument("--backends", default="mjx", help="mjx, mujoco or both")
    args = ap.parse_args(argv)
    from mjx_standup import set_dtype

    set_dtype(args.dtype)
    ids = np.arange(C.N_INCREMENT_ACTIONS)
    ids = ids[ids != C.NULL_ACTION][: args.actions]
    out = []
    for backend in args.backends.split(","):
        out.append(run(args, ids, make_env(backend)))
    if args.out:
        with open(args.out, "w") as f:
            json.dump(out, f, indent=1)


def run(args, ids, env):
    cfg = pipe.PipeConfig(
        prefixes=args.prefixes,
        actions=tuple(int(a) for a in ids),
        repetitions=args.repetitions,
        chunk=args.chunk,
    )
    row = run_header(
        backend=env.backend,
        pipe=dict(prefixes=cfg.prefixes, actions=len(ids), repetitions=cfg.repetitions),
    )
    first = pipe.generate(cfg, env)
    warm = pipe.generate(cfg, env)
    row.update(
        pipe_first_s=first.seconds,
        pipe_s=warm.seconds,
        pipe_rollouts=warm.samples,
        pipe_states=warm.n_states,
    )
    print(json.dumps(row), flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "states.npz")
        pipe.save(warm, path)
        table, grid, _ = pipe.load(path)
    row["learn"] = []
    for b in (int(x) for x in args.batch.split(",")):
        lc = loop.LearnConfig(
            episodes=b * args.batches,
            batch=b,
            max_steps=args.max_steps,
            counts_capacity=1 << 22,
        )
        q = jnp.full((int(table.n), C.N_ACTIONS), 10.0, jnp.float32)
        counts = M.Counts.start(lc.counts_capacity)  # as `learn` does
        key = jax.random.PRNGKey(0)
        t0 = time.perf_counter()
        q, counts, *_ = loop.learn_batch(env, lc, key, q, counts, table, grid, 0)
        jax.block_until_ready(q)
        compile_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        for i in range(args.batches):
            q, counts, summary, *_ = loop.learn_batch(
                env, lc, jax.random.fold_in(key, i + 1), q, counts, table, grid, i + 1
            )
        jax.block_until_ready(q)
        seconds = time.perf_counter() - t0
        r = dict(
            batch=b,
            first_batch_s=compile_s,
            episodes_per_s=b * args.batches / seconds,
            seconds=seconds,
            last_outcomes=summary["outcomes"],
        )
        row["learn"].append(r)
        print(json.dumps(dict(backend=env.backend, **r)), flush=True)
    return row


if __name__ == "__main__":
    main()

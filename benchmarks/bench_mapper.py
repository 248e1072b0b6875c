"""The state mapping of one action step, two ways, on a run's pipe: `map_states` (the
blocked distance search of the device programs) against `mapper.HostMapper` (the
k-d tree the MuJoCo C rollouts use), on the default JAX device, for each batch
size; both give the same ids (checked on every row here, tested in
tests/test_learn_core.py).

Observations are stored states with Gaussian noise (σ = `--noise` in the grid's
units of the raw vector), a stand-in for a batch of robots near the pipe. Each
time is the median of `--repeat` calls after one untimed call (its compile). One
JSON on stdout (and in `--out`).

    python -m benchmarks.bench_mapper --run runs/gpu/learn --batch 256,1638,2048
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks import run_header


def _ints(text: str) -> list[int]:
    return [int(x) for x in text.split(",") if x.strip()]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", required=True, help="a run directory with states.npz")
    ap.add_argument("--batch", type=_ints, default=[256, 1638, 2048])
    ap.add_argument("--noise", type=float, default=0.02)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--dtype", choices=["float64", "float32"], default="float32")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out")
    args = ap.parse_args(argv)

    from mjx_standup import files, set_dtype
    from mjx_standup.learn import mapper, pipe

    set_dtype(args.dtype)
    table, grid, _ = pipe.load(os.path.join(args.run, "states.npz"))
    n = int(table.n)
    stored = np.asarray(table.vectors)[:n]
    rng = np.random.default_rng(args.seed)
    host = mapper.HostMapper()

    def median_s(fn) -> float:
        jax.block_until_ready(fn())
        times = []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            jax.block_until_ready(fn())
            times.append(time.perf_counter() - t0)
        return statistics.median(times)

    rows = []
    for b in args.batch:
        raw = stored[rng.integers(0, n, b)]
        raw = (raw + rng.normal(0, args.noise, raw.shape)).astype(np.float32)
        outcome = np.zeros(b, np.int32)
        raw_d, out_d = jnp.asarray(raw), jnp.asarray(outcome)
        want = np.asarray(mapper.map_states(table, grid, raw_d, out_d))
        got = np.asarray(host(table, grid, raw, outcome))
        row = dict(
            robots=b,
            map_states_ms=1e3
            * median_s(lambda r=raw_d, o=out_d: mapper.map_states(table, grid, r, o)),
            host_mapper_ms=1e3
            * median_s(lambda r=raw, o=outcome: host(table, grid, r, o)),
            same_ids=bool((want == got).all()),
            far_share=float((want == int(table.far)).mean()),
        )
        row["speedup"] = row["map_states_ms"] / row["host_mapper_ms"]
        rows.append(row)
        print(json.dumps(row), flush=True)
    out = run_header(dtype=args.dtype, states=n, rows=rows)
    if args.out:
        files.write_json(args.out, out)
    return 0 if all(r["same_ids"] for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())

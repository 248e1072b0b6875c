"""The `--backend hybrid` halves against their robots and MuJoCo C's threads, in one
process (issue 12: why the C half of a batch does not shrink with its robots).

On a learning run's pipe (RUN/states.npz; its physics step), MJX plays a fixed
number of robots (`--mjx-robots`, one compile) while MuJoCo C plays each of
`--c-robots` over each of `--threads`, both at once as `learn` does
(`learn.loop.play_batch` on a `HybridEnv`), `--repeat` batches each; then the same
C robots alone (share 0: no MJX beside them, the C half's JAX steps on the
default device) as the peer. Each new shape's first batch (its programs'
compiles) is played once untimed. Q is the warm start's (`learn.loop.warm_start`,
the preset's: 50 scripted trajectories on MuJoCo C for the paper's), ε the preset's
initial one.
Each row: both halves' seconds (`split`), the batch's, and the C half's
milliseconds a robot. One JSON line per row on stdout, all rows so far in `--out`
(rewritten after each).

    python -m benchmarks.bench_hybrid --run runs/gpu/learn --preset paper \\
        --mjx-robots 2458 --c-robots 1229,1638,2048 --threads 16,12 --out h.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time

import jax

from benchmarks import run_header


def _ints(text: str) -> list[int]:
    return [int(x) for x in text.split(",") if x.strip()]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", required=True, help="a run directory with states.npz")
    ap.add_argument("--preset", default="paper")
    ap.add_argument("--mjx-robots", type=int, default=2458, dest="mjx_robots")
    ap.add_argument("--c-robots", type=_ints, default=[1229, 1638, 2048],
                    dest="c_robots")  # fmt: skip
    ap.add_argument("--threads", type=_ints, default=[os.cpu_count() or 1])
    ap.add_argument("--repeat", type=int, default=1, help="batches per row")
    ap.add_argument("--no-alone", action="store_true", help="skip the C-alone rows")
    ap.add_argument("--dtype", choices=["float64", "float32"], default="float32")
    ap.add_argument("--out")
    args = ap.parse_args(argv)

    from mjx_standup import files, presets, set_dtype
    from mjx_standup.learn import loop, pipe, qlearn
    from mjx_standup.sim.cpu_batch import CpuEnv, HybridEnv
    from mjx_standup.sim.env import StandupEnv

    set_dtype(args.dtype)
    meta = files.load_json(os.path.join(args.run, "config.json"))
    timestep = meta.get("timestep")
    table, grid, _ = pipe.load(os.path.join(args.run, "states.npz"))
    base = presets.get(args.preset).learn
    mjx_env = StandupEnv(timestep=timestep)
    m = args.mjx_robots
    head = run_header(
        dtype=args.dtype,
        timestep=timestep,
        states=int(table.n),
        mjx_robots=m,
    )
    print(json.dumps(head), flush=True)

    def hybrid(c: int, threads: int, share=None) -> tuple[HybridEnv, object]:
        cpu = CpuEnv(threads=threads, timestep=timestep)
        env = HybridEnv(mjx_env, cpu, m / (m + c) if share is None else share)
        return env, dataclasses.replace(base, batch=m + c if share is None else c)

    key = jax.random.PRNGKey(0)
    env, cfg = hybrid(args.c_robots[0], args.threads[0])
    t0 = time.perf_counter()
    q, _ = loop.warm_start(env, cfg, qlearn.init(int(table.n)), table, grid, key)
    jax.block_until_ready(q)
    head["warm_start_s"] = time.perf_counter() - t0  # compiles included
    print(json.dumps(dict(warm_start_s=head["warm_start_s"])), flush=True)
    eps = float(base.epsilon)
    rows = []
    plan = [(t, c, None) for t in args.threads for c in args.c_robots]
    if not args.no_alone:
        plan += [(t, c, 0.0) for t in args.threads for c in args.c_robots]
    compiled = set()
    for threads, c, share in plan:
        env, cfg = hybrid(c, threads, share)
        if (c, share) not in compiled:  # a new shape: its programs compile first
            t0 = time.perf_counter()
            jax.block_until_ready(loop.play_batch(env, cfg, key, q, eps, table, grid))
            compiled.add((c, share))
            print(json.dumps(dict(c_robots=c, share=share,
                                  first_batch_s=time.perf_counter() - t0)),
                  flush=True)  # fmt: skip
        for r in range(args.repeat):
            t0 = time.perf_counter()
            rec = loop.play_batch(env, cfg, jax.random.fold_in(key, r + 1), q, eps,
                                  table, grid)  # fmt: skip
            jax.block_until_ready(rec)
            seconds = time.perf_counter() - t0
            split = dict(env.last_split)
            row = dict(
                threads=threads,
                c_robots=c,
                mode="c alone" if share == 0.0 else "hybrid",
                repeat=r,
                seconds=seconds,
                episodes_per_s=cfg.batch / seconds,
                split=split,
                c_ms_per_robot=1e3 * split["mujoco_s"] / c,
                outcomes=loop.episode_summary(rec)["outcomes"],
            )
            rows.append(row)
            print(json.dumps(row), flush=True)
            if args.out:  # after every row: a call cut short keeps the rows so far
                files.write_json(args.out, dict(head, rows=rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

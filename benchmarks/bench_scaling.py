"""Weak and strong scaling of sharded rollouts over the devices of one host.

For every device count n in `--devices` (each ≤ the devices present), robots play
the scripted stand-up through `shard.robot_program(vmap(env.step))`, i.e. the
program the pipe uses: strong scaling keeps the batch at `--batch`, weak scaling
uses `--batch` robots per device. Reported: physics steps/s (periods each robot
needed × substeps / wall time, warm) and the efficiency against one device,
throughput(n) / (n × throughput(1)), for both (ideal: 1). With `--run RUN` (a
learned run), Q-learning episodes/s of `loop.play_batch` are measured the same way.

    python -m benchmarks.bench_scaling --devices 1,2,4,8 --batch 4096 --out F.json

On a CPU, `XLA_FLAGS=--xla_force_host_platform_device_count=4` makes 4 devices of
the same cores: useful to run the script, meaningless as a speed-up.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np

from mjx_standup import shard
from mjx_standup.sim.scripted import SCRIPTED


def rollout(env, batch: int) -> dict:
    from mjx_standup.sim.env import EnvParams, per_robot

    reset = shard.robot_program(jax.vmap(env.reset))
    step = shard.robot_program(jax.vmap(env.step))
    keys = jax.random.split(jax.random.PRNGKey(0), batch)
    params = shard.put_batch(per_robot(EnvParams.default(), batch))
    keys = shard.put_batch(keys)
    acts = [shard.put_batch(jnp.full(batch, a, jnp.int32)) for a in SCRIPTED]
    t0 = time.perf_counter()
    state = step(reset(keys, params), acts[0], params)
    jax.block_until_ready(state)
    compile_s = time.perf_counter() - t0
    state = reset(keys, params)
    jax.block_until_ready(state)
    useful = 0
    t0 = time.perf_counter()
    for a in acts:
        state = step(state, a, params)
        useful += int(shard.to_host(state.periods).sum()) * env.substeps
    seconds = time.perf_counter() - t0
    return dict(compile_s=compile_s, seconds=seconds, physics_steps_s=useful / seconds)


def learning(env, run: str, batch: int, batches: int) -> dict:
    from mjx_standup.learn import loop, pipe

    table, grid, _ = pipe.load(os.path.join(run, "states.npz"))
    q = jnp.asarray(np.load(os.path.join(run, "q.npy")))
    cfg = dataclasses.replace(loop.LearnConfig(), batch=batch, max_steps=30)
    key = jax.random.PRNGKey(1)
    t0 = time.perf_counter()
    jax.block_until_ready(loop.play_batch(env, cfg, key, q, 0.1, table, grid))
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    for i in range(batches):
        k = jax.random.fold_in(key, i + 1)
        jax.block_until_ready(loop.play_batch(env, cfg, k, q, 0.1, table, grid))
    seconds = time.perf_counter() - t0
    return dict(
        compile_s=compile_s, seconds=seconds, episodes_s=batch * batches / seconds
    )


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--devices", default="1,2,4,8", help="device counts")
    ap.add_argument("--batch", type=int, default=4096)
    ap.add_argument("--run", help="a learned run: also time Q-learning episodes")
    ap.add_argument("--batches", type=int, default=3)
    ap.add_argument("--out")
    ap.add_argument("--dtype", choices=["float64", "float32"], default="float64")
    args = ap.parse_args(argv)
    from mjx_standup import set_dtype
    from mjx_standup.sim.env import StandupEnv

    set_dtype(args.dtype)
    have = len(jax.devices())
    counts = [n for n in (int(x) for x in args.devices.split(",")) if n <= have]
    if not counts or counts[0] != 1:
        raise SystemExit(f"bench_scaling: --devices must start at 1 (have {have})")
    env = StandupEnv()
    info = dict(
        date=time.strftime("%Y-%m-%d"),
        machine=f"{platform.node()} {os.cpu_count()} cpus",
        devices=[str(d) for d in jax.devices()],
        jax=jax.__version__,
        dtype=args.dtype,
        batch=args.batch,
    )
    rows = []
    for n in counts:
        shard.set_devices(n)
        for mode, b in (("strong", args.batch), ("weak", args.batch * n)):
            if n == 1 and mode == "weak":
                continue
            row = dict(devices=n, mode=mode, batch=b, **rollout(env, b))
            if args.run:
                row["learn"] = learning(env, args.run, b, args.batches)
            rows.append(row)
            print(json.dumps(row), flush=True)
    base = rows[0]
    for row in rows:
        n = row["devices"]
        ratio = row["physics_steps_s"] / base["physics_steps_s"]
        row["efficiency"] = ratio / n
        if args.run:
            row["learn"]["efficiency"] = (
                row["learn"]["episodes_s"] / base["learn"]["episodes_s"] / n
            )
    print(json.dumps([(r["devices"], r["mode"], r["efficiency"]) for r in rows]))
    if args.out:
        with open(args.out, "w") as f:
            json.dump(dict(info, rows=rows), f, indent=1)


if __name__ == "__main__":
    main()

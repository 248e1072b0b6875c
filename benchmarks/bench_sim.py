"""Benchmark batched stand-up rollouts: MJX (jit + vmap) against MuJoCo C
(`sim.cpu_batch.CpuBatch` on all cores), same model, same action execution
(sim/motion.py), same machine.

Each robot plays the scripted sequence from the supine start; an action moves the
servo setpoints and simulates 50 ms control periods until the robot has settled
(at most 20). Reported per batch size:
- action steps/s: robots x actions / wall time;
- physics steps/s: useful mj_steps (periods each robot needed x substeps) / time;
  MJX also computes steps for robots that have already settled (a vmapped
  while_loop runs until the slowest robot settles): `mjx_computed_steps_s`.

    python -m benchmarks.bench_sim --batch 1,16,128 [--backends mjx,mujoco] [--out F]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjx_standup.sim.scripted import SCRIPTED


def bench_mjx(batch: int, actions):
    from mjx_standup.sim.env import EnvParams, StandupEnv

    env = StandupEnv()
    params = EnvParams.default()
    reset = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))
    step = jax.jit(jax.vmap(env.step, in_axes=(0, 0, None)))
    keys = jax.random.split(jax.random.PRNGKey(0), batch)
    acts = [jnp.full(batch, a, jnp.int32) for a in actions]
    t0 = time.perf_counter()
    state = reset(keys, params)
    state = step(state, acts[0], params)
    jax.block_until_ready(state)
    compile_s = time.perf_counter() - t0
    state = reset(keys, params)
    jax.block_until_ready(state)
    useful = computed = 0
    t0 = time.perf_counter()
    for a in acts:
        state = step(state, a, params)
        periods = np.asarray(state.periods)  # syncs: the next action needs it anyway
        useful += int(periods.sum()) * env.substeps
        computed += int(periods.max()) * env.substeps * batch
    seconds = time.perf_counter() - t0
    return dict(
        compile_s=compile_s,
        seconds=seconds,
        useful=useful,
        computed=computed,
        height=float(np.asarray(state.data.qpos[:, 2]).mean()),
    )


def bench_mujoco(batch: int, actions, nthread: int):
    """The MuJoCo C backend (`sim.cpu_batch.CpuBatch`: mujoco.batch threads, only
    the robots still settling step), same execution as MJX."""
    from mjx_standup.sim.cpu_batch import CpuBatch

    sim = CpuBatch(batch, threads=nthread)
    useful = 0
    t0 = time.perf_counter()
    for a in actions:
        sim.step(np.full(batch, a))
        useful += int(sim.periods.sum()) * sim.substeps
    seconds = time.perf_counter() - t0
    return dict(seconds=seconds, useful=useful, height=float(sim.qpos[:, 2].mean()))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", default="1,16,128")
    ap.add_argument("--backends", default="mjx,mujoco")
    ap.add_argument("--threads", type=int, default=os.cpu_count())
    ap.add_argument("--out")
    ap.add_argument("--dtype", choices=["float64", "float32"], default="float64")
    args = ap.parse_args(argv)
    from mjx_standup import set_dtype

    set_dtype(args.dtype)
    actions = list(SCRIPTED)
    rows = []
    info = dict(
        date=time.strftime("%Y-%m-%d"),
        machine=platform.node(),
        cpus=os.cpu_count(),
        device=str(jax.devices()[0]),
        jax=jax.__version__,
        mujoco=mujoco.__version__,
        actions=len(actions),
        dtype=args.dtype,
    )
    for b in (int(x) for x in args.batch.split(",")):
        row = dict(batch=b)
        if "mjx" in args.backends:
            r = bench_mjx(b, actions)
            row.update(
                mjx_compile_s=r["compile_s"],
                mjx_s=r["seconds"],
                mjx_action_steps_s=b * len(actions) / r["seconds"],
                mjx_physics_steps_s=r["useful"] / r["seconds"],
                mjx_computed_steps_s=r["computed"] / r["seconds"],
                mjx_height=r["height"],
            )
        if "mujoco" in args.backends:
            r = bench_mujoco(b, actions, args.threads)
            row.update(
                c_s=r["seconds"],
                c_action_steps_s=b * len(actions) / r["seconds"],
                c_physics_steps_s=r["useful"] / r["seconds"],
                c_height=r["height"],
            )
        if "mjx_s" in row and "c_s" in row:
            row["mjx_over_c"] = row["mjx_physics_steps_s"] / row["c_physics_steps_s"]
        rows.append(row)
        print(json.dumps(row), flush=True)
    if args.out:
        with open(args.out, "w") as f:
            json.dump(dict(info, rows=rows), f, indent=1)


if __name__ == "__main__":
    main()

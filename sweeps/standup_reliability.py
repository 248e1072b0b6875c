"""How often the scripted stand-up reaches the goal under small perturbations.

Each robot starts from the supine pose with uniform initial joint noise of ±NOISE°
and a sliding friction scaled by a factor drawn from [1 − F, 1 + F] (the sim issue:
±2°, ±20 %), then plays `sim/scripted.py`. Reported per backend: the goal rate, the
outcome counts and at which step the failures happened. MuJoCo C runs one robot per
process; MJX runs all robots in one jitted batch.

    python -m sweeps.standup_reliability --robots 64 [--backends mujoco,mjx]
        [--noise 2] [--friction 0.2] [--seed 0] [--out reliability.json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import multiprocessing as mp
import time
from collections import Counter

import numpy as np

from mjx_standup.sim import task
from mjx_standup.sim.scripted import SCRIPTED


def _one_c(job):
    from mjx_standup.sim.cpu import CpuStandup

    seed, noise, friction = job
    env = CpuStandup(joint_noise=noise, friction=friction, seed=seed)
    for t, a in enumerate(SCRIPTED):
        out = env.step(a)
        if out != task.RUNNING:
            return out, t + 1
    return out, len(SCRIPTED)


def _cpu_only():
    # The MuJoCo C workers import JAX (fault parameters are JAX arrays): on a GPU
    # machine each would otherwise preallocate most of the GPU's memory (16 of
    # them ran out on an H100). They need no accelerator.
    import jax

    jax.config.update("jax_platforms", "cpu")  # before any backend starts


def run_c(seeds, noise, frictions, processes):
    ctx = mp.get_context("spawn")  # JAX is multithreaded: never fork it
    with ctx.Pool(processes, initializer=_cpu_only) as pool:
        res = pool.map(
            _one_c, [(int(s), noise, float(f)) for s, f in zip(seeds, frictions)]
        )
    return [r[0] for r in res], [r[1] for r in res]


def run_mjx(seed, noise, frictions):
    import jax
    import jax.numpy as jnp

    from mjx_standup.sim.env import EnvParams, StandupEnv, batch_rollout

    env = StandupEnv()
    n = len(frictions)
    one = EnvParams.default(joint_noise=noise)
    params = jax.tree_util.tree_map(lambda x: jnp.stack([x] * n), one)
    params = dataclasses.replace(
        params, friction_scale=jnp.asarray(frictions, jnp.float32)
    )
    keys = jax.random.split(jax.random.PRNGKey(seed), n)
    actions = jnp.tile(jnp.asarray(SCRIPTED, jnp.int32), (n, 1))
    _, (_, outcome, _, _) = jax.jit(
        lambda k, a, p: batch_rollout(env, k, a, p, batched_params=True)
    )(keys, actions, params)
    outcome = np.asarray(outcome)
    final, steps = [], []
    for row in outcome:
        done = np.flatnonzero(row != task.RUNNING)
        t = int(done[0]) if done.size else len(row) - 1
        final.append(int(row[t]))
        steps.append(t + 1)
    return final, steps


def summary(outcomes, steps):
    names = [task.OUTCOMES[o] if o != task.RUNNING else "incomplete" for o in outcomes]
    fails = Counter(s for n, s in zip(names, steps) if n != "goal")
    return dict(
        goal_rate=sum(n == "goal" for n in names) / len(names),
        outcomes=dict(Counter(names)),
        failure_step=dict(sorted(fails.items())),
    )


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, default=64)
    ap.add_argument("--backends", default="mujoco,mjx")
    ap.add_argument("--noise", type=float, default=2.0, help="degrees, half-width")
    ap.add_argument("--friction", type=float, default=0.2, help="relative half-width")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--processes", type=int, default=mp.cpu_count())
    ap.add_argument("--out")
    ap.add_argument("--dtype", choices=["float64", "float32"], default="float64")
    args = ap.parse_args(argv)
    from mjx_standup import set_dtype

    set_dtype(args.dtype)
    rng = np.random.default_rng(args.seed)
    frictions = rng.uniform(1 - args.friction, 1 + args.friction, args.robots)
    seeds = rng.integers(0, 2**31 - 1, args.robots)
    noise = math.radians(args.noise)
    report = dict(
        date=time.strftime("%Y-%m-%d"), sequence=list(SCRIPTED), config=vars(args)
    )
    backends = [b for b in args.backends.split(",") if b]
    for b in backends:
        if b not in ("mujoco", "mjx"):
            raise SystemExit(
                f"standup_reliability: unknown backend {b!r} (mujoco, mjx)"
            )
    for b in backends:
        t0 = time.perf_counter()
        if b == "mujoco":
            res = run_c(seeds, noise, frictions, args.processes)
        else:
            res = run_mjx(args.seed, noise, frictions)
        report[b] = dict(summary(*res), seconds=time.perf_counter() - t0)
        print(b, json.dumps(report[b]), flush=True)
    if args.out:
        with open(args.out, "w") as f:
            json.dump(report, f, indent=1)


if __name__ == "__main__":
    main()

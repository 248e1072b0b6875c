"""How much simulation lockstep wastes, counted in robot control periods.

A batched MJX program computes every robot of its batch in every loop iteration,
so its cost is (loop iterations) × (robots in the batch), whatever each robot
needs. This script plays the episodes of one learning batch and the branches of a
pipe on MuJoCo C (which steps each robot only as long as it needs), records how
many control periods each action of each robot took, and counts what each MJX
program would compute for the same work:

- lockstep (`loop._episode_fn`, the earlier pipe): every action of a batch lasts
  as long as its slowest robot's, and the batch runs until its longest episode
  ends: Σ_t max_b periods(t, b) iterations of B robots. This is a lower bound:
  under `vmap` the robots whose episode has ended still compute a dummy action
  (both branches of a batched `cond` run), and those are not counted here;
- streaming (`loop._stream_fn`, `pipe._branch_fn`) with K robots: each robot
  goes on with its own work; an episode (or branch) that ends is replaced by the
  next one in order: the makespan of that list schedule, times K.

Useful work is Σ periods. The ratio computed / useful is the lockstep's waste; the
lockstep / streaming ratio is the speed-up to expect on a device whose cost per
iteration does not depend on what the robots do (an estimate for the GPU, not a
GPU measurement). Costs of loop overhead (one mapping and action choice per
iteration) are not counted.

    python -m benchmarks.lockstep_waste --batch 1024 --slots 1024,512 \\
        --out docs/results/lockstep_waste.json
"""

from __future__ import annotations

import argparse
import dataclasses
import heapq
import json
import math
import platform
import sys
import time

import numpy as np


def lockstep_iterations(periods: np.ndarray) -> int:
    """periods [T, B] (0 where the robot did not act): Σ_t max_b."""
    return int(periods.max(axis=1).sum())


def stream_iterations(work: np.ndarray, slots: int) -> int:
    """Makespan of jobs `work` [N] (periods each, in order) on `slots` robots that
    each take the next job when theirs ends; a job of 0 periods (an action on a
    finished episode, the reset action) costs one iteration, as in the programs."""
    work = np.maximum(np.asarray(work, np.int64), 1)
    free = [0] * min(slots, len(work))
    heapq.heapify(free)
    end = 0
    for w in work:
        t = heapq.heappop(free) + int(w)
        end = max(end, t)
        heapq.heappush(free, t)
    return end


def _recorder(env):
    """Wrap env.batch so that every CpuBatch records the periods of each step."""
    log = []
    make = env.batch

    def batch(*args, **kwargs):
        sim = make(*args, **kwargs)
        step = sim.step

        def recorded(actions, active=None):
            before = sim.steps.copy()
            out = step(actions, active)
            acted = sim.steps > before
            log.append(np.where(acted, sim.periods, 0))
            return out

        sim.step = recorded
        return sim

    env.batch = batch
    return log


def learning_batch(batch: int, seed: int, preset: str):
    """Per-step periods [T, B] of one learning batch of `preset` (its pipe
    rebuilt on MuJoCo C, Q warm-started as `learn` does)."""
    import jax

    from mjx_standup import presets
    from mjx_standup.learn import loop, pipe, qlearn
    from mjx_standup.sim.cpu_batch import make_env

    p = presets.get(preset)
    env = make_env("mujoco")
    t0 = time.perf_counter()
    built = pipe.generate(p.pipe, env)
    pipe_s = time.perf_counter() - t0
    cfg = dataclasses.replace(p.learn, batch=batch, seed=seed)
    key = jax.random.PRNGKey(seed)
    q = qlearn.init(int(built.table.n))
    q, _ = loop.warm_start(
        env, cfg, q, built.table, built.grid, jax.random.fold_in(key, 1 << 30)
    )
    log = _recorder(env)
    alpha, eps = cfg.schedule(0)
    t0 = time.perf_counter()
    rec = loop.play_batch(
        env, cfg, jax.random.fold_in(key, 0), q, eps, built.table, built.grid
    )
    play_s = time.perf_counter() - t0
    periods = np.stack(log)  # [T, B]
    summary = loop.episode_summary(rec)
    return periods, dict(
        states=int(built.table.n), pipe_s=pipe_s, play_s=play_s, **summary
    )


def pipe_branches(preset: str):
    """Per-branch periods of `preset`'s pipe on MuJoCo C, prefix by prefix."""
    from mjx_standup import presets
    from mjx_standup.learn import pipe
    from mjx_standup.sim.cpu_batch import make_env

    cfg = presets.get(preset).pipe
    env = make_env("mujoco")
    log = _recorder(env)
    pipe.generate(cfg, env)
    r = cfg.repetitions
    lead = [x for x in log if x.shape[0] == r]  # the prefix robots' steps
    branch = [x for x in log if x.shape[0] != r]  # one row per prefix
    return np.stack(lead) if lead else np.zeros((0, r)), np.stack(branch)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="demo", help="whose pipe and learning")
    ap.add_argument("--batch", type=int, default=1024, help="episodes in the batch")
    ap.add_argument("--slots", default="", help="streaming robots (default: batch)")
    ap.add_argument("--chunk", type=int, default=8192, help="pipe branch robots")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--pipe-only", action="store_true", help="skip the learning batch")
    ap.add_argument("--out", default="lockstep_waste.json")
    args = ap.parse_args(argv)
    from mjx_standup import set_dtype

    set_dtype("float64")
    import jax
    import mujoco

    report = dict(
        date=time.strftime("%Y-%m-%d"),
        machine=f"{platform.node()} ({platform.processor() or platform.machine()})",
        versions=dict(jax=jax.__version__, mujoco=mujoco.__version__),
        command="python -m benchmarks.lockstep_waste "
        + " ".join(argv if argv is not None else sys.argv[1:]),
        preset=args.preset,
    )
    if not args.pipe_only:
        report["learning"] = _learning(args)
    report["pipe"] = _pipe(args)
    with open(args.out, "w") as f:
        json.dump(report, f, indent=1)
    print(json.dumps(report, indent=1))


def _learning(args) -> dict:
    periods, info = learning_batch(args.batch, args.seed, args.preset)
    b = periods.shape[1]
    useful = int(periods.sum())
    lock = lockstep_iterations(periods) * b
    rows = [dict(program="lockstep", robots=b, computed=lock)]
    per_episode = periods.sum(axis=0)
    for k in [int(s) for s in args.slots.split(",") if s] or [b]:
        rows.append(
            dict(
                program="stream",
                robots=k,
                computed=stream_iterations(per_episode, k) * k,
            )
        )
    for r in rows:
        r["computed_per_useful"] = r["computed"] / useful
        r["lockstep_over_this"] = lock / r["computed"]
    return dict(
        episodes=b,
        steps=int((periods > 0).sum()),
        useful_periods=useful,
        rows=rows,
        **info,
    )


def _pipe(args) -> dict:
    lead, branch = pipe_branches(args.preset)
    chunk = args.chunk
    jobs = branch.ravel()  # prefix-major, as the streamed pipe orders them
    n_rows = branch.shape[1]
    per_chunk = math.ceil(n_rows / chunk)
    width = min(chunk, n_rows)
    lead_max = int(lead.max(axis=1).sum()) if lead.size else 0
    # Lockstep: the prefix robots ran padded to the branch batch.
    lock_pipe = lead_max * width + sum(
        int(row[i * chunk : (i + 1) * chunk].max()) * width
        for row in branch
        for i in range(per_chunk)
    )
    slots = min(chunk, jobs.size)
    stream_pipe = lead_max * lead.shape[1] + stream_iterations(jobs, slots) * slots
    return dict(
        branches=int(jobs.size),
        useful_periods=int(jobs.sum()),
        lockstep_computed=lock_pipe,
        lockstep_per_useful=lock_pipe / max(int(jobs.sum()), 1),
        stream_robots=slots,
        stream_computed=stream_pipe,
        stream_per_useful=stream_pipe / max(int(jobs.sum()), 1),
        lockstep_over_stream=lock_pipe / stream_pipe,
        prefix_steps=int(lead.shape[0]),
    )


if __name__ == "__main__":
    main()

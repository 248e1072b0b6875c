"""How often the scripted stand-up reaches the goal on perturbed robots, per backend.

Each robot starts from the supine pose with uniform initial joint noise of ±NOISE°
and its sliding friction scaled by a factor drawn from [1 − F, 1 + F], then plays
`sim/scripted.py` with the action execution of `sim/motion.py`. The initial states
come from the MJX reset (one PRNG key per robot) and the MuJoCo C twin starts from
the very same qpos, so the two backends can be compared robot by robot. Reported
per perturbation level and backend: the goal rate, the outcome counts, at which
step the failures happened, the wall time; and how many robots had the same
outcome in both backends.

MuJoCo C plays all robots of a level in one `CpuBatch` (MuJoCo's own threads);
MJX plays them in one jitted batch. `--variant` plays a cost lever's model instead
(`benchmarks/gpu_levers.py`: solver iterations, the self-collision pairs, ...),
so that a lever is validated against the stand-up on either backend.

    python -m benchmarks.standup_reliability --robots 256 --levels 2:0.2,5:0.4 \
        [--backends mujoco,mjx] [--dtype float64] [--periods 0] [--variant NAME] \
        [--out rel.json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import platform
import time
from collections import Counter

import numpy as np

from mjx_standup.sim import task
from mjx_standup.sim.motion import MotionConfig
from mjx_standup.sim.scripted import SCRIPTED


def setup(env, seed, robots, noise_deg, friction):
    """Keys, per-robot params and the initial qpos [robots, nq] of one level."""
    import jax
    import jax.numpy as jnp

    from mjx_standup.sim.env import EnvParams, per_robot

    rng = np.random.default_rng(seed)
    frictions = rng.uniform(1 - friction, 1 + friction, robots)
    one = EnvParams.default(joint_noise=math.radians(noise_deg))
    params = per_robot(one, robots)
    params = dataclasses.replace(
        params, friction_scale=jnp.asarray(frictions, jnp.float32)
    )
    keys = jax.random.split(jax.random.PRNGKey(seed), robots)
    qpos = np.asarray(jax.jit(jax.vmap(env.reset))(keys, params).data.qpos)
    return keys, params, frictions, qpos


def run_c(cfg, qpos, frictions, sequence, threads, model_path=None):
    from mjx_standup.sim.cpu_batch import CpuBatch

    sim = CpuBatch(
        len(qpos), model_path, friction=frictions, motion_cfg=cfg, threads=threads
    )
    sim.reset(qpos)
    steps = np.full(len(qpos), len(sequence))
    for t, a in enumerate(sequence):
        before = sim.outcome == task.RUNNING
        out = sim.step(np.full(len(qpos), a))
        steps[before & (out != task.RUNNING)] = t + 1
    return [int(o) for o in sim.outcome], [int(x) for x in steps]


def run_mjx(env, keys, params, sequence):
    """All robots in one jitted batch (on a CPU in float64, chunks of the size the
    learning loop uses: XLA:CPU hung on larger float64 batches)."""
    import jax
    import jax.numpy as jnp

    from mjx_standup.sim.env import batch_rollout
    from mjx_standup.sim.robots import chunk_size

    n = keys.shape[0]
    size = chunk_size(n)
    fn = jax.jit(lambda k, a, p: batch_rollout(env, k, a, p, batched_params=True))
    actions = jnp.tile(jnp.asarray(sequence, jnp.int32), (size, 1))
    rows = []
    for lo in range(0, n, size):
        idx = jnp.minimum(jnp.arange(lo, lo + size), n - 1)  # pad the last chunk
        p = jax.tree_util.tree_map(lambda x, i=idx: x[i], params)
        _, (_, outcome, _, _) = fn(keys[idx], actions, p)
        rows.append(np.asarray(outcome)[: min(size, n - lo)])
    final, steps = [], []
    for row in np.concatenate(rows):
        done = np.flatnonzero(row != task.RUNNING)
        t = int(done[0]) if done.size else len(row) - 1
        final.append(int(row[t]))
        steps.append(t + 1)
    return final, steps


def summary(outcomes, steps):
    names = [task.OUTCOMES[o] if o != task.RUNNING else "incomplete" for o in outcomes]
    table: dict[str, Counter] = {}
    for n, s in zip(names, steps):
        if n != "goal":
            table.setdefault(str(s), Counter())[n] += 1
    return dict(
        goal_rate=sum(n == "goal" for n in names) / len(names),
        outcomes=dict(Counter(names)),
        failure_step={
            k: dict(v) for k, v in sorted(table.items(), key=lambda x: int(x[0]))
        },
    )


def parse_levels(text):
    try:
        levels = [tuple(float(x) for x in part.split(":")) for part in text.split(",")]
    except ValueError:
        levels = []
    if not levels or any(len(v) != 2 or v[0] < 0 or not 0 <= v[1] < 1 for v in levels):
        raise SystemExit(
            f"standup_reliability: --levels wants NOISE_DEG:FRICTION pairs such as "
            f"2:0.2,5:0.4 (friction in [0, 1)), got {text!r}"
        )
    return levels


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, default=64)
    ap.add_argument("--levels", default="2:0.2,5:0.4", help="noise°:friction,...")
    ap.add_argument("--backends", default="mujoco,mjx")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=os.cpu_count())
    ap.add_argument("--dtype", choices=["float64", "float32"], default="float64")
    ap.add_argument("--periods", type=int, default=MotionConfig.periods)
    ap.add_argument("--speed", type=float, default=MotionConfig.speed)
    ap.add_argument("--sequence", help="action ids, comma-separated (default: ours)")
    ap.add_argument(
        "--variant", help="a model variant of benchmarks/gpu_levers.py (default: ours)"
    )
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    levels = parse_levels(args.levels)
    backends = [b for b in args.backends.split(",") if b]
    for b in backends:
        if b not in ("mujoco", "mjx"):
            raise SystemExit(
                f"standup_reliability: unknown backend {b!r} (mujoco, mjx)"
            )
    if args.robots < 1:
        raise SystemExit("standup_reliability: --robots must be at least 1")
    try:
        cfg = MotionConfig(periods=args.periods, speed=args.speed)
    except ValueError as e:
        raise SystemExit(f"standup_reliability: {e}") from None
    sequence = (
        tuple(int(x) for x in args.sequence.split(",")) if args.sequence else SCRIPTED
    )
    from benchmarks.gpu_levers import VARIANTS, variant_xml

    if args.variant is not None and args.variant not in VARIANTS:
        raise SystemExit(
            f"standup_reliability: unknown variant {args.variant!r} "
            f"({', '.join(VARIANTS)})"
        )
    from mjx_standup import set_dtype

    set_dtype(args.dtype)
    import jax

    from mjx_standup.sim.env import StandupEnv

    # A variant's own float is --dtype's: only its model options are taken.
    path = None if args.variant is None else variant_xml(VARIANTS[args.variant])
    # MJX's contact slots: the variant's cap, else the product's default.
    cap = None if args.variant is None else VARIANTS[args.variant].max_contact_points
    env = StandupEnv(model_path=path, motion_cfg=cfg, max_contacts=cap)
    report = dict(
        date=time.strftime("%Y-%m-%d"),
        machine=f"{platform.node()} {os.cpu_count()} cores, {jax.devices()[0]}",
        sequence=list(sequence),
        motion=cfg.to_dict(),
        config=vars(args),
        levels=[],
    )
    for noise, friction in levels:
        keys, params, frictions, qpos = setup(
            env, args.seed, args.robots, noise, friction
        )
        row = dict(noise_deg=noise, friction=friction, robots=args.robots)
        finals = {}
        for b in backends:
            t0 = time.perf_counter()
            if b == "mujoco":
                res = run_c(cfg, qpos, frictions, sequence, args.threads, path)
            else:
                res = run_mjx(env, keys, params, sequence)
            finals[b] = res[0]
            row[b] = dict(summary(*res), seconds=round(time.perf_counter() - t0, 1))
            print(f"±{noise:g}° ±{friction:.0%} {b}", json.dumps(row[b]), flush=True)
        if len(finals) == 2:
            a, b = finals.values()
            row["same_outcome"] = sum(x == y for x, y in zip(a, b)) / len(a)
            print(f"±{noise:g}° ±{friction:.0%} same outcome in both backends: "
                  f"{row['same_outcome']:.1%}", flush=True)  # fmt: skip
        report["levels"].append(row)
    if args.out:
        from mjx_standup.files import write_json

        write_json(args.out, report)


if __name__ == "__main__":
    main()

"""How far a coarser physics step moves the pipe: every noise-free branch (each
prefix of the scripted stand-up × each of the 728 actions) played on MuJoCo C at
each step, compared branch by branch with the finest step's run: the same end
(running, goal, fallen, collided, unstable), and for branches running at both, the
same grid cell of the pipe's discretization and a distance within the far radius.

The grid is the one the noise-free pipe of the reference step spans (bounds of its
surviving branches and the initial state, margin 0.1: `learn.pipe`'s rule).

    python -m benchmarks.timestep_agreement --timesteps 0.001,0.002,0.005,0.01 \
        [--prefixes 13] [--threads N] [--out F.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import numpy as np


def branches(timestep: float, prefixes: int, threads: int | None):
    """(end codes [P, 728], raw observations [P, 728, 25], seconds)."""
    from benchmarks.gpu_levers import Variant, variant_xml
    from mjx_standup.sim import constants as C
    from mjx_standup.sim.cpu_batch import CpuBatch
    from mjx_standup.sim.scripted import SCRIPTED

    ids = np.array([a for a in range(C.RESET_ACTION) if a != C.NULL_ACTION])
    path = variant_xml(Variant(timestep=timestep))
    t0 = time.perf_counter()
    b = CpuBatch(len(ids), path, threads=threads)
    codes, obs = [], []
    for t in range(prefixes):
        b.reset()
        for a in SCRIPTED[:t]:
            b.step(np.full(len(ids), a))
        codes.append(b.step(ids).copy())
        obs.append(b.raw().copy())
    return np.array(codes), np.array(obs), time.perf_counter() - t0


def grid_of(codes, obs, init):
    """The pipe's grid over the surviving branches and the initial state."""
    import jax.numpy as jnp

    from mjx_standup.learn.mapper import Grid, default_cells

    kept = np.concatenate([obs[codes == 0], init[None]])
    return Grid(
        lo=jnp.asarray(kept.min(0) - 0.1, jnp.float32),
        hi=jnp.asarray(kept.max(0) + 0.1, jnp.float32),
        cells=jnp.asarray(default_cells(), jnp.float32),
    )


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--timesteps", default="0.001,0.002,0.005,0.01")
    ap.add_argument("--prefixes", type=int, default=13)
    ap.add_argument("--threads", type=int)
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    try:
        steps = [float(x) for x in args.timesteps.split(",") if x]
    except ValueError as e:
        raise SystemExit(f"timestep_agreement: {e}") from None
    if len(steps) < 2 or not 1 <= args.prefixes <= 13:
        raise SystemExit(
            "timestep_agreement: give at least two --timesteps (the first is the "
            "reference) and --prefixes in 1..13"
        )
    import jax.numpy as jnp

    from mjx_standup.sim.cpu_batch import CpuBatch

    ref_codes, ref_obs, ref_s = branches(steps[0], args.prefixes, args.threads)
    init = CpuBatch(1).raw()[0]
    grid = grid_of(ref_codes, ref_obs, init)
    rows = [dict(timestep=steps[0], seconds=ref_s, reference=True)]
    for dt in steps[1:]:
        codes, obs, secs = branches(dt, args.prefixes, args.threads)
        same = codes == ref_codes
        both = (codes == 0) & (ref_codes == 0)
        a = np.asarray(grid.discretize(jnp.asarray(ref_obs[both], jnp.float32)))
        b = np.asarray(grid.discretize(jnp.asarray(obs[both], jnp.float32)))
        d = np.linalg.norm(a - b, axis=1)
        row = dict(
            timestep=dt,
            seconds=secs,
            branches=int(same.size),
            same_end=float(same.mean()),
            different_ends=int((~same).sum()),
            both_running=int(both.sum()),
            same_cell=float((d < 1e-6).mean()),
            within_far_radius=float((d <= 0.2).mean()),
        )
        rows.append(row)
        print(json.dumps(row), flush=True)
    if args.out:
        report = dict(
            date=time.strftime("%Y-%m-%d %H:%M"),
            machine=f"{platform.node()}, {os.cpu_count()} cores",
            command="python -m benchmarks.timestep_agreement "
            f"--timesteps {args.timesteps} --prefixes {args.prefixes}",
            rows=rows,
        )
        from mjx_standup.files import write_json

        write_json(args.out, report)


if __name__ == "__main__":
    main()

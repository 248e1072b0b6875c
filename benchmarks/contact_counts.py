"""How many contacts touch at once, against the contact slots MJX allocates.

MJX gives every robot a slot for every contact its geoms could make (the floor
against each geom, the explicit self-collision pairs; 71 slots, four pyramid
constraint rows each), whatever touches. MuJoCo C reports only the contacts
within margin. This script plays perturbed robots on MuJoCo C — the scripted
stand-up, then episodes of uniformly random actions — and counts `ncon` at every
recorded physics step (every `--stride`-th), so that a cap on MJX's contacts
(the `max_contact_points` numeric: the deepest N kept) can be chosen above what
the task ever touches, and checked against it.

    python -m benchmarks.contact_counts --robots 64 --actions 15 --out counts.json
"""

from __future__ import annotations

import argparse
import json
import math
import time

import mujoco
import numpy as np

from mjx_standup.sim import constants as C
from mjx_standup.sim.cpu_batch import CpuBatch
from mjx_standup.sim.scripted import SCRIPTED


def _counting(batch: CpuBatch, stride: int, counts: list[int]) -> None:
    """Wrap the batch's rollout so that each recorded state's contacts count."""
    rollout = batch.sim.rollout
    data = mujoco.MjData(batch.model)

    def roll(n, control, record, ids):
        out = rollout(n, control=control, record=("qpos",), ids=ids)
        qpos = np.asarray(out["qpos"] if isinstance(out, dict) else out)
        for robot in qpos:
            for q in robot[::stride]:
                data.qpos[:] = q
                mujoco.mj_forward(batch.model, data)
                counts.append(int(data.ncon))
        return out

    batch.sim.rollout = roll


def _summary(counts: list[int]) -> dict:
    c = np.asarray(counts)
    return dict(
        states=int(c.size),
        max=int(c.max()),
        percentiles={p: float(np.percentile(c, p)) for p in (50, 90, 99, 99.9)},
        histogram=np.bincount(c).tolist(),
    )


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, default=64)
    ap.add_argument("--actions", type=int, default=15, help="random actions each")
    ap.add_argument("--noise-deg", type=float, default=5.0)
    ap.add_argument("--stride", type=int, default=2, help="count every Nth step")
    ap.add_argument("--timestep", type=float, default=0.005)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    result = dict(args=vars(args), mujoco=mujoco.__version__)
    for name in ("scripted", "random"):
        batch = CpuBatch(
            args.robots,
            joint_noise=math.radians(args.noise_deg),
            timestep=args.timestep,
        )
        counts: list[int] = []
        _counting(batch, args.stride, counts)
        if name == "scripted":
            for a in SCRIPTED:
                batch.step(np.full(args.robots, a))
        else:
            rng = np.random.default_rng(args.seed)
            for _ in range(args.actions):
                acts = rng.integers(0, C.N_ACTIONS, args.robots)
                acts[acts == C.RESET_ACTION] = 0
                batch.step(acts)
        result[name] = _summary(counts)
    result["seconds"] = time.perf_counter() - t0
    print(json.dumps({k: v for k, v in result.items() if k != "args"}))
    if args.out:
        with open(args.out, "w") as f:
            json.dump(result, f, indent=1)
    return result


if __name__ == "__main__":
    main()

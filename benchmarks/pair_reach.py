"""Which explicit self-collision pairs can touch at all: the least distance of each
pair over random postures within the joint ranges.

Every joint of the 18 is drawn uniformly in its range (the commanded groups'
joints independently, so a dead or stuck actuator on one side is covered; the six
held joints too, since contacts can push them), forward kinematics places the
geoms, and `mj_geomDistance` measures each pair. A pair whose least distance over
`--samples` postures stays above `--clearance` metres cannot touch in any posture
the robot can take; MJX pays for its collision test in every physics step anyway.

    python -m benchmarks.pair_reach --samples 200000 [--out pairs.json]
"""

from __future__ import annotations

import argparse
import json

import mujoco
import numpy as np

from mjx_standup.sim.base import load_model, robot_spec


def least_distances(model, samples: int, seed: int, cutoff: float = 0.2):
    spec = robot_spec(model)
    data = mujoco.MjData(model)
    rng = np.random.default_rng(seed)
    adr = np.asarray(spec.qpos_adr)
    pairs = [(int(model.pair_geom1[i]), int(model.pair_geom2[i])) for i in
             range(model.npair)]  # fmt: skip
    least = np.full(len(pairs), np.inf)
    fromto = np.zeros(6)
    for _ in range(samples):
        data.qpos[:] = model.qpos0
        data.qpos[adr] = rng.uniform(spec.lo, spec.hi)
        mujoco.mj_kinematics(model, data)
        for i, (g1, g2) in enumerate(pairs):
            d = mujoco.mj_geomDistance(model, data, g1, g2, cutoff, fromto)
            if d < least[i]:
                least[i] = d
    return pairs, least


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=100_000)
    ap.add_argument("--clearance", type=float, default=0.005)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    model = load_model()
    pairs, least = least_distances(model, args.samples, args.seed)
    rows = []
    for i, (g1, g2) in enumerate(pairs):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_PAIR, i)
        rows.append(
            dict(
                pair=name,
                geoms=[
                    mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g)
                    for g in (g1, g2)
                ],  # fmt: skip
                least_distance=float(least[i]),
                can_touch=bool(least[i] <= args.clearance),
            )
        )
        print(f"{name:<28} least distance {least[i]:8.4f} m  "
              f"{'can touch' if rows[-1]['can_touch'] else 'never'}")  # fmt: skip
    out = dict(samples=args.samples, clearance=args.clearance, pairs=rows)
    if args.out:
        with open(args.out, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()

"""How many contacts touch at once, against the contact slots MJX allocates.

MJX gives every robot a slot for every contact its geoms could make (the floor
against each geom, the explicit self-collision pairs; 71 slots, four pyramid
constraint rows each), whatever touches. MuJoCo C reports only the contacts
within margin. This script plays perturbed robots on MuJoCo C — the scripted
stand-up, then episodes of uniformly random actions — and counts `ncon` at every
recorded physics step (every `--stride`-th), so that a cap on MJX's contacts
(the `max_contact_points` numeric: the deepest N kept) can be chosen above what
the task ever touches, and checked against it.

It also measures MJX's other cap, the `max_geom_pairs` numeric: in each group of
geom pairs that one collision function handles (box–box, capsule–box,
capsule–capsule; the floor's groups are never culled), MJX keeps only the N pairs
whose bounding spheres are nearest (centre distance less both radii) and skips
the rest. For every recorded state and group the script ranks the pairs that
way and records the worst rank of a pair that touches on MuJoCo C: a cap of N
drops a touching pair exactly in the states where that rank exceeds N.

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


def pair_groups(model: mujoco.MjModel) -> dict[str, np.ndarray]:
    """MJX's culled groups of geom pairs: {"BOX-BOX": (pairs, 2) geom ids, ...}.

    The grouping is MJX's own (`collision_driver._geom_groups`: one group per
    collision function and condim); groups with a plane are left out, as MJX's
    broad phase leaves them out.
    """
    from mujoco.mjx._src import collision_driver

    out = {}
    for key, pairs in collision_driver._geom_groups(model).items():
        types = [mujoco.mjtGeom(int(t)).name.removeprefix("mjGEOM_") for t in key.types]
        if "PLANE" in types or "HFIELD" in types:
            continue
        name = "-".join(types)
        if name in out:  # another condim: its own group
            name += f"-condim{int(key.condim)}"
        out[name] = np.array([(g1, g2) for g1, g2, _ in pairs], np.int64)
    return out


def worst_ranks(
    model: mujoco.MjModel, data: mujoco.MjData, groups: dict[str, np.ndarray]
) -> dict[str, int]:
    """Per group, the worst rank (1 = nearest) by MJX's broad-phase distance of
    a pair that touches in `data` (0: none touches): the smallest
    `max_geom_pairs` that keeps every touching pair of this state."""
    n = data.ncon
    touching = {
        (min(a, b), max(a, b))
        for a, b in zip(data.contact.geom1[:n], data.contact.geom2[:n])
    }
    out = {}
    for name, pairs in groups.items():
        g1, g2 = pairs[:, 0], pairs[:, 1]
        dist = np.linalg.norm(data.geom_xpos[g2] - data.geom_xpos[g1], axis=1) - (
            model.geom_rbound[g1] + model.geom_rbound[g2]
        )
        order = np.argsort(dist, kind="stable")
        worst = 0
        for rank, i in enumerate(order, start=1):
            if (min(g1[i], g2[i]), max(g1[i], g2[i])) in touching:
                worst = rank
        out[name] = worst
    return out


def _counting(
    batch: CpuBatch,
    stride: int,
    counts: list[int],
    ranks: list[dict],
    groups: dict[str, np.ndarray],
) -> None:
    """Wrap the batch's rollout so that each recorded state's contacts count
    and its groups' worst touching ranks are recorded."""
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
                ranks.append(worst_ranks(batch.model, data, groups))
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


def _rank_summary(ranks: list[dict], groups: dict[str, np.ndarray]) -> dict:
    """Per group: its pairs, the histogram of worst touching ranks over the
    states (index 0: no pair of the group touches), the smallest cap that
    drops nothing, and the states each smaller cap would drop a pair in."""
    out = {}
    for name, pairs in groups.items():
        r = np.asarray([row[name] for row in ranks])
        worst = int(r.max())
        out[name] = dict(
            pairs=int(len(pairs)),
            histogram=np.bincount(r, minlength=len(pairs) + 1).tolist(),
            cap_dropping_none=worst,
            states_dropping={str(k): int(np.sum(r > k)) for k in range(1, worst)},
        )
    return out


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
        ranks: list[dict] = []
        groups = pair_groups(batch.model)
        _counting(batch, args.stride, counts, ranks, groups)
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
        result[name]["pair_groups"] = _rank_summary(ranks, groups)
    result["seconds"] = time.perf_counter() - t0
    print(json.dumps({k: v for k, v in result.items() if k != "args"}))
    if args.out:
        with open(args.out, "w") as f:
            json.dump(result, f, indent=1)
    return result


if __name__ == "__main__":
    main()

"""Search for a scripted stand-up sequence (cross-entropy method, MuJoCo C).

The paper's sequence was hand-made for its V-REP model; ours must stand up *this*
MJCF. The search keeps the paper's vocabulary (coupled 30° steps of the six
groups) and its step semantics (sweeps/explore_standup.py), and scores a sequence
by where it ends: torso height and uprightness, legs straight, arms out, no
head contact, robust over a few perturbed rollouts (±2° joint noise, ±20 %
friction). Each step of a sequence is a categorical distribution over {-1, 0, 1}
per group; CEM refits them to the best rollouts.

    python -m sweeps.design_standup --length 14 --iters 30 --pop 96 --out seq.json
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import time

import mujoco
import numpy as np

from mjx_standup.sim import constants as C
from mjx_standup.sim.actions import encode
from mjx_standup.sim.base import load_model, robot_spec

_MODEL = _SPEC = None
OBJECTIVE = "stand"  # or "squat": COM over the feet, only the feet on the floor


def _init(objective=None):
    global _MODEL, _SPEC, OBJECTIVE
    if objective is not None:
        OBJECTIVE = objective
    _MODEL = load_model()
    _SPEC = robot_spec(_MODEL)


def rollout(vectors, seed=None, friction=1.0, model=None, spec=None):
    """Play 6-vectors; return (score, final height, upright, per-step heights)."""
    model = model or _MODEL
    spec = spec or _SPEC
    if friction != 1.0:
        model = mujoco.MjModel.from_xml_path(str(C.MODEL_XML))
        model.geom_friction[:, 0] *= friction
    data = mujoco.MjData(model)
    if seed is not None:
        rng = np.random.default_rng(seed)
        data.qpos[spec.qpos_adr] += rng.uniform(-1, 1, 18) * np.radians(2)
    mujoco.mj_forward(model, data)
    sub = int(round(C.CONTROL_PERIOD_S / model.opt.timestep))
    head_hit = False
    heights = []
    for vec in vectors:
        q = data.qpos[spec.qpos_adr].copy()
        target = q.copy()
        target[spec.held_joint] = 0.0
        for g in range(6):
            for j in spec.group_joint[g]:
                target[j] = np.clip(q[j] + C.STEP_RAD * vec[g], spec.lo[j], spec.hi[j])
        data.ctrl[spec.actuator] = target
        prev = None
        for _ in range(C.MAX_PERIODS):
            for _ in range(sub):
                mujoco.mj_step(model, data)
            now = np.concatenate([data.subtree_com[spec.torso_body], data.qpos[3:]])
            if prev is not None and np.max(np.abs(now - prev)) < C.STATIONARY_TOL:
                break
            prev = now
        for i in range(data.ncon):
            c = data.contact[i]
            if spec.head_geom in (c.geom1, c.geom2) and spec.floor_geom in (
                c.geom1,
                c.geom2,
            ):
                head_hit = True
        heights.append(float(data.qpos[2]))
    up = float(data.xmat[spec.torso_body].reshape(3, 3)[2, 2])
    q = data.qpos[spec.qpos_adr][spec.group_joint[:, 0]]
    h = float(data.qpos[2]) / spec.standing_height
    if OBJECTIVE == "squat":
        feet_x = np.mean([data.geom_xpos[g][0] for g in spec.foot_geoms])
        off = abs(float(data.subtree_com[spec.torso_body][0] - feet_x))
        others = 0
        for i in range(data.ncon):
            c = data.contact[i]
            g = c.geom2 if c.geom1 == spec.floor_geom else c.geom1
            if spec.floor_geom in (c.geom1, c.geom2) and g not in spec.foot_geoms:
                others += 1
        score = up - 10.0 * off - 0.3 * others + h - (1.0 if head_hit else 0.0)
    else:
        score = h + 0.5 * up - 0.1 * float(np.abs(q).sum()) - (1.0 if head_hit else 0.0)
    return score, float(data.qpos[2]), up, heights


def _eval(args):
    vectors, seeds = args
    scores = [rollout(vectors, seed=s, friction=f)[0] for s, f in seeds]
    return float(np.mean(scores) - 0.5 * np.std(scores))


def cem(length, iters, pop, elite, init=None, seed=0, robust=2, log=print):
    rng = np.random.default_rng(seed)
    probs = np.full((length, 6, 3), 1 / 3)
    if init is not None:
        for k, vec in enumerate(init[:length]):
            probs[k] = 0.1
            probs[k, np.arange(6), np.asarray(vec) + 1] = 0.8
    best = (-np.inf, None)
    with mp.Pool(2, initializer=_init, initargs=(OBJECTIVE,)) as pool:
        for it in range(iters):
            u = rng.random((pop, length, 6, 1))
            samples = (u > np.cumsum(probs, axis=-1)[None]).sum(-1) - 1
            samples = np.clip(samples, -1, 1)
            seeds = [(None, 1.0)] + [
                (int(rng.integers(1 << 30)), f) for f in rng.uniform(0.8, 1.2, robust)
            ]
            scores = np.array(pool.map(_eval, [(s, seeds) for s in samples]))
            order = np.argsort(-scores)
            top = samples[order[:elite]]
            if scores[order[0]] > best[0]:
                best = (float(scores[order[0]]), samples[order[0]].copy())
            onehot = np.stack([(top == v).mean(0) for v in (-1, 0, 1)], axis=-1)
            probs = 0.7 * onehot + 0.3 * probs
            probs = np.maximum(probs, 0.02)
            probs /= probs.sum(-1, keepdims=True)
            log(
                f"iter {it:2d} best {scores[order[0]]:.3f} mean-elite "
                f"{scores[order[:elite]].mean():.3f} overall {best[0]:.3f}"
            )
    return best


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--length", type=int, default=14)
    ap.add_argument("--iters", type=int, default=30)
    ap.add_argument("--pop", type=int, default=96)
    ap.add_argument("--elite", type=int, default=12)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--init", help="comma-separated action ids to start from")
    ap.add_argument("--objective", choices=["stand", "squat"], default="stand")
    ap.add_argument("--out", default="standup_sequence.json")
    args = ap.parse_args(argv)
    from mjx_standup.sim.actions import decode

    global OBJECTIVE
    OBJECTIVE = args.objective
    init = None
    if args.init:
        init = [decode(int(a)) for a in args.init.split(",")]
    t0 = time.time()
    score, vecs = cem(args.length, args.iters, args.pop, args.elite, init, args.seed)
    ids = [int(encode(v)) for v in vecs]
    _init()
    final = rollout(vecs)
    out = {
        "score": score,
        "actions": ids,
        "final_height": final[1],
        "final_upright": final[2],
        "heights": final[3],
        "seconds": time.time() - t0,
        "args": vars(args),
    }
    with open(args.out, "w") as f:
        json.dump(out, f, indent=1)
    print(json.dumps(out))


if __name__ == "__main__":
    main()

"""Local searches for a more robust scripted stand-up (MuJoCo C, full rollouts).

Scores a sequence on K robots: one unperturbed, K − 1 with ±2° initial joint noise
and friction × U(0.8, 1.2) (fixed seeds). A candidate is better when it keeps the
unperturbed goal, then reaches the goal on more robots, then has a higher mean end
score. The robots' states before the first changed position are cached
(`mj_getState`), so only suffixes are simulated.

- `--mode single`: for each position in [first, last), try all 729 increment
  actions there (coordinate descent, `--passes` sweeps).
- `--mode pairs`: change one group by ±1 at two positions in [first, last).
- `--mode insert`: one extra action (any of the 728 non-null increments) inserted
  before position i, for every i in [first, last]: sequences one step longer.

This is how the sim issue's note checked that no single-step or paired-step change
of sim/scripted.py is more robust (12 robots, positions 3-13 and 7-13), and no
one-step insertion before steps 8-12 (`--mode insert --first 7 --last 11`).

    python -m sweeps.robust_standup --mode single --first 8 --last 14 --robots 12
"""

from __future__ import annotations

import argparse
import itertools
import json
import multiprocessing as mp
import time

import mujoco
import numpy as np

from mjx_standup.sim import task
from mjx_standup.sim.actions import decode, encode
from mjx_standup.sim.cpu import CpuStandup
from mjx_standup.sim.scripted import SCRIPTED

FULL = mujoco.mjtState.mjSTATE_INTEGRATION
_ENVS: list = []
_STATES: list = []


def robots(k: int, seed: int = 7):
    rng = np.random.default_rng(seed)
    fr = [1.0] + list(rng.uniform(0.8, 1.2, k - 1))
    noise = [0.0] + [np.radians(2)] * (k - 1)
    return [
        CpuStandup(joint_noise=noise[i], friction=float(fr[i]), seed=5000 + i)
        for i in range(k)
    ]


def end_score(env) -> float:
    if env.outcome == task.GOAL:
        return 10.0
    if env.outcome != task.RUNNING:
        return -2.0
    d, s = env.data, env.spec
    up = float(d.xmat[s.torso_body].reshape(3, 3)[2, 2])
    return float(d.qpos[2]) / s.standing_height + 0.5 * up


def _init(k, prefix):
    global _ENVS, _STATES
    _ENVS = robots(k)
    _STATES = []
    for e in _ENVS:
        for a in prefix:
            e.step(a)
        st = np.empty(mujoco.mj_stateSize(e.model, FULL))
        mujoco.mj_getState(e.model, e.data, st, FULL)
        _STATES.append((st, e.peak, e.outcome, e.steps))


def _evaluate(suffix):
    vals = []
    for e, (st, peak, out, steps) in zip(_ENVS, _STATES):
        mujoco.mj_setState(e.model, e.data, st, FULL)
        mujoco.mj_forward(e.model, e.data)
        e.peak, e.outcome, e.steps = peak, out, steps
        for a in suffix:
            if e.outcome != task.RUNNING:
                break
            e.step(a)
        vals.append(end_score(e))
    v = np.array(vals)
    return bool(v[0] >= 10), int((v >= 10).sum()), float(v.mean())


def _search(seq, first, cands, k, processes):
    with mp.get_context("spawn").Pool(processes, _init, (k, seq[:first])) as pool:
        base = pool.apply(_evaluate, (seq[first:],))
        res = pool.map(_evaluate, cands, chunksize=8)
    best = max(range(len(cands)), key=lambda i: res[i])
    return base, cands[best], res[best]


def neighbours(a: int) -> list[int]:
    v, out = decode(a), []
    for g, d in itertools.product(range(6), (-1, 1)):
        w = v.copy()
        w[g] += d
        if -1 <= w[g] <= 1:
            out.append(int(encode(w)))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mode", choices=["single", "pairs", "insert"], default="single")
    ap.add_argument("--sequence", help="comma-separated ids (default: scripted)")
    ap.add_argument("--first", type=int, default=8)
    ap.add_argument("--last", type=int, default=len(SCRIPTED))
    ap.add_argument("--robots", type=int, default=12)
    ap.add_argument("--passes", type=int, default=1)
    ap.add_argument("--processes", type=int, default=mp.cpu_count())
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    seq = (
        [int(x) for x in args.sequence.split(",")] if args.sequence else list(SCRIPTED)
    )
    if not 0 <= args.first < args.last <= len(seq):
        raise SystemExit(f"robust_standup: need 0 ≤ first < last ≤ {len(seq)}")
    t0 = time.time()
    log = []
    if args.mode == "single":
        for _ in range(args.passes):
            for i in range(args.first, args.last):
                cands = [[a] + seq[i + 1 :] for a in range(729)]
                base, best, res = _search(seq, i, cands, args.robots, args.processes)
                if res > base:
                    seq[i] = best[0]
                log.append(dict(position=i, base=base, best=res, action=seq[i]))
                print(json.dumps(log[-1]), f"{time.time() - t0:.0f}s", flush=True)
    elif args.mode == "insert":
        suf = seq[args.first :]
        cands = [
            suf[: i - args.first] + [a] + suf[i - args.first :]
            for i in range(args.first, args.last + 1)
            for a in range(729)
            if a != 364
        ]
        base, best, res = _search(seq, args.first, cands, args.robots, args.processes)
        if res > base:
            seq = seq[: args.first] + best
        log.append(dict(candidates=len(cands), base=base, best=res))
        print(json.dumps(log[-1]), f"{time.time() - t0:.0f}s", flush=True)
    else:
        suf = seq[args.first :]
        span = range(args.last - args.first)
        cands = []
        for i, j in itertools.combinations(span, 2):
            for ai, aj in itertools.product(neighbours(suf[i]), neighbours(suf[j])):
                c = list(suf)
                c[i], c[j] = ai, aj
                cands.append(c)
        base, best, res = _search(seq, args.first, cands, args.robots, args.processes)
        if res > base:
            seq = seq[: args.first] + best
        log.append(dict(candidates=len(cands), base=base, best=res))
        print(json.dumps(log[-1]), f"{time.time() - t0:.0f}s", flush=True)
    out = dict(sequence=seq, log=log, args=vars(args))
    print(json.dumps(dict(sequence=seq)))
    if args.out:
        with open(args.out, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()

"""Search for the scripted stand-up: score candidate sequences on many perturbed robots.

The search space is the paper's: sequences of coupled 30° steps of the six groups
(the action ids of mjx_standup.sim.actions), played with the action execution of
mjx_standup.sim.motion. A candidate is

    prefix (a seed cut where the unperturbed robot first stands upright)
    + finish (a path on the 30° lattice of goals from there to the T-pose),

optionally with its null actions dropped. Seeds:

- `getup`: the manufacturer's stand-up from supine (ROBOTIS "B getup" page,
  docs/ROBOT.md) played by the setpoint generator, its goals tracked on the 30°
  lattice at one step per PERIOD seconds, aiming LEAD seconds ahead (at most one
  unit a step), for each PERIOD:LEAD of `--track` (keyframes played at
  `--track-speed`);
- `paper`: the paper's 13 steps (knee sign flipped: our knees flex positive);
- `previous`: this project's 14 steps before the motion-engine execution;
- any sequence given with `--seed-sequence`.

Finishes are the shortest lattice paths (the six groups move by -1, 0 or +1 a step)
whose postures, with the feet flat, keep the centre of mass within `--com-bound`
metres of the feet's centre (MuJoCo kinematics of the model), with `--waits` null
actions after each move. Every candidate is played on `--robots` robots (one
unperturbed, the rest with ±`--noise`° initial joint noise and friction ×
U(1 − f, 1 + f)) in MuJoCo C (a process pool) or MJX (one batch); a candidate ranks
by (reaches the goal unperturbed, goals, fewer actions). The best few are played
again on `--verify` robots. Writes the ranking and the whole configuration as JSON.

    python -m benchmarks.search_standup --robots 16 --verify 64 --out search.json
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import multiprocessing as mp
import os
import time
from collections import deque

import mujoco
import numpy as np

from benchmarks.standup_reliability import parse_levels
from mjx_standup.sim import constants as C
from mjx_standup.sim import motion, task
from mjx_standup.sim.actions import decode, encode
from mjx_standup.sim.base import load_model, raw_to_angles, robot_spec

# ROBOTIS Premium "B getup" (stand up from supine), raw servo positions of ids
# 1..18 and each step's time in seconds, then the Walk Ready pose (docs/ROBOT.md).
B_GETUP = (
    ((424, 599, 630, 393, 511, 512, 353, 670, 508, 515, 599, 424, 191, 832, 539,
      484, 508, 515), 0.5),
    ((545, 478, 770, 253, 521, 502, 353, 670, 508, 515, 600, 423, 111, 912, 796,
      227, 508, 515), 0.5),
    ((215, 808, 520, 503, 521, 502, 353, 670, 508, 515, 600, 423, 181, 842, 796,
      237, 508, 515), 1.0),
    ((175, 848, 337, 686, 497, 526, 353, 670, 508, 515, 370, 653, 181, 842, 696,
      327, 508, 515), 1.0),
    ((235, 788, 279, 744, 462, 561, 358, 666, 507, 516, 341, 682, 240, 783, 647,
      376, 507, 516), 1.0),
)  # fmt: skip
PAPER_13 = (
    (0, 1, 0, 1, -1, 0), (0, 1, 0, 1, -1, 0), (0, 1, 0, 1, -1, 0),
    (-1, 0, 0, -1, 0, 1), (0, 0, 0, -1, 0, 0), (0, 0, 0, -1, 0, 0),
    (0, 0, 0, -1, 0, 0), (1, 0, 0, -1, 0, 1), (0, 0, 0, 1, 0, 0),
    (0, 0, 0, 1, 0, 0), (0, -1, 0, 1, 1, -1), (0, -1, 0, -1, 1, 0),
    (0, -1, 0, 0, 1, -1),
)  # fmt: skip
PREVIOUS_14 = (475, 475, 475, 579, 337, 337, 337, 581, 654, 623, 77, 45, 253, 37)


# ------------------------------------------------------------------- seeds
def getup_goals(
    cfg: motion.MotionConfig, period: float, lead: float, speed: float
) -> list[int]:
    """The B getup tracked on the goal lattice: its keyframes played by the
    setpoint generator at `speed`, one action per `period` seconds, each aiming
    at the setpoint `lead` seconds past the action's end."""
    spec = robot_spec(load_model())
    right = spec.group_joint[:, 0]
    dt = 0.002
    p, v = np.zeros(18), np.zeros(18)
    trace = []
    for raw, seconds in B_GETUP + ((None, 1.0),):
        target = np.zeros(18) if raw is None else raw_to_angles(raw)
        target[spec.held_joint] = 0.0
        for _ in range(int(round(seconds / dt))):
            p, v = motion.setpoint_step(np, p, v, target, speed, speed / cfg.ramp, dt)
            trace.append(p[right].copy())
    every, ahead = int(round(period / dt)), int(round(lead / dt))
    units = np.zeros(6, int)
    actions = []
    for k in range(every, len(trace) + every, every):
        want = np.round(trace[min(k + ahead, len(trace) - 1)] / cfg.step_rad)
        want = want.astype(int)
        a = np.clip(want - units, -1, 1)
        units += a
        actions.append(int(encode(a)))
    while actions and actions[-1] == C.NULL_ACTION:
        actions.pop()
    return actions


def seeds(args, cfg) -> dict[str, list[int]]:
    out = {}
    for name in args.seeds.split(","):
        if name == "getup":
            for part in args.track.split(","):
                period, lead = (float(x) for x in part.split(":"))
                out[f"getup@{period:g}s+{lead:g}s"] = getup_goals(
                    cfg, period, lead, args.track_speed
                )
        elif name == "paper":
            out["paper"] = [
                int(encode((a, b, c, d, -e, f))) for a, b, c, d, e, f in PAPER_13
            ]
        elif name == "previous":
            out["previous"] = list(PREVIOUS_14)
        elif name:
            raise SystemExit(f"search_standup: unknown seed {name!r}")
    for i, text in enumerate(args.seed_sequence or []):
        out[f"given{i}"] = [int(x) for x in text.split(",")]
    return out


# ---------------------------------------------------------------- finishes
class Statics:
    """Centre of mass over the feet for goal postures on the lattice (feet flat)."""

    def __init__(self, step_rad: float):
        self.m = load_model()
        self.s = robot_spec(self.m)
        self.d = mujoco.MjData(self.m)
        self.step = step_rad
        self.feet = [self.m.body(n).id for n in ("right_foot", "left_foot")]
        self.cache: dict[tuple, float] = {}

    def com_offset(self, units: tuple) -> float:
        if units not in self.cache:
            m, d, s = self.m, self.d, self.s
            d.qpos[:] = m.qpos0
            d.qpos[3:7] = (1, 0, 0, 0)
            q = np.zeros(18)
            for g, u in enumerate(units):
                q[s.group_joint[g]] = u * self.step
            d.qpos[s.qpos_adr] = q
            mujoco.mj_kinematics(m, d)
            flat = d.xmat[self.feet[0]].reshape(3, 3).T  # rotate so the feet lie flat
            com = flat @ d.subtree_com[s.torso_body]
            feet = flat @ (0.5 * (d.xpos[self.feet[0]] + d.xpos[self.feet[1]]))
            self.cache[units] = float(com[0] - feet[0])
        return self.cache[units]


def finishes(statics: Statics, start: tuple, bound: float, most: int, rng):
    """Shortest lattice paths start -> 0 whose postures keep |COM offset| ≤ bound."""
    lo = [min(0, u) - 1 for u in start]
    hi = [max(0, u) + 1 for u in start]
    ok = {
        u
        for u in itertools.product(*[range(a, b + 1) for a, b in zip(lo, hi)])
        if abs(statics.com_offset(u)) <= bound
    }
    ok.add(start)
    goal = (0,) * 6
    if goal not in ok:
        return []
    moves = [m for m in itertools.product((-1, 0, 1), repeat=6) if any(m)]
    dist = {goal: 0}
    todo = deque([goal])
    while todo:
        u = todo.popleft()
        for m in moves:
            w = tuple(a + b for a, b in zip(u, m))
            if w in ok and w not in dist:
                dist[w] = dist[u] + 1
                todo.append(w)
    if start not in dist:
        return []
    paths = [[start]]
    for _ in range(dist[start]):
        paths = [
            p + [w]
            for p in paths
            for m in moves
            if (w := tuple(a + b for a, b in zip(p[-1], m))) in dist
            and dist[w] == dist[p[-1]] - 1
        ]
        if len(paths) > 50 * most:
            paths = [paths[i] for i in rng.choice(len(paths), 50 * most, False)]
    if len(paths) > most:
        paths = [paths[i] for i in rng.choice(len(paths), most, False)]
    return [
        [int(encode(tuple(b - a for a, b in zip(x, y)))) for x, y in zip(p, p[1:])]
        for p in paths
    ]


# ----------------------------------------------------------------- scoring
_CFG: motion.MotionConfig | None = None


def _init(cfg_dict):
    global _CFG
    _CFG = motion.MotionConfig.from_dict(cfg_dict)


def _play(job):
    from mjx_standup.sim.cpu import CpuStandup

    seq, seed, noise, friction, trace = job
    env = CpuStandup(joint_noise=noise, friction=friction, seed=seed, motion_cfg=_CFG)
    upright = []
    out = task.RUNNING
    for a in seq:
        out = env.step(a)
        if trace:
            xmat = env.data.xmat[env.spec.torso_body].reshape(3, 3)
            h = env.data.qpos[2] / env.spec.standing_height
            upright.append(bool(xmat[2, 2] > task.UPRIGHT_COS and h > 0.85))
        if out != task.RUNNING:
            break
    return out, env.steps, upright


def robots(n, noise_deg, friction, seed):
    rng = np.random.default_rng(seed)
    out = [(int(rng.integers(2**31 - 1)), 0.0, 1.0)]
    for _ in range(n - 1):
        f = float(rng.uniform(1 - friction, 1 + friction))
        out.append((int(rng.integers(2**31 - 1)), math.radians(noise_deg), f))
    return out


def score(pool, cands, bots, trace=False):
    jobs = [(c, s, n, f, trace) for c in cands for (s, n, f) in bots]
    res = pool.map(_play, jobs, chunksize=max(1, len(jobs) // (8 * os.cpu_count())))
    k = len(bots)
    rows = []
    for i, c in enumerate(cands):
        r = res[i * k : (i + 1) * k]
        rows.append(
            dict(
                sequence=c,
                unperturbed_goal=r[0][0] == task.GOAL,
                goals=sum(o == task.GOAL for o, _, _ in r),
                robots=k,
                upright=r[0][2],
            )
        )
    return rows


def rank(rows):
    """Best first: goal unperturbed, most goals, fewest actions, then the ids."""
    rows = sorted(rows, key=lambda r: r["sequence"])
    return sorted(
        rows,
        key=lambda r: (not r["unperturbed_goal"], -r["goals"], len(r["sequence"])),
    )


def without_nulls(seq):
    variants = [[a for a in seq if a != C.NULL_ACTION]]
    variants += [
        seq[:i] + seq[i + 1 :] for i, a in enumerate(seq) if a == C.NULL_ACTION
    ]
    return variants


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="getup,paper,previous")
    ap.add_argument("--seed-sequence", action="append", help="ids, comma-separated")
    ap.add_argument("--track", default="0.15:0.1,0.2:0.1,0.25:0.1,0.2:0")
    ap.add_argument("--track-speed", type=float, default=3.0, help="rad/s")
    ap.add_argument("--com-bound", type=float, default=0.04)
    ap.add_argument("--waits", type=int, default=0, help="nulls after each move")
    ap.add_argument("--finishes", type=int, default=200, help="per cut, at most")
    ap.add_argument("--robots", type=int, default=16)
    ap.add_argument("--verify", type=int, default=64, help="robots per level")
    ap.add_argument("--verify-levels", default="2:0.2,5:0.4", help="noise°:friction")
    ap.add_argument("--top", type=int, default=5)
    ap.add_argument("--noise", type=float, default=2.0)
    ap.add_argument("--friction", type=float, default=0.2)
    ap.add_argument("--periods", type=int, default=motion.MotionConfig.periods)
    ap.add_argument("--speed", type=float, default=motion.MotionConfig.speed)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--processes", type=int, default=os.cpu_count())
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    try:
        cfg = motion.MotionConfig(periods=args.periods, speed=args.speed)
    except ValueError as e:
        raise SystemExit(f"search_standup: {e}") from None
    rng = np.random.default_rng(args.seed)
    t0 = time.perf_counter()
    statics = Statics(cfg.step_rad)
    bots = robots(args.robots, args.noise, args.friction, args.seed)
    seed_seqs = seeds(args, cfg)
    ctx = mp.get_context("spawn")
    with ctx.Pool(args.processes, _init, (cfg.to_dict(),)) as pool:
        # 1. Each seed, unperturbed: where does it first stand upright?
        traced = score(pool, list(seed_seqs.values()), bots[:1], trace=True)
        cands = {tuple(s) for s in seed_seqs.values()}
        cuts = {}
        for (name, seq), row in zip(seed_seqs.items(), traced):
            ups = [i + 1 for i, u in enumerate(row["upright"]) if u]
            cuts[name] = ups[:3]
            for cut in ups[:3]:
                units = tuple(int(x) for x in sum(decode(a) for a in seq[:cut]))
                for fin in finishes(statics, units, args.com_bound, args.finishes, rng):
                    waits = [C.NULL_ACTION] * args.waits
                    tail = [x for a in fin for x in [a, *waits]]
                    cands.add(tuple(seq[:cut] + tail))
        print(f"seeds {list(seed_seqs)}; upright after steps {cuts}; "
              f"{len(cands)} candidates", flush=True)  # fmt: skip
        rows = rank(score(pool, [list(c) for c in sorted(cands)], bots))
        # 2. The best, with their null actions dropped.
        more = {
            tuple(v) for r in rows[: args.top] for v in without_nulls(r["sequence"])
        }
        more -= cands
        if more:
            rows = rank(rows + score(pool, [list(c) for c in sorted(more)], bots))
        # 3. The best few on more robots, at each level of --verify-levels.
        top = [r["sequence"] for r in rows[: args.top]]
        best = [dict(sequence=c, unperturbed_goal=True, goals=0, robots=0) for c in top]
        for k, (noise, friction) in enumerate(parse_levels(args.verify_levels)):
            big = robots(args.verify, noise, friction, args.seed + 1 + k)
            for b, r in zip(best, score(pool, top, big)):
                b["unperturbed_goal"] &= r["unperturbed_goal"]
                b["goals"] += r["goals"]
                b["robots"] += r["robots"]
                b[f"goal_rate_{noise:g}deg_{friction:g}"] = r["goals"] / r["robots"]
        best = rank(best)
    for r in rows + best:
        r.pop("upright", None)
    report = dict(
        date=time.strftime("%Y-%m-%d"),
        seconds=round(time.perf_counter() - t0, 1),
        config=vars(args),
        motion=cfg.to_dict(),
        seeds=seed_seqs,
        upright_after=cuts,
        candidates=len(rows),
        screened=rows[: 4 * args.top],
        verified=best,
    )
    for r in best:
        print(f"{r['goals']}/{r['robots']} goal, unperturbed "
              f"{'goal' if r['unperturbed_goal'] else 'NOT goal'}: "
              f"{r['sequence']}", flush=True)  # fmt: skip
    if args.out:
        with open(args.out, "w") as f:
            json.dump(report, f, indent=1)


if __name__ == "__main__":
    main()

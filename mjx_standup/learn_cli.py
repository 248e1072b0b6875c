"""`mjx-standup statespace` and `mjx-standup learn`: the learn/ half on a run directory.

`statespace` writes RUN/config.json (the full pipe config, the seed, the versions) and
RUN/states.npz (plain arrays: vectors, special ids, grid bounds and cells, the
initial id, the goal vector), each atomically. An existing states.npz is never
overwritten without --force. `learn` runs batched Q-learning in RUN (see
learn/run.py for the files), with a progress line per batch and a summary; an
interrupted run continues with --resume.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time


def _progress(total_prefixes):
    start = time.perf_counter()

    def report(t, c, n_chunks):
        done = t * n_chunks + c + 1
        total = total_prefixes * n_chunks
        rate = done / max(time.perf_counter() - start, 1e-9)
        bar = "#" * int(30 * done / total)
        print(
            f"\r  prefix {t + 1}/{total_prefixes} [{bar:<30}] {done}/{total} batches "
            f"({rate:.2f}/s)",
            end="",
            file=sys.stderr,
            flush=True,
        )
        if done == total:
            print(file=sys.stderr)

    return report


def _action_list(text: str) -> tuple[int, ...]:
    try:
        ids = tuple(int(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"not a list of action ids: {text!r} (e.g. 475,579,12)"
        ) from None
    if not ids or min(ids) < 0 or max(ids) > 728:
        raise argparse.ArgumentTypeError(f"action ids must be in 0..728: {text!r}")
    return ids


def cmd_statespace(args) -> int:
    from mjx_standup.cli import UserError
    from mjx_standup.learn import pipe

    cfg = pipe.PRESETS[args.preset]
    overrides = {
        k: v
        for k, v in dict(
            seed=args.seed,
            repetitions=args.repetitions,
            chunk=args.chunk,
            prefixes=args.prefixes,
            actions=args.actions,
        ).items()
        if v is not None
    }
    cfg = dataclasses.replace(cfg, **overrides)
    try:
        cfg.validate()
    except ValueError as e:
        raise UserError(str(e)) from None
    states = os.path.join(args.out, "states.npz")
    if os.path.exists(os.path.join(args.out, "checkpoint.npz")):
        raise UserError(
            f"{args.out} holds a learning run on its states; use a new directory"
        )
    if os.path.exists(states) and not args.force:
        raise UserError(f"{states} exists (use --force to replace it)")
    if os.path.exists(args.out) and not os.path.isdir(args.out):
        raise UserError(f"--out {args.out} is not a directory")
    os.makedirs(args.out, exist_ok=True)

    import jax
    import mujoco

    from mjx_standup.sim.cpu_batch import make_env

    env = make_env()
    device = (
        f"MuJoCo C, {os.cpu_count()} threads"
        if env.backend == "mujoco"
        else f"MJX on {jax.devices()[0]}"
    )
    config = dict(
        command="statespace",
        preset=args.preset,
        pipe=dataclasses.asdict(cfg),
        backend=env.backend,
        motion=env.motion.to_dict(),
        versions=dict(jax=jax.__version__, mujoco=mujoco.__version__),
        device=device,
        date=time.strftime("%Y-%m-%d %H:%M:%S"),
    )
    print(
        f"pipe '{args.preset}': {cfg.prefixes} prefixes x "
        f"{len(cfg.action_ids())} actions x {cfg.repetitions} repetitions "
        f"on {config['device']}",
        file=sys.stderr,
    )
    result = pipe.generate(cfg, env, progress=_progress(cfg.prefixes))
    pipe.save(result, states)
    config["result"] = dict(
        states=result.n_states,
        ordinary_states=result.n_states - 4,
        samples=result.samples,
        kept=result.kept,
        seconds=result.seconds,
    )
    tmp = os.path.join(args.out, f"config.json.tmp{os.getpid()}")
    with open(tmp, "w") as f:
        json.dump(config, f, indent=1)
    os.replace(tmp, os.path.join(args.out, "config.json"))
    r = config["result"]
    if args.json:
        print(json.dumps(r))
        return 0
    print(
        f"{r['samples']} rollouts, {r['kept']} kept (not fallen or collided) -> "
        f"{r['ordinary_states']} states + 4 special = {r['states']} "
        f"(paper: 17,614 + 4), {r['seconds']:.1f} s\n"
        f"written: {states}, {os.path.join(args.out, 'config.json')}"
    )
    return 0


LEARN_PRESETS = {
    # The demo's: noise-free like the tiny pipe, a few minutes on the 2-core CPU.
    "tiny": dict(
        episodes=96,
        batch=16,
        max_steps=16,
        joint_noise_deg=0.0,
        counts_capacity=1 << 16,
    ),
    # The demo's default: enough noise-free episodes that the counts of the
    # scripted path outgrow the pseudo-counts (MuJoCo C, a few minutes on 2 cores).
    "demo": dict(
        episodes=2048,
        batch=64,
        max_steps=20,
        joint_noise_deg=0.0,
        counts_capacity=1 << 18,
    ),
    "paper": dict(episodes=100_000, batch=4096, max_steps=30),
}


def cmd_learn(args) -> int:
    from mjx_standup.cli import UserError
    from mjx_standup.learn import loop
    from mjx_standup.learn import run as R

    values = dict(LEARN_PRESETS[args.preset])
    for name in ("episodes", "batch", "max_steps", "seed", "checkpoint_every"):
        v = getattr(args, name)
        if v is not None:
            values[name] = v
    if args.noise is not None:
        values["joint_noise_deg"] = args.noise
    if args.step_reward is not None:
        values["rewards"] = loop.Rewards(step=args.step_reward)
    cfg = loop.LearnConfig(**values)
    try:
        cfg.validate()
    except ValueError as e:
        raise UserError(str(e)) from None
    start = time.perf_counter()

    def progress(done, total, line):
        o = line["outcomes"]
        mix = " ".join(f"{k} {v}" for k, v in o.items() if v)
        bar = "#" * int(30 * done / total)
        print(
            f"\r  [{bar:<30}] batch {done}/{total}  episodes {line['episodes']}  "
            f"{mix}  return {line['mean_return']:.1f}  "
            f"{line['episodes_per_s']:.1f} ep/s   ",
            end="\n" if done == total else "",
            file=sys.stderr,
            flush=True,
        )

    try:
        out = R.learn(args.out, cfg, resume=args.resume, progress=progress)
    except R.RunError as e:
        raise UserError(str(e)) from None
    seconds = time.perf_counter() - start
    with open(os.path.join(args.out, "metrics.jsonl")) as f:
        lines = [json.loads(x) for x in f if x.strip()]
    totals = {}
    for ln in lines:
        for k, v in ln["outcomes"].items():
            totals[k] = totals.get(k, 0) + v
    summary = dict(
        batches=out["batches"],
        episodes=sum(sum(ln["outcomes"].values()) for ln in lines),
        outcomes=totals,
        seconds=seconds,
        counts_rows=lines[-1]["counts_rows"] if lines else 0,
        counts_overflow=lines[-1]["counts_overflow"] if lines else 0.0,
    )
    if args.json:
        print(json.dumps(summary))
        return 0
    n = max(summary["episodes"], 1)
    mix = ", ".join(f"{k} {v} ({100 * v / n:.1f} %)" for k, v in totals.items())
    print(
        f"{summary['episodes']} episodes in {summary['batches']} batches, "
        f"{seconds:.1f} s this call\n"
        f"  outcomes: {mix}\n"
        f"  counts: {summary['counts_rows']} (s, a, s') rows, "
        f"{summary['counts_overflow']:g} observations over capacity\n"
        f"  written: {args.out}/q.npy, counts.npz, metrics.jsonl, checkpoint.npz"
    )
    return 0


# The names of learn.pipe.PRESETS, spelled out: building the parser must not import
# the simulator (MuJoCo picks its GL platform when first imported, and `scripted
# --render` sets it only once it knows it renders). tests/test_learn_pipe.py checks.
PIPE_PRESETS = ("demo", "paper", "tiny")


def add_commands(sub) -> None:
    s = sub.add_parser("statespace", help="generate the pipe state space (learn/)")
    s.add_argument("--out", required=True, metavar="RUN", help="run directory")
    s.add_argument("--preset", choices=PIPE_PRESETS, default="tiny")
    s.add_argument("--seed", type=int)
    s.add_argument("--repetitions", type=int)
    s.add_argument("--chunk", type=int, help="robots per batched step")
    s.add_argument(
        "--prefixes", type=int, help="prefix lengths 0..N-1 of the scripted sequence"
    )
    s.add_argument(
        "--actions",
        type=_action_list,
        metavar="IDS",
        help="comma-separated increment ids to branch into (default: the preset's)",
    )
    s.add_argument("--force", action="store_true", help="replace RUN/states.npz")
    s.add_argument("--json", action="store_true")
    s.set_defaults(func=cmd_statespace)

    r = sub.add_parser("learn", help="batched ε-greedy Q-learning in a run (learn/)")
    r.add_argument("--out", required=True, metavar="RUN", help="run directory")
    r.add_argument("--preset", choices=sorted(LEARN_PRESETS), default="tiny")
    r.add_argument("--episodes", type=int)
    r.add_argument("--batch", type=int, help="robots in lockstep")
    r.add_argument("--max-steps", type=int, dest="max_steps")
    r.add_argument("--seed", type=int)
    r.add_argument(
        "--noise", type=float, help="initial joint noise of every episode, degrees"
    )
    r.add_argument(
        "--step-reward",
        type=float,
        dest="step_reward",
        help="reward of an ordinary step (paper +1, the reference −1)",
    )
    r.add_argument(
        "--checkpoint-every",
        type=int,
        dest="checkpoint_every",
        help="batches between checkpoints (10)",
    )
    r.add_argument("--resume", action="store_true", help="continue RUN")
    r.add_argument("--json", action="store_true")
    r.set_defaults(func=cmd_learn)

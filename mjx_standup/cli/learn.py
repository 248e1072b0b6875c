"""`mjx-standup statespace` and `mjx-standup learn`: the learn/ half on a run directory.

`statespace` writes RUN/config.json (the full pipe config, the seed, the versions)
and RUN/states.npz; an existing states.npz is never overwritten without --force,
and an interrupted call continues with --resume (RUN/pipe_parts.npz).
`learn` runs batched Q-learning in RUN (learn/run.py lists its files), with a
progress line per batch and a summary; an interrupted run continues with --resume.
The work is `pipeline.statespace` and `pipeline.learn`.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time

from mjx_standup.cli.args import (
    MAX_EPISODES,
    PRESET_NAMES,
    action_list,
    count,
    fault,
    finite,
    nonnegative,
    seed,
    unit,
    whole,
)


def pipe_progress(total_prefixes):
    """A progress bar over the pipe's prefixes × chunks, on stderr."""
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


def learn_progress(done, total, line):
    """A progress bar over learning batches with the outcome mix, on stderr."""
    o = line["outcomes"]
    mix = " ".join(f"{k} {v}" for k, v in o.items() if v)
    bar = "#" * int(30 * done / total)
    # A hybrid batch: each half's seconds, to pick --mjx-share by.
    split = line.get("split") or {}
    halves = (
        f"  MJX {split['mjx_s']:.1f} s | C {split['mujoco_s']:.1f} s"
        if split.get("mjx_robots") and split.get("mujoco_robots")
        else ""
    )
    if halves and split.get("tail_robots"):  # the MJX half's tail, on C after it
        halves = halves.replace(
            " |", f" + {split['tail_robots']} on C {split['tail_s']:.1f} s |"
        )
    # The longest episode's actions: an MJX batch lasts until it ends.
    longest = f"  longest {line['longest']}" if "longest" in line else ""
    print(
        f"\r  [{bar:<30}] batch {done}/{total}  episodes {line['episodes']}  "
        f"{mix}  return {line['mean_return']:.1f}{longest}  "
        f"{line['episodes_per_s']:.1f} ep/s{halves}   ",
        end="\n" if done == total else "",
        file=sys.stderr,
        flush=True,
    )


def _announce(text: str) -> None:
    print(text, file=sys.stderr)


def cmd_statespace(args) -> int:
    from mjx_standup import pipeline, presets

    cfg = presets.get(args.preset).pipe
    overrides = {
        k: v
        for k, v in dict(
            seed=args.seed,
            repetitions=args.repetitions,
            chunk=args.chunk,
            prefixes=args.prefixes,
            actions=args.actions,
            far_first=False if args.goal_first else None,
            fault=args.fault,
        ).items()
        if v is not None
    }
    cfg = dataclasses.replace(cfg, **overrides)
    r = pipeline.statespace(
        args.out,
        cfg,
        preset=args.preset,
        force=args.force,
        resume=args.resume,
        progress=pipe_progress(cfg.prefixes),
        announce=_announce,
    )
    if args.json:
        print(json.dumps(r))
        return 0
    print(
        f"{r['samples']} rollouts, {r['kept']} kept (not fallen or collided) -> "
        f"{r['ordinary_states']} states + 4 special = {r['states']} "
        f"(paper: 17,614 + 4), {r['seconds']:.1f} s\n"
        f"written: {args.out}/states.npz, {args.out}/config.json"
    )
    return 0


def _given(args) -> dict:
    """The LearnConfig fields set by options on the command line."""
    from mjx_standup.learn import loop

    values = {}
    for name in ("episodes", "batch", "max_steps", "seed", "checkpoint_every",
                 "slots", "warm_episodes", "fault"):  # fmt: skip
        v = getattr(args, name)
        if v is not None:
            values[name] = v
    if args.noise is not None:
        values["joint_noise_deg"] = args.noise
    if args.step_reward is not None:
        values["rewards"] = loop.Rewards(step=args.step_reward)
    if args.decay_every is not None:
        values["decay_every"] = args.decay_every or None
    if args.epsilon_action_decay is not None:
        values["epsilon_action_decay"] = args.epsilon_action_decay
    for name in ("record_prefix", "warm_counts", "lockstep"):
        if getattr(args, name):
            values[name] = True
    return values


def cmd_learn(args) -> int:
    from mjx_standup import pipeline, presets

    given = _given(args)
    cfg = dataclasses.replace(presets.get(args.preset).learn, **given)
    summary = pipeline.learn(
        args.out,
        cfg,
        resume=args.resume,
        progress=learn_progress,
        expect=given if args.resume else None,
        force=args.force,
    )
    if args.json:
        print(json.dumps(summary))
        return 0
    n = max(summary["episodes"], 1)
    totals = summary["outcomes"]
    mix = ", ".join(f"{k} {v} ({100 * v / n:.1f} %)" for k, v in totals.items())
    print(
        f"{summary['episodes']} episodes in {summary['batches']} batches, "
        f"{summary['seconds']:.1f} s this call\n"
        f"  outcomes: {mix}\n"
        f"  counts: {summary['counts_rows']} (s, a, s') rows, "
        f"{summary['counts_overflow']:g} observations over capacity\n"
        f"  written: {args.out}/q.npy, counts.npz, metrics.jsonl, checkpoint.npz"
    )
    return 0


def add_commands(sub) -> None:
    s = sub.add_parser("statespace", help="generate the pipe state space (learn/)")
    s.add_argument("--out", required=True, metavar="RUN", help="run directory")
    s.add_argument("--preset", choices=PRESET_NAMES, default="tiny")
    s.add_argument("--seed", type=seed)
    s.add_argument("--repetitions", type=count(10_000))
    s.add_argument("--chunk", type=count(), help="robots per batched step")
    s.add_argument(
        "--prefixes",
        type=whole,
        help="prefix lengths 0..N-1 of the scripted sequence",
    )
    s.add_argument(
        "--actions",
        type=action_list,
        metavar="IDS",
        help="comma-separated increment ids to branch into (default: the preset's)",
    )
    s.add_argument(
        "--goal-first",
        action="store_true",
        help="map a state near the goal to goal even when it is far from every "
        "stored state (the reference: far wins)",
    )
    s.add_argument(
        "--fault",
        type=fault,
        metavar="SPEC",
        help="the robots' fault, e.g. actuator:left_elbow (default none): a pipe "
        "of a faulty robot, to learn again on it (docs/COMMANDS.md)",
    )
    s.add_argument("--force", action="store_true", help="replace RUN/states.npz")
    s.add_argument(
        "--resume",
        action="store_true",
        help="continue an interrupted call from the parts it left in "
        "RUN/pipe_parts.npz (same options; without: start afresh)",
    )
    s.add_argument("--json", action="store_true")
    s.set_defaults(func=cmd_statespace)

    r = sub.add_parser("learn", help="batched ε-greedy Q-learning in a run (learn/)")
    r.add_argument("--out", required=True, metavar="RUN", help="run directory")
    r.add_argument("--preset", choices=PRESET_NAMES, default="tiny")
    r.add_argument("--episodes", type=count(MAX_EPISODES))
    r.add_argument("--batch", type=count(1_000_000), help="episodes learned from one Q")
    r.add_argument(
        "--slots",
        type=count(1_000_000),
        help="MJX robots that stream a batch's episodes (default: one an episode)",
    )
    r.add_argument(
        "--lockstep",
        action="store_true",
        help="MJX: one robot an episode, every action waiting for the slowest",
    )
    r.add_argument("--max-steps", type=count(1000), dest="max_steps")
    r.add_argument("--seed", type=seed)
    r.add_argument(
        "--noise", type=nonnegative, help="initial joint noise of every episode, °"
    )
    r.add_argument(
        "--step-reward",
        type=finite,
        dest="step_reward",
        help="reward of an ordinary step (paper +1, the reference −1)",
    )
    r.add_argument(
        "--decay-every",
        type=whole,
        dest="decay_every",
        help="episodes per α/ε decay (the paper: 40); 0: once per batch",
    )
    r.add_argument(
        "--epsilon-action-decay",
        type=unit,
        dest="epsilon_action_decay",
        help="ε × this per chosen action too (the reference's explorer: 0.999)",
    )
    r.add_argument(
        "--record-prefix",
        action="store_true",
        dest="record_prefix",
        help="record the scripted prefix steps in Q and M (the reference: not)",
    )
    r.add_argument(
        "--warm-counts",
        action="store_true",
        dest="warm_counts",
        help="add the warm-start transitions to M (the reference: Q only)",
    )
    r.add_argument(
        "--warm-episodes",
        type=count(1_000_000),
        dest="warm_episodes",
        help="scripted trajectories the warm start replays (the reference: 50; "
        "the paper preset 50, the others one batch)",
    )
    r.add_argument(
        "--checkpoint-every",
        type=count(),
        dest="checkpoint_every",
        help="batches between checkpoints (10)",
    )
    r.add_argument(
        "--fault",
        type=fault,
        metavar="SPEC",
        help="the robot's fault while it learns, e.g. actuator:left_elbow "
        "(default none; docs/COMMANDS.md)",
    )
    r.add_argument("--resume", action="store_true", help="continue RUN")
    r.add_argument(
        "--force", action="store_true", help="replace the results of an earlier run"
    )
    r.add_argument("--json", action="store_true")
    r.set_defaults(func=cmd_learn)

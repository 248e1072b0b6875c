"""How much evidence monitoring needs: seeds × episodes per iteration under a fault.

Monitors one fault for every number of episodes per iteration given, with --seeds
seeds each, all in one batch, and prints per episode count the mean and spread
over seeds of the last iteration's goal rate and of total-af, and how many
iterations the seeds ran.

    python -m sweeps.seeds_episodes --run runs/demo/learn --fault actuator:left_elbow \\
        --episodes 10 30 60 --seeds 3 --out runs/evidence

Writes OUT/table.csv and the monitoring run in OUT/monitor.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import os

import numpy as np

from mjx_standup import files, pipeline, presets
from mjx_standup.monitor import scenarios

ENDS = ("goal", "fallen", "collided", "far", "cap", "reset")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", required=True, help="a learned run")
    ap.add_argument("--out", required=True)
    ap.add_argument("--fault", default="action:top1")
    ap.add_argument("--episodes", type=int, nargs="+", default=[10, 30])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--schedule", default="total")
    ap.add_argument("--preset", choices=presets.NAMES, default="tiny",
                    help="monitoring settings (default: tiny)")  # fmt: skip
    ap.add_argument("--iterations", type=int)
    args = ap.parse_args(argv)

    cfg = presets.get(args.preset).monitor
    if args.iterations:
        cfg = dataclasses.replace(cfg, iterations=args.iterations)
    cases = scenarios([args.fault], [args.schedule], args.seeds, args.episodes)
    result = pipeline.monitor(args.run, os.path.join(args.out, "monitor"), cases, cfg)
    rows = []
    for e in args.episodes:
        runs = [result[sc.slug]["rows"] for sc in cases if sc.episodes == e]
        last = [r[-1] for r in runs if r]
        goal = np.array([x["goal"] / max(sum(x[k] for k in ENDS), 1) for x in last])
        af = np.array([x["total_af"] for x in last])
        rows.append(
            dict(
                episodes=e,
                seeds=len(last),
                iterations_mean=float(np.mean([len(r) for r in runs])),
                goal_rate_mean=float(goal.mean()),
                goal_rate_sd=float(goal.std(ddof=1)) if goal.size > 1 else 0.0,
                total_af_mean=float(af.mean()),
                total_af_sd=float(af.std(ddof=1)) if af.size > 1 else 0.0,
            )
        )
    with files.atomic(os.path.join(args.out, "table.csv"), "w") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]), lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    print(f"{args.fault} ({args.schedule}), {args.seeds} seeds")
    print("episodes  iterations  goal rate (sd)   total-af (sd)")
    for r in rows:
        print(
            f"{r['episodes']:>8}  {r['iterations_mean']:>10.1f}  "
            f"{r['goal_rate_mean']:.2f} ({r['goal_rate_sd']:.2f})      "
            f"{r['total_af_mean']:.3g} ({r['total_af_sd']:.2g})"
        )


if __name__ == "__main__":
    main()

"""Repair schedules compared under one fault: how fast each one stops, and where.

Every schedule (the reference monitor's `total`, the paper's δ schedule
0.2, 0.1, 0.05, 0.01, or any list of δ values) monitors the same fault on the same
learned run with the same seeds, in one batch. Prints one line per schedule:
iterations run, why it stopped, total before and after repair in the last
iteration, and the goal rate of the last iteration pooled over seeds.

    python -m sweeps.delta_schedules --run runs/demo/learn --fault action:top1 \\
        --schedules total paper 0.2 0.05,0.01 --out runs/deltas

Writes OUT/table.csv and the monitoring run in OUT/monitor.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import os

from mjx_standup import files, pipeline, presets
from mjx_standup.monitor import scenarios


def table(result: dict, cases) -> list[dict]:
    """One row per schedule, pooled over seeds."""
    rows = {}
    for sc in cases:
        r = result[sc.slug]
        row = rows.setdefault(
            sc.schedule,
            dict(schedule=sc.schedule, iterations=0, stops=set(), goal=0, episodes=0,
                 total_first=[], total_af_last=[]),
        )  # fmt: skip
        row["iterations"] = max(row["iterations"], len(r["rows"]))
        row["stops"].add(r["reason"])
        if r["rows"]:
            first, last = r["rows"][0], r["rows"][-1]
            row["goal"] += last["goal"]
            row["episodes"] += sum(
                last[k] for k in ("goal", "fallen", "collided", "far", "cap", "reset")
            )
            row["total_first"].append(first["total"])
            row["total_af_last"].append(last["total_af"])
    out = []
    for row in rows.values():
        n = len(row["total_first"]) or 1
        out.append(
            dict(
                schedule=row["schedule"],
                iterations=row["iterations"],
                stop="/".join(sorted(row["stops"])),
                total_first=sum(row["total_first"]) / n,
                total_af_last=sum(row["total_af_last"]) / n,
                goal_rate_last=row["goal"] / max(row["episodes"], 1),
            )
        )
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", required=True, help="a learned run")
    ap.add_argument("--out", required=True)
    ap.add_argument("--fault", default="action:top1")
    ap.add_argument("--schedules", nargs="+", default=["total", "paper"])
    ap.add_argument("--preset", choices=presets.NAMES, default="tiny",
                    help="monitoring settings (default: tiny)")  # fmt: skip
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--iterations", type=int)
    ap.add_argument("--episodes", type=int)
    args = ap.parse_args(argv)

    cfg = presets.get(args.preset).monitor
    for name in ("iterations", "episodes"):
        if getattr(args, name):
            cfg = dataclasses.replace(cfg, **{name: getattr(args, name)})
    cases = scenarios([args.fault], args.schedules, args.seeds)
    result = pipeline.monitor(args.run, os.path.join(args.out, "monitor"), cases, cfg)
    rows = table(result, cases)
    with files.atomic(os.path.join(args.out, "table.csv"), "w") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]), lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    print(f"{args.fault}, {args.seeds} seeds, {cfg.episodes} episodes/iteration")
    print(f"{'schedule':<24} {'its':>3} {'stop':<12} {'total':>9} {'→ af':>9} goal")
    for r in rows:
        print(
            f"{r['schedule']:<24} {r['iterations']:>3} {r['stop']:<12} "
            f"{r['total_first']:9.3g} {r['total_af_last']:9.3g} "
            f"{r['goal_rate_last']:.2f}"
        )


if __name__ == "__main__":
    main()

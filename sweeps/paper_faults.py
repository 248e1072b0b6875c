"""The paper's nine fault cases (§IV), each monitored with repair, pooled over seeds.

Learns first (the preset's pipe and learning run) unless --run names a learned
run, then monitors every case of `monitor.PAPER_FAULTS` for --seeds seeds in one
batch, and prints the summary table next to the paper's own verdicts:

    python -m sweeps.paper_faults --preset tiny --out runs/paper-faults
    python -m sweeps.paper_faults --preset paper --out runs/paper   # a GPU

Writes OUT/monitor/summary.md and .json, and per case iterations.csv and figures.
"""

from __future__ import annotations

import argparse
import dataclasses
import os

from mjx_standup import pipeline, presets
from mjx_standup.monitor import PAPER_FAULTS, scenarios


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", choices=presets.NAMES, default="tiny")
    ap.add_argument("--out", required=True)
    ap.add_argument("--run", help="a learned run (default: learn in OUT/learn)")
    ap.add_argument("--seeds", type=int, help="default: the preset's")
    ap.add_argument("--schedule", help="repair schedule (default: the preset's)")
    ap.add_argument("--iterations", type=int, help="default: the preset's")
    args = ap.parse_args(argv)

    preset = presets.get(args.preset)
    cfg = preset.monitor
    if args.iterations:
        cfg = dataclasses.replace(cfg, iterations=args.iterations)
    run = args.run or os.path.join(args.out, "learn")
    if args.run is None:
        pipeline.learned_run(run, preset)
    schedules = [args.schedule] if args.schedule else None
    if args.iterations:  # every case at the size asked for
        cases = scenarios(
            PAPER_FAULTS, schedules or preset.schedules, args.seeds or preset.seeds
        )
    else:  # each case at the preset's size for it
        cases = preset.scenarios(PAPER_FAULTS, schedules, args.seeds)
    out = os.path.join(args.out, "monitor")
    resume = os.path.exists(os.path.join(out, "checkpoint.npz"))
    pipeline.monitor(run, out, cases, cfg, resume=resume)
    with open(os.path.join(out, "summary.md")) as f:
        print(f.read())


if __name__ == "__main__":
    main()

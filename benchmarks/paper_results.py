"""The small files of a paper-scale GPU run, into the repository (issue 12, item 6).

`benchmarks/gpu_paper.sh paper` leaves a run directory (`runs/gpu`, packed as
`results.tar.gz`, large arrays left out) holding the learning run (`learn/`) and the
sweep (`sweep/monitor/`). This copies what a reader needs and nothing large into
`--out` (default docs/results/paper): the sweep's summary (markdown and JSON), its
config, every scenario's iterations (CSV, JSONL) and figures, the learning run's
config and per-batch metrics, the call's table of numbers against targets, and a
README.md that says when, on what, with which command, and how complete the run
is (iterations done against planned, scenarios stopped).

    python -m benchmarks.paper_results RUN_DIR --command "bash ..." --date 2026-12-19
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import shutil
import sys

from benchmarks.paper_table import learning_rate, other_step_ms, read_jsonl

SCENARIO_FILES = ("iterations.csv", "iterations.jsonl", "outcomes.png",
                  "probabilities.png")  # fmt: skip


def progress(monitor: str) -> dict:
    """Iterations done and planned, scenarios stopped, from a sweep's files."""
    cfg = json.load(open(os.path.join(monitor, "config.json")))
    planned = done = stopped = 0
    scenarios = cfg.get("scenarios") or []
    for d in sorted(glob.glob(os.path.join(monitor, "*", "iterations.jsonl"))):
        rows = read_jsonl(d)
        done += len(rows)
        stopped += bool(rows and rows[-1].get("stop"))
    for s in scenarios:
        planned += s.get("iterations") or cfg["monitor"]["iterations"]
    return dict(scenarios=len(scenarios), stopped=stopped, iterations_done=done,
                iterations_planned=planned)  # fmt: skip


def learning(learn: str) -> dict:
    rows = read_jsonl(os.path.join(learn, "metrics.jsonl"))
    last = rows[-1]["outcomes"] if rows else {}
    episodes, rate = learning_rate(rows)
    try:
        cfg = json.load(open(os.path.join(learn, "config.json")))
    except (OSError, ValueError):
        cfg = {}
    return dict(
        batches=len(rows),
        episodes=episodes,
        episodes_per_s=rate,
        last_batch_goal_rate=last.get("goal", 0) / max(sum(last.values()), 1),
        pipe=cfg.get("result") or {},
        pipe_device=cfg.get("device"),
        pipe_date=cfg.get("date"),
        device=cfg.get("learn_device"),
        backend=cfg.get("learn_backend"),
        timestep=cfg.get("learn_timestep") or cfg.get("timestep"),
    )


def _where(lrn: dict) -> list[str]:
    """Where the pipe and the learning ran, and the physics step when it is not the
    model's 2 ms, from the learning run's config.json."""
    out = []
    pipe = lrn["pipe"]
    if pipe.get("states"):
        out.append(
            f"Pipe: {pipe['states']:,} states from {pipe.get('samples', 0):,} "
            f"rollouts in {pipe.get('seconds', 0):.1f} s on {lrn['pipe_device']} "
            f"({lrn['pipe_date']})."
        )
    ms = other_step_ms(lrn["timestep"])
    if ms is not None:
        out.append(
            f"Physics step {ms:g} ms (`--timestep`, an option: docs/PROTOCOL.md, "
            "row 17)."
        )
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", help="the unpacked run directory (runs/gpu)")
    ap.add_argument("--out", default="docs/results/paper")
    ap.add_argument("--command", required=True, help="the command(s) that ran")
    ap.add_argument("--date", required=True)
    ap.add_argument("--note", default="", help="a paragraph on the run's provenance")
    args = ap.parse_args(argv)
    monitor = os.path.join(args.run, "sweep", "monitor")
    learn = os.path.join(args.run, "learn")
    for need in (
        os.path.join(monitor, "summary.md"),
        os.path.join(learn, "metrics.jsonl"),
    ):
        if not os.path.exists(need):
            print(f"paper_results: error: {need} is missing", file=sys.stderr)
            return 2
    os.makedirs(args.out, exist_ok=True)
    for name in ("summary.md", "summary.json", "config.json"):
        if os.path.exists(os.path.join(monitor, name)):
            shutil.copy(os.path.join(monitor, name), os.path.join(args.out, name))
    for d in sorted(glob.glob(os.path.join(monitor, "*", ""))):
        slug = os.path.basename(os.path.dirname(d))
        os.makedirs(os.path.join(args.out, "scenarios", slug), exist_ok=True)
        for name in SCENARIO_FILES:
            if os.path.exists(os.path.join(d, name)):
                dst = os.path.join(args.out, "scenarios", slug, name)
                shutil.copy(os.path.join(d, name), dst)
    os.makedirs(os.path.join(args.out, "learn"), exist_ok=True)
    for name in ("config.json", "metrics.jsonl"):
        shutil.copy(os.path.join(learn, name), os.path.join(args.out, "learn", name))
    table = os.path.join(args.run, "table.md")
    cfg = json.load(open(os.path.join(monitor, "config.json")))
    prog, lrn = progress(monitor), learning(learn)
    complete = prog["iterations_done"] >= prog["iterations_planned"] or (
        prog["stopped"] == prog["scenarios"]
    )
    lines = [
        "# The paper's sweep at full scale" + ("" if complete else " (partial)"),
        "",
        f"Sweep run {args.date} on {cfg.get('device')} (simulation backend "
        f"{cfg.get('backend')}); versions {json.dumps(cfg.get('versions'))}.",
        "",
        "```",
        args.command,
        "```",
        "",
        *_where(lrn),
        f"Learning: {lrn['episodes']:,} episodes in {lrn['batches']} batches, "
        f"{lrn['episodes_per_s']:.1f} episodes/s"
        + (f" on {lrn['backend']} ({lrn['device']})" if lrn["backend"] else "")
        + f"; goal rate of the last batch {lrn['last_batch_goal_rate']:.3f}.",
        f"Sweep: {prog['scenarios']} scenarios, {prog['iterations_done']} of at most "
        f"{prog['iterations_planned']} scenario-iterations run, {prog['stopped']} "
        "scenarios stopped by their rule"
        + (
            "."
            if complete
            else "; the run was cut off before the end, so rows "
            "are of the iterations it reached."
        ),  # fmt: skip
        *(["", args.note.strip()] if args.note.strip() else []),
        "",
        open(os.path.join(monitor, "summary.md")).read().strip(),
        "",
    ]
    if os.path.exists(table):
        lines += ["## The call's numbers against issue 12's targets", "",
                  open(table).read().strip(), ""]  # fmt: skip
    lines += [
        "Files: `summary.*`, `config.json` (the sweep), `scenarios/<case>/` "
        "(iterations and figures), `learn/` (learning config and metrics)."
    ]
    with open(os.path.join(args.out, "README.md"), "w") as f:
        f.write("\n".join(lines) + "\n")
    print(f"wrote {args.out}/README.md ({'complete' if complete else 'partial'})")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Issue 12's table from one GPU call's run directory: each row's number against
its target, in one JSON.

Reads what `benchmarks/gpu_paper.sh` leaves in `runs/gpu` (any subset; a row whose
files are absent reads "not measured"):
- MJX physics steps/s of the scripted stand-up: `bench_sim_<dtype>.json` (MJX and
  MuJoCo C in one run) or `levers.jsonl` (variant `f32`/`f64`) with `c4096.json`;
  target ≥ 10× MuJoCo C on the same host's cores and ≥ 3M;
- the paper pipe: `<run>/config.json` of every run directory with one (its
  `result.seconds`, the backend it ran on); target ≤ 60 s;
- learning: `<run>/metrics.jsonl` (episodes over the batches' seconds) of every
  run directory; target 100K episodes ≤ 5 min, ≥ 333.3 episodes/s;
- the sweep: `<run>/**/iterations.jsonl` (each iteration's wall seconds, shared by
  the scenarios it played, summed; and its check + repair seconds over the
  scenarios it checked), projected to the configured iterations where
  scenarios were still running; target the paper's whole sweep (27 scenarios ×
  10 iterations × 50 episodes) ≤ 600 s;
- check + repair per scenario-iteration: `sweep_verify_*.json` (batched, warm);
  target ≤ 1 s.

    python -m benchmarks.paper_table runs/gpu --out runs/gpu/table.json
"""

from __future__ import annotations

import argparse
import glob
import json
import math
import os
import sys

PHYSICS_TARGET = 3e6  # and ≥ 10× MuJoCo C on the host's cores
PIPE_TARGET_S = 60.0
LEARN_TARGET = 100_000 / 300  # episodes/s: 100K episodes in 5 minutes
SWEEP_TARGET_S = 600.0
VERIFY_TARGET_S = 1.0


def _load(path):
    try:
        with open(path) as f:
            return json.load(f)
    except (OSError, ValueError):
        return None


def read_jsonl(path) -> list[dict]:
    """The JSON lines of a file ([] when it is missing or unreadable)."""
    try:
        with open(path) as f:
            return [json.loads(x) for x in f if x.strip()]
    except (OSError, ValueError):
        return []


def _row(name, value, unit, target, higher_is_better, **extra):
    """A table row; `gap` is how many times short of the target (1 = met)."""
    if value is None:
        return dict(row=name, today=None, unit=unit, target=target, met=None,
                    gap=None, note="not measured", **extra)  # fmt: skip
    met = value >= target if higher_is_better else value <= target
    gap = 1.0 if met else (target / value if higher_is_better else value / target)
    return dict(row=name, today=value, unit=unit, target=target, met=bool(met),
                gap=gap, **extra)  # fmt: skip


def physics_rows(run: str) -> list[dict]:
    out = []
    for dtype in ("float64", "float32"):
        d = _load(os.path.join(run, f"bench_sim_{dtype}.json"))
        for r in (d or {}).get("rows", []):
            if "mjx_physics_steps_s" not in r or "c_physics_steps_s" not in r:
                continue
            c = r["c_physics_steps_s"]
            out.append(_row(
                f"MJX physics steps/s, scripted stand-up, batch {r['batch']}, {dtype}",
                r["mjx_physics_steps_s"], "steps/s",
                max(PHYSICS_TARGET, 10 * c), True,
                mujoco_c=c, mjx_over_c=r["mjx_physics_steps_s"] / c,
                computed=r.get("mjx_computed_steps_s"), device=d.get("device"),
                source=f"bench_sim_{dtype}.json",
            ))  # fmt: skip
    levers = read_jsonl(os.path.join(run, "levers.jsonl"))
    cpeer = _load(os.path.join(run, "c4096.json"))
    c = None
    if cpeer and cpeer.get("rows"):
        c = cpeer["rows"][0].get("c_physics_steps_s")
    for r in levers:
        if r.get("variant") in ("f32", "f64") and "useful_steps_s" in r:
            target = max(PHYSICS_TARGET, 10 * c) if c else PHYSICS_TARGET
            out.append(_row(
                f"MJX physics steps/s, scripted stand-up, batch {r['batch']}, "
                f"{r['variant']} (levers)",
                r["useful_steps_s"], "steps/s", target, True, mujoco_c=c,
                computed=r.get("computed_steps_s"), goal_rate=r.get("goal_rate"),
                source="levers.jsonl",
            ))  # fmt: skip
    return out


def _runs(run: str) -> list[str]:
    """The run directories under `run` (and `run` itself), sorted."""
    found = {os.path.dirname(p) for pat in ("config.json", "*/config.json")
             for p in glob.glob(os.path.join(run, pat))}  # fmt: skip
    found |= {
        os.path.dirname(p) for p in glob.glob(os.path.join(run, "*/metrics.jsonl"))
    }
    return sorted(found)


def other_step_ms(seconds) -> float | None:
    """A run's physics step in ms when it is not the model's 2 ms, else None."""
    if isinstance(seconds, (int, float)) and abs(seconds - 0.002) > 1e-12:
        return seconds * 1e3
    return None


def _step(seconds) -> str:
    """', 5 ms' for a run whose physics step is not the model's 2 ms."""
    ms = other_step_ms(seconds)
    return "" if ms is None else f", {ms:g} ms"


def pipe_rows(run: str) -> list[dict]:
    out, seen = [], set()
    for d in _runs(run):
        cfg = _load(os.path.join(d, "config.json")) or {}
        res = cfg.get("result")
        # a pipe copied into another run directory (its learning peer) once
        if not isinstance(res, dict) or (cfg.get("date"), res.get("seconds")) in seen:
            continue
        seen.add((cfg.get("date"), res.get("seconds")))
        out.append(_row(
            f"statespace --preset {cfg.get('preset', '?')} ({cfg.get('backend', '?')}"
            f"{_step(cfg.get('timestep'))})",
            res.get("seconds"), "s", PIPE_TARGET_S, False,
            states=res.get("states"), rollouts=res.get("samples"),
            device=cfg.get("device"), source=os.path.relpath(d, run),
        ))  # fmt: skip
    return out


def learning_rate(lines: list[dict]) -> tuple[int, float | None]:
    """(episodes, episodes/s) of a learning run's metrics lines: all its episodes
    over the sum of its batches' seconds."""
    sizes = [sum(ln["outcomes"].values()) for ln in lines]
    seconds = sum(n / ln["episodes_per_s"] for n, ln in zip(sizes, lines)
                  if ln.get("episodes_per_s"))  # fmt: skip
    return sum(sizes), (sum(sizes) / seconds if seconds else None)


def learn_rows(run: str) -> list[dict]:
    out = []
    for d in _runs(run):
        lines = read_jsonl(os.path.join(d, "metrics.jsonl"))
        cfg = _load(os.path.join(d, "config.json")) or {}
        if not lines:
            continue
        episodes, rate = learning_rate(lines)
        backend = cfg.get("learn_backend", cfg.get("backend", "?"))
        lock = (cfg.get("learn") or {}).get("lockstep")
        out.append(_row(
            f"learn --preset {cfg.get('preset', '?')} ({backend}"
            f"{', lockstep' if lock else ''}{_step(cfg.get('learn_timestep'))})",
            rate, "episodes/s", LEARN_TARGET, True, episodes=episodes,
            batches=len(lines),
            projected_100k_s=100_000 / rate if rate else None,
            device=cfg.get("learn_device"), source=os.path.relpath(d, run),
        ))  # fmt: skip
    return out


def sweep_rows(run: str) -> list[dict]:
    out = []
    for d in sorted(
        {
            os.path.dirname(os.path.dirname(p))
            for p in glob.glob(
                os.path.join(run, "**", "iterations.jsonl"), recursive=True
            )
        }
    ):
        cfg = _load(os.path.join(d, "config.json")) or {}
        planned = (cfg.get("monitor") or {}).get("iterations")
        per_it: dict[int, float] = {}
        check: dict[int, tuple[float, int]] = {}  # iteration: (seconds, scenarios)
        stopped = running = 0
        for p in glob.glob(os.path.join(d, "*", "iterations.jsonl")):
            rows = read_jsonl(p)
            for r in rows:
                per_it[r["iteration"]] = max(per_it.get(r["iteration"], 0.0),
                                             r.get("seconds", 0.0))  # fmt: skip
                if r.get("checked"):
                    check[r["iteration"]] = (r["check_seconds"], r["checked"])
            if rows and rows[-1].get("stop"):
                stopped += 1
            else:
                running += 1
        if not per_it:
            continue
        done = sum(per_it.values())
        left = 0
        if planned and running:
            left = max(planned - len(per_it), 0)
        projected = done + left * done / len(per_it)
        mon = cfg.get("monitor") or {}
        name = (f"sweep, {stopped + running} scenarios × {planned} iterations × "
                f"{mon.get('episodes')} episodes")  # fmt: skip
        out.append(_row(
            name + (" (projected)" if left else ""),
            projected, "s", SWEEP_TARGET_S, False, measured_s=done,
            iterations_done=len(per_it), iterations_planned=planned,
            scenarios=stopped + running, scenarios_stopped=stopped,
            device=cfg.get("device"), source=os.path.relpath(d, run),
        ))  # fmt: skip
        if check:  # the sweep's own check + repair, per scenario and iteration
            sec = sum(t for t, _ in check.values())
            n = sum(k for _, k in check.values())
            out.append(_row(
                f"check + repair per scenario-iteration, in the sweep "
                f"({n} scenario-iterations, first included)",
                sec / n, "s", VERIFY_TARGET_S, False, measured_s=sec,
                device=cfg.get("device"), source=os.path.relpath(d, run),
            ))  # fmt: skip
    return out


def verify_rows(run: str) -> list[dict]:
    out = []
    for p in sorted(glob.glob(os.path.join(run, "sweep_verify_*.json"))):
        d = _load(p) or {}
        value = d.get("per_scenario_batched_warm_s")
        if value is None:
            value = d.get("per_scenario_batched_first_s")
        out.append(_row(
            f"check + repair per scenario-iteration, {d.get('states')} states, "
            f"{d.get('scenarios')} scenarios batched",
            value, "s", VERIFY_TARGET_S, False,
            warm=d.get("per_scenario_batched_warm_s") is not None,
            one_by_one_s=d.get("per_scenario_one_by_one_warm_s"),
            same_results=d.get("same_results"), device=d.get("device"),
            source=os.path.basename(p),
        ))  # fmt: skip
    return out


def timestep_rows(run: str) -> list[dict]:
    """The pipe and learning rows of `benchmarks.bench_timestep` runs, per step:
    learning at the episodes over the sum of its batches' own seconds."""
    out = []
    for p in sorted(glob.glob(os.path.join(run, "timestep*.json"))):
        d = _load(p) or {}
        for r in d.get("rows") or []:
            step = r.get("timestep")
            name = f"--preset {d.get('preset', '?')} at {step * 1e3:g} ms" if (
                isinstance(step, (int, float))) else "?"  # fmt: skip
            pipe, learn = r.get("pipe") or {}, r.get("learn") or {}
            out.append(_row(
                f"statespace {name} (mujoco, bench_timestep)",
                pipe.get("seconds"), "s", PIPE_TARGET_S, False,
                states=pipe.get("states"), source=os.path.basename(p),
            ))  # fmt: skip
            rates = [x for x in learn.get("batch_episodes_per_s") or [] if x]
            rate = len(rates) / sum(1 / x for x in rates) if rates else None
            out.append(_row(
                f"learn {name} (mujoco, bench_timestep, per batch)",
                rate, "episodes/s", LEARN_TARGET, True,
                episodes=learn.get("episodes"), source=os.path.basename(p),
            ))  # fmt: skip
    return out


def table(run: str) -> list[dict]:
    return (physics_rows(run) + pipe_rows(run) + learn_rows(run) + sweep_rows(run)
            + verify_rows(run) + timestep_rows(run))  # fmt: skip


def markdown(rows: list[dict]) -> str:
    def num(x):
        if x is None:
            return "not measured"
        if abs(x) >= 1e4:
            return f"{x:,.0f}"
        return f"{x:.3g}" if abs(x) < 100 else f"{x:.0f}"

    lines = [
        "| row | today | target | met | gap | from |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        sign = "≥" if r["unit"] in ("steps/s", "episodes/s") else "≤"
        met = "—" if r["met"] is None else ("yes" if r["met"] else "no")
        gap = "—" if r["gap"] is None else f"{r['gap']:.2f}×"
        today = num(r["today"]) + ("" if r["today"] is None else f" {r['unit']}")
        lines.append(f"| {r['row']} | {today} | {sign} "
                     f"{num(r['target'])} {r['unit']} | {met} | {gap} | "
                     f"{r.get('source', '')} |")  # fmt: skip
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", help="the GPU run directory (runs/gpu)")
    ap.add_argument("--out", help="write the rows as JSON here")
    args = ap.parse_args(argv)
    if not os.path.isdir(args.run):
        print(f"paper_table: error: {args.run} is not a directory", file=sys.stderr)
        return 2
    rows = table(args.run)
    print(markdown(rows))
    if args.out:
        from mjx_standup import files

        clean = json.loads(json.dumps(rows, default=str))
        for r in clean:
            for k, v in r.items():
                if isinstance(v, float) and not math.isfinite(v):
                    r[k] = None
        files.write_text(args.out, json.dumps(dict(rows=clean), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
